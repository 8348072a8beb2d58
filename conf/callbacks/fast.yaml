# Checkpoints only: no sampling, simulation or rerun during training.
defaults:
  - model_checkpoint
  - _self_
