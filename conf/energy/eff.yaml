# The paper's energies (Eqs. 7-10), weights 0.4 / 0.4 / 0.4 (ablation line e).
_target_: effgrasp.energy.PhysicsEnergy
w_erf: 0.4
w_spf: 0.4
w_srf: 0.4
variant: eff
use_erf: true
use_spf: true
use_srf: true
tau_self: 0.02
top_k: 20
spf_threshold: 0.02
