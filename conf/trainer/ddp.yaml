# Several GPUs on one node (DistributedDataParallel); the other options as in cpu.yaml.
defaults:
  - cpu
accelerator: gpu
devices: auto
strategy: ddp
sync_batchnorm: false
