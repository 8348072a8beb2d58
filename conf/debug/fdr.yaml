# @package _global_
# One training and one validation batch, no checkpoint: a smoke test of a config (CSV
# logs and train_summary.json only). Lightning's own fast_dev_run would do the same but
# turns every logger off, so the batches are limited here instead.
defaults:
  - override /logger: csv
task_name: debug
trainer:
  max_epochs: 1
  max_steps: 1
  limit_train_batches: 1
  limit_val_batches: 1
  limit_test_batches: 1
  num_sanity_val_steps: 0
  val_check_interval: 1.0
  check_val_every_n_epoch: 1
  log_every_n_steps: 1      # the one step's loss reaches the CSV
  enable_checkpointing: false
callbacks:
  model_checkpoint: null   # a smoke test of every experiment wrote a 10 MB last.ckpt each
  guided_sampling: null
  sim_eval: null
  rerun_trajectory: null
