# EFF-Grasp: flow matching on the linear path (paper Sec. 2.1), Adam 1e-4, sigma_min 1e-5.
defaults:
  - net: small
_target_: effgrasp.modules.FlowMatchingModule
sigma_min: 1.0e-5
loss_reduction: sum
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
scheduler: null
ema_decay: null
nfe: ${sampler.nfe}
method: ${sampler.method}
clamp_joints: true
seed: ${seed}
