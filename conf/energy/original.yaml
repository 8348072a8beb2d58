# DGA's original forms of the three energies (ablation line f).
defaults:
  - eff
variant: original
