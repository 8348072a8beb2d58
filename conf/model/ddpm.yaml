# The diffusion baseline as in DGA: DDPM, 100 steps, linear beta 1e-4..1e-2, L1 noise loss.
defaults:
  - net: small
_target_: effgrasp.modules.DiffusionModule
num_steps: 100
beta_start: 1.0e-4
beta_end: 1.0e-2
loss_type: l1
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
scheduler: null
ema_decay: null
nfe: ${sampler.nfe}
method: ancestral   # a DDPM samples by ancestral steps only (euler is still read from older configs)
clamp_joints: true
seed: ${seed}
# DGA's physics training losses on the predicted clean state (off by default), e.g.
# model.physics_weights='{erf: 0.3, spf: 1.0, srf: 1.0}'
physics_weights: null
physics_points: 512
hand_urdf: null
