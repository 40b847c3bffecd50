# GEAL's paper configuration (SPEC §4). `geal train --stage 1|2 --config default`.
# The model section may set any field of geal.models.GEALConfig; empty = the paper's architecture
# (PointNet++ MSG 512/128/64 centroids, 512-d features, GAFM, transformer decoder, CAM 64 channels),
# with the offline backbones of SPEC §8 (MiniLM text encoder, ImageNet MobileNetV2). To use the
# paper's exact backbones when you have their weights locally:
#   text_encoder: /path/to/roberta-base
#   backbone: dinov2:/path/to/dinov2-base
model: {}

data:
  root: null            # dataset folder (LASO or PIAD); null = geal-synth generated into OUT/geal-synth
  setting: seen         # seen | unseen
  synth_objects: 48     # geal-synth size when root is null
  synth_seed: 0
  synth_format: laso
  max_val_samples: 0    # 0 = the whole validation split after every epoch
  feature_cache: true   # cache the frozen 2D backbone's features on disk

stage1:                 # 2D branch on depth renders vs rendered ground truth
  epochs: 50
  batch_size: 8
  lr: 1.0e-4
  weight_decay: 1.0e-3
  text_encoder_lr: 5.0e-6
  lr_step_size: 10
  lr_gamma: 0.5
  affordance_weight: 1.0   # focal BCE + dice_weight x Dice of the 2D prediction
  dice_weight: 3.0
  consistency_weight: 0.0  # no CAM in stage 1
  grad_clip: 0.0
  checkpoint_every_steps: 0
  max_steps_per_epoch: 0

stage2:                 # 3D branch; 2D branch frozen except the CAM up-sampler
  epochs: 50
  batch_size: 8
  lr: 1.0e-4
  weight_decay: 1.0e-3
  text_encoder_lr: 5.0e-6
  lr_step_size: 10
  lr_gamma: 0.5
  affordance_weight: 1.0   # focal BCE + dice_weight x Dice of the 3D prediction
  dice_weight: 3.0
  consistency_weight: 0.1  # CAM consistency MSE
  grad_clip: 0.0
  checkpoint_every_steps: 0
  max_steps_per_epoch: 0

seed: 0
