# External penetration only (ablation line c).
defaults:
  - eff
use_spf: false
use_srf: false
