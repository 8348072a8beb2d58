# @package _global_
# Overfit a few batches: the loss must go to ~0 if the model and data are wired right.
task_name: debug
trainer:
  overfit_batches: 3
  max_epochs: 100
  check_val_every_n_epoch: 20
