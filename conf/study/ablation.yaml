# @package _global_
# Ablation of the energies (paper Table: lines b-f; line a is guidance=none) at sampling
# time from a trained checkpoint, one job per variant, summary table at the end:
#   effgrasp-sample -m study=ablation energy=srf,erf,srf_erf,eff,original
#   effgrasp-sample -m study=ablation guidance=none
defaults:
  - override /data: synthetic
task_name: ablation
data:
  num_points: 512
split: test
n: 32
nfe: 100
evaluate: true
