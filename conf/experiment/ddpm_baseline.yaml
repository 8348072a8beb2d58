# @package _global_
# The DDPM baseline (DGA's schedule: 100 steps, linear betas, L1 noise loss) with
# DGA-style gradient guidance, trained like the shipped flow model (experiment
# synthetic_small): the same small network, data (256 points, batch 64, 4 grasps per
# cloud), Adam 1e-4 and EMA 0.999. Ships as checkpoints/synthetic_small_ddpm.ckpt:
#   effgrasp-train experiment=ddpm_baseline
defaults:
  - override /data: synthetic
  - override /model: ddpm
  - override /model/net: small
  - override /sampler: ddpm
  - override /guidance: gradient
  - override /energy: original
  - override /trainer: cpu
task_name: ddpm_baseline
tags: [synthetic, ddpm, small]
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
  model_checkpoint:
    every_n_epochs: 5
