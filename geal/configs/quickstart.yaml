# Small, fast configuration for `geal quickstart` (a 2-core CPU, minutes). Same architecture as the
# paper's, scaled down: fewer points' centroids, a 128-wide feature space, narrower FFNs, a frozen
# text encoder (its outputs are cached per question), a few epochs. Not the paper's numbers.
model:
  sa1_npoint: 128
  sa2_npoint: 32
  sa3_npoint: 16
  sa1_nsample: [8, 16, 32]
  sa2_nsample: [16, 32]
  sa3_nsample: [8, 16]
  # Width 128, not 512: at this data size the two were level (3D-only, 12 epochs: test AUC 66.8 vs
  # 67.4, own-question lead +5.7 each), and 128 makes a step several times cheaper and best.pt ~21 MB
  # (90 MB at 512); benchmarks/results/question_conditioning_diagnosis.md.
  feature_dim: 128
  ffn_dim: 256
  decoder_ffn_dim: 256
  mixer_channel_hidden: 128
  text_finetune: false
  grid2d: 7                   # fuse/decode the 2D levels on a 7x7 grid (4x fewer tokens than 14x14)
  cam_dims: [64, 16]          # CAM on 16 channels instead of 64 (the 112x112 maps dominate a CPU step)
  cam_up_channels: [64, 32, 16]

data:
  root: null
  setting: seen
  # 6-7 instances of each of the 23 geal-synth classes. Data was what the model lacked: the 3D-only model
  # on 152 objects (24 epochs) reads its question (correlation -0.01, own-question lead +29) and beats
  # the height-profile prior (test AUC 78.6 vs 76.6); on 76 objects (36 epochs) it reached 67.6 vs 72.9.
  synth_objects: 152
  synth_seed: 0
  synth_format: laso
  # The whole validation split (33 samples) after every epoch, not 16 of them: on 16 samples the
  # selection's AUC moved by noise and once kept epoch 9 of 24, before the model read its question
  # (seed 2: correlation 0.694, lead 9.8; all 33 pick epoch 15: 0.510, 13.7). Over seeds 0-2 the
  # correlation's spread shrank from 0.43-0.69 to 0.43-0.51 and the lead's from 9.8-15.5 to 13.7-15.2
  # (benchmarks/results/quickstart_seeds_2026-12-25.md); 17 more forward passes per epoch.
  max_val_samples: 0
  feature_cache: true

stage1:
  epochs: 3
  batch_size: 4
  lr: 5.0e-4
  weight_decay: 1.0e-3
  text_encoder_lr: 0.0
  lr_step_size: 10
  lr_gamma: 0.5
  affordance_weight: 1.0
  dice_weight: 3.0
  consistency_weight: 0.0
  grad_clip: 0.0
  checkpoint_every_steps: 0
  max_steps_per_epoch: 0

stage2:
  # lr 1e-4 (the paper's), not 5e-4: on the 3D-only quickstart model 5e-4 spiked the loss and ended
  # at test AUC 64.5 against 69.9, and its maps were even more question-blind (median correlation
  # between an object's questions 0.965 vs 0.943; benchmarks/results/question_conditioning_diagnosis.md).
  # Batches of whole objects (every question of a cloud side by side), 8 samples. Reading the question
  # takes steps: at 120 every variant was still close to question-blind on turned objects, at 360-800
  # the maps of an object's questions separate (the diagnosis above). 24 epochs of 152 objects' unseen-
  # setting training split are about 400 steps.
  epochs: 24
  batch_size: 8
  group_by_object: true
  lr: 1.0e-4
  weight_decay: 1.0e-3
  text_encoder_lr: 0.0
  lr_step_size: 10
  lr_gamma: 0.5
  affordance_weight: 1.0
  dice_weight: 3.0
  consistency_weight: 0.1
  grad_clip: 0.0
  checkpoint_every_steps: 0
  max_steps_per_epoch: 0

seed: 0
