# The quickstart model's 3D branch in the *unseen* setting on 690 geal-synth objects, 8 stage-2 epochs,
# with 2 negative questions per training object (geal.data.negatives: "Where would you sit on this
# earphone?" with an all-zero mask). benchmarks/results/negative_questions.md compares it, 3 seeds each,
# with the same file at negative_questions: 0 (edit `seed:` for seeds 1 and 2). About 14 minutes per
# seed on one core (8 with negative_questions: 0):
#   geal data synth --out runs/synth690 --objects 690 --seed 0
#   geal train --stage 2 --config benchmarks/unseen_3d_only_690_negatives.yaml --data runs/synth690 --out runs/neg0
#   python benchmarks/unseen_transfer.py --data runs/synth690 --checkpoints runs/neg0/stage2/best.pt --name neg
#   python benchmarks/seen_pair_auc.py --data runs/synth690 --run neg=runs/neg0/stage2/best.pt --name neg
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
  use_2d: false
  use_cam: false

data:
  root: null
  setting: unseen
  # 6-7 instances of each of the 23 geal-synth classes. Data was what the model lacked: the 3D-only model
  # on 152 objects (24 epochs) reads its question (correlation -0.01, own-question lead +29) and beats
  # the height-profile prior (test AUC 78.6 vs 76.6); on 76 objects (36 epochs) it reached 67.6 vs 72.9.
  synth_objects: 690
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
  # Batches of whole objects (every question of a cloud side by side), 8 samples. Reading the question
  # takes steps: at 120 every variant was still close to question-blind on turned objects, at 360-800
  # the maps of an object's questions separate (the diagnosis above). 24 epochs of 152 objects' unseen-
  # setting training split are about 400 steps.
  epochs: 8
  batch_size: 8
  group_by_object: true
  negative_questions: 2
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
