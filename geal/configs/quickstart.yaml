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

data:
  root: null
  setting: seen
  synth_objects: 24
  synth_seed: 0
  synth_format: laso
  max_val_samples: 0
  feature_cache: true

stage1:
  epochs: 4
  batch_size: 8
  lr: 1.0e-3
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
  epochs: 8
  batch_size: 8
  lr: 1.0e-3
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
