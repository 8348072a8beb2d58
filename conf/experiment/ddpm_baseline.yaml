# @package _global_
# The DDPM baseline (DGA's schedule) on the synthetic dataset, with DGA-style gradient guidance.
defaults:
  - override /data: synthetic
  - override /model: ddpm
  - override /sampler: ddpm
  - override /guidance: gradient
task_name: ddpm_baseline
tags: [synthetic, ddpm]
data:
  num_points: 512
trainer:
  max_epochs: 60
