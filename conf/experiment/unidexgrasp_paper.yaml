# @package _global_
# The paper's setting on unidexgrasp: the DGA-sized U-Net (model/net=paper), Adam 1e-4,
# batch 128, 100 Euler steps, EFF guidance s = 30, tau = 0.05, weights 0.4 (GPU).
#   effgrasp-train experiment=unidexgrasp_paper data.root=/path/to/unidexgrasp trainer=gpu
defaults:
  - override /data: unidexgrasp
  - override /model: eff_fm
  - override /model/net: paper
  - override /trainer: gpu
  - override /guidance: eff
  - override /energy: eff
task_name: unidexgrasp_paper
tags: [unidexgrasp, paper]
data:
  batch_size: 128
  num_points: 2048
sampler:
  nfe: 100
trainer:
  max_epochs: 1000
  check_val_every_n_epoch: 10
callbacks:
  guided_sampling:
    every_n_epochs: 50
    max_objects: 10
    grasps_per_object: 32
    hand_urdf: ${oc.env:EFFGRASP_DGA_HAND_URDF,null}
  model_checkpoint:
    # val/loss, not val/suc6: these states pose DGA's URDF hand, which the simulators do
    # not run, so no Suc.6 is logged (docs/datasets.md, "Hand convention")
    monitor: val/loss
    mode: min
