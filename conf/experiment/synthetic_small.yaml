# @package _global_
# The shipped checkpoint checkpoints/synthetic_small.ckpt: the small flow-matching model
# on the embedded synthetic dataset, CPU. Command:
#   effgrasp-train experiment=synthetic_small
# 120 epochs x 150 steps (18,000 steps) took 105 minutes on the 2-core CPU machine
# (README, "The shipped checkpoint"); the loss is still falling at the end: more epochs
# (trainer.max_epochs=...) or trainer=gpu train it further.
defaults:
  - override /data: synthetic
  - override /model: eff_fm
  - override /model/net: small
  - override /trainer: cpu
task_name: synthetic_small
tags: [synthetic, small]
data:
  batch_size: 64
  num_points: 256
model:
  ema_decay: 0.999
trainer:
  max_epochs: 120
  check_val_every_n_epoch: 5
callbacks:
  guided_sampling:
    every_n_epochs: 20
    max_objects: 4
    grasps_per_object: 8
    nfe: 20
  model_checkpoint:
    every_n_epochs: 5
