# @package _global_
# One training and one validation batch, nothing written: a smoke test of a config.
defaults:
  - override /logger: csv
task_name: debug
trainer:
  fast_dev_run: true
  max_epochs: 1
callbacks:
  guided_sampling: null
  sim_eval: null
  rerun_trajectory: null
