# Lightning's Trainer on the CPU. The options after "Lightning's defaults" are declared
# with Lightning's own default values, so that a command line can set them as
# trainer.X=... (Hydra refuses a key the config lacks unless it is written +trainer.X);
# they change nothing unless overridden. (+trainer.X=... still works for the null ones.)
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: cpu
devices: 1
min_epochs: 1
max_epochs: 50
check_val_every_n_epoch: 1
log_every_n_steps: 10
gradient_clip_val: null
deterministic: false
# Lightning's defaults from here on.
strategy: auto
num_nodes: 1
precision: null               # 32-true; e.g. bf16-mixed, 16-mixed
max_steps: -1                 # -1: no limit
min_steps: null
max_time: null                # e.g. "00:12:00:00" (DD:HH:MM:SS)
limit_train_batches: null     # 1.0: all; a float is a fraction, an int a count
limit_val_batches: null
limit_test_batches: null
val_check_interval: null      # 1.0: once per epoch
num_sanity_val_steps: null    # 2; 0 skips the sanity check, -1 runs all validation batches
overfit_batches: 0.0
fast_dev_run: false
accumulate_grad_batches: 1
gradient_clip_algorithm: null # norm
enable_checkpointing: null    # true
enable_model_summary: null    # true
enable_progress_bar: null     # true
benchmark: null
detect_anomaly: false
profiler: null                # simple | advanced | pytorch
reload_dataloaders_every_n_epochs: 0
