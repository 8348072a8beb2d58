# @package _global_
# A short run: a few batches per epoch, two epochs.
task_name: debug
trainer:
  limit_train_batches: 4
  limit_val_batches: 2
  max_epochs: 2
