# Checkpoints, then every 5 epochs: sample (vanilla + guided), simulate, record to rerun.
defaults:
  - model_checkpoint
  - guided_sampling
  - sim_eval
  - rerun_trajectory
  - _self_
