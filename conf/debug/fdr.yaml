# @package _global_
# One training and one validation batch, no checkpoint: a smoke test of a config (CSV
# logs and train_summary.json only).
defaults:
  - override /logger: csv
task_name: debug
trainer:
  fast_dev_run: true
  max_epochs: 1
  enable_checkpointing: false
callbacks:
  model_checkpoint: null   # a smoke test of every experiment wrote a 10 MB last.ckpt each
  guided_sampling: null
  sim_eval: null
  rerun_trajectory: null
