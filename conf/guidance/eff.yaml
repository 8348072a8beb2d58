# Training-free energy-field guidance (paper Eqs. 11-14): s = 30, tau = 0.05.
_target_: effgrasp.flow.EnergyFieldGuidance
_partial_: true
num_proposals: 64        # K local proposals per grasp and step (measured: effgrasp.flow.guidance)
sigma_local: 0.05        # proposal std in normalised space (0.1 degenerates at s >= 30)
tau: 0.05
scale: 30.0
eps: 0.01                # 1 / (1 - t + eps): keeps g finite as t -> 1
schedule: constant       # constant (paper) | linear (1 - t, Feng et al.)
t_max: 1.0
max_norm: null
