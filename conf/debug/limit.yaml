# @package _global_
# A short run: two epochs of a few small batches, validated each epoch, and every
# configured callback once, on the last epoch: one object, 2 grasps per variant, 5 steps,
# simulated in this process. `effgrasp-train debug=limit`: 24-58 s wall on 2 cores beside
# a background job (the DGA-sized preset took over 4 minutes).
task_name: debug
data:
  num_points: 256
  batch_size: 16
trainer:
  limit_train_batches: 4
  limit_val_batches: 2
  max_epochs: 2
  check_val_every_n_epoch: 1   # an experiment's 5 would validate (and evaluate) never
sampler:
  nfe: 5
callbacks:
  model_checkpoint:
    every_n_epochs: 1
  guided_sampling:
    every_n_epochs: ${trainer.max_epochs}
    max_objects: 1
    grasps_per_object: 2
    nfe: 5
    n_surface_points: 256
  sim_eval:
    workers: 1                 # in this process: starting workers costs more than 4 grasps
  rerun_trajectory:
    object_index: 0
    n_grasps: 2
