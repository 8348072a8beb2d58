# @package _global_
# The shipped checkpoint checkpoints/synthetic_small.ckpt: the small flow-matching model
# on the embedded synthetic dataset, CPU. Command (from scratch):
#   effgrasp-train experiment=synthetic_small
# Groups of 4 grasps of one object share a point subset (data.grasps_per_cloud), so the
# encoder, most of a step's time, runs 16 times per batch of 64 instead of 64: about 2x
# the steps per second of 1 grasp per cloud, at the same validation loss per step
# (README, "The shipped checkpoint"). Training stops when val/loss has not improved by
# 0.05 for 4 validations (20 epochs), or at max_epochs. The shipped checkpoint was
# trained for 120 epochs with grasps_per_cloud=1, then continued from there with
# `ckpt_path=checkpoints/synthetic_small.ckpt` under these settings.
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
  grasps_per_cloud: 4
model:
  ema_decay: 0.999
trainer:
  max_epochs: 400
  check_val_every_n_epoch: 5
callbacks:
  guided_sampling:
    every_n_epochs: 20
    max_objects: 4
    grasps_per_object: 8
    nfe: 20
  model_checkpoint:
    every_n_epochs: 5
  early_stopping:
    _target_: lightning.pytorch.callbacks.EarlyStopping
    monitor: val/loss
    mode: min
    patience: 4          # validations, i.e. 20 epochs at check_val_every_n_epoch=5
    min_delta: 0.05
    verbose: true
