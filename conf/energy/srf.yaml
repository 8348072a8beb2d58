# Self-penetration only (ablation line b).
defaults:
  - eff
use_erf: false
use_spf: false
