# geal/configs/quickstart.yaml as shipped at 0e342ea (width 512, 76 objects, 12 stage-2 epochs), kept so that
# benchmarks/bench_train_step.py can time the same model on both sides, or the quickstart as shipped then and now.
# Small, fast configuration for `geal quickstart` (a 2-core CPU, minutes). Same architecture as the
# paper's, scaled down: fewer points' centroids, narrower FFNs, a frozen text encoder (its outputs
# are cached per question), a few epochs. Not the paper's numbers — a demonstration that trains.
model:
  sa1_npoint: 128
  sa2_npoint: 32
  sa3_npoint: 16
  sa1_nsample: [8, 16, 32]
  sa2_nsample: [16, 32]
  sa3_nsample: [8, 16]
  ffn_dim: 512
  decoder_ffn_dim: 512
  mixer_channel_hidden: 256
  text_finetune: false
  grid2d: 7                   # fuse/decode the 2D levels on a 7x7 grid (4x fewer tokens than 14x14)
  cam_dims: [64, 16]          # CAM on 16 channels instead of 64 (the 112x112 maps dominate a CPU step)
  cam_up_channels: [64, 32, 16]

data:
  root: null
  setting: seen
  synth_objects: 76          # 4 instances of each of the 19 geal-synth classes (>= 57 for a validation split)
  synth_seed: 0
  synth_format: laso
  max_val_samples: 16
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
  # Batches of whole objects (every question of a cloud side by side), 8 samples; 12 epochs (120
  # steps): at 60 steps every variant was still question-blind, at 120 the 3D-only model's maps for
  # two questions on one object correlate at 0.58 (0.94 at 60) and its own-question AUC leads by 13.
  epochs: 12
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
