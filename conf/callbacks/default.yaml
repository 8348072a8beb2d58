defaults:
  - model_checkpoint
  - _self_
