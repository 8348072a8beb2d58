# @package _global_
# `make quickstart`: a short CPU fine-tune (60 steps) of the shipped small model on the
# synthetic dataset, then one vanilla-vs-guided sampling + simulation + rerun evaluation.
defaults:
  - override /data: synthetic
  - override /model: eff_fm
  - override /model/net: small
  - override /trainer: cpu
task_name: quickstart
tags: [quickstart]
init_from: checkpoints/synthetic_small.ckpt   # fine-tune from the shipped weights (null: from scratch)
data:
  batch_size: 64
  num_points: 256
  grasps_per_cloud: 4
trainer:
  max_epochs: 1
  limit_train_batches: 60
  check_val_every_n_epoch: 1
sampler:
  nfe: 20
callbacks:
  guided_sampling:
    every_n_epochs: 1
    split: test
    max_objects: 8
    grasps_per_object: 4
  rerun_trajectory:
    n_grasps: 4
