model_checkpoint:
  _target_: callbacks.checkpoint.ModelCheckpoint   # Lightning's; tolerates val/suc6 on non-evaluation epochs
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss      # or val/suc6 (mode: max): SimulationEvalCallback logs it on its epochs
  mode: min
  save_last: true
  save_top_k: 1
  every_n_epochs: 1
