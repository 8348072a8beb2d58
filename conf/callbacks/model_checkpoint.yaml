model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss      # val/suc6 (mode: max) once SimulationEvalCallback runs
  mode: min
  save_last: true
  save_top_k: 1
  every_n_epochs: 1
