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
  # 19-20 instances of each of the 23 geal-synth classes, seen for 8 stage-2 epochs: 495 steps against 438
  # for 152 objects over 24 epochs (+13%; batches of whole objects leave some part-full), on three times the
  # shapes. Over seeds 0-2 (2026-12-25, Zen 5 EPYC) that took the median correlation between an object's
  # questions from 0.460 (0.35-0.57) to 0.231 (0.22-0.24) and
  # the own-question lead from 14.3 to 17.1, seen AUC from 81.5 to 83.8 and aIoU from 33.2 to 38.8; the
  # model's seen AUC over the height-profile prior's from +0.5 (-4.2 to +5.2) to +3.7 (+2.3 to +5.0). The
  # held-out pairs stay where they were (53.5 -> 54.5, the height rule 62.2). It triples the test sets
  # (132 seen, 100 unseen samples) and costs 1.5-3 more minutes: stage 1 computes the backbone features of
  # every object, and the suite scores 2.4x the corrupted samples
  # (benchmarks/results/quickstart_objects_2026-12-25.md). Data was what the model lacked before too: on
  # 76 objects the 3D-only model stayed under the prior, on 152 it beat it.
  synth_objects: 456
  synth_seed: 0
  synth_format: laso
  # The whole validation split (66 samples) after every epoch, not a part of it: at 152 objects, on 16 of
  # 33 samples the selection's AUC moved by noise and once kept epoch 9 of 24, before the model read its
  # question (seed 2: correlation 0.694, lead 9.8; all 33 picked epoch 15: 0.510, 13.7;
  # benchmarks/results/quickstart_seeds_2026-12-25.md).
  max_val_samples: 0
  feature_cache: true

stage1:
  epochs: 1                   # one pass over 456 objects: 114 steps, against 99 for 3 passes over 152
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
  # the maps of an object's questions separate (the diagnosis above). 8 epochs of 456 objects' unseen-
  # setting training split are 495 steps (stage 1: one epoch, 114 steps of 4).
  epochs: 8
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
