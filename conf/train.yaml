# effgrasp-train: train a grasp generator. Compose with overrides, e.g.
#   effgrasp-train experiment=quickstart
#   effgrasp-train data=multidex data.root=/path/to/MultiDex_UR trainer=gpu
#   effgrasp-train ckpt_path=last                     # resume the newest run of this task
#   effgrasp-train -m experiment=synthetic_small,ddpm_baseline   # a sweep (Hydra multirun)
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - model: eff_fm
  - sampler: euler
  - guidance: eff
  - energy: eff
  - callbacks: default
  - logger: tensorboard
  - trainer: cpu
  - hydra: default
  - experiment: null
  - debug: null
  - optional local: default

task_name: train
tags: [dev]
seed: 0
# Path of a checkpoint to resume from, or "last" for the newest last.ckpt of this task.
ckpt_path: null
# A checkpoint whose weights start a new run (fine-tuning); ignored when resuming.
init_from: null
train: true
test: false
