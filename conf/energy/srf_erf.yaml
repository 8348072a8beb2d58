# Self- and external penetration (ablation line d).
defaults:
  - eff
use_spf: false
