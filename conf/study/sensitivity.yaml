# @package _global_
# Sensitivity to the guidance scale s and temperature tau (paper appendix), at sampling time:
#   effgrasp-sample -m study=sensitivity guidance.scale=0,10,30,50,100
#   effgrasp-sample -m study=sensitivity guidance.tau=0.01,0.05,0.1,0.5
defaults:
  - override /data: synthetic
task_name: sensitivity
data:
  num_points: 512
split: test
n: 32
nfe: 100
evaluate: true
