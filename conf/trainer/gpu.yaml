# One GPU; every other option as in cpu.yaml (Lightning's defaults declared there).
defaults:
  - cpu
accelerator: gpu
devices: 1
