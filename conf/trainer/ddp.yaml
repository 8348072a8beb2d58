# Several GPUs on one node (DistributedDataParallel).
defaults:
  - cpu
accelerator: gpu
devices: auto
strategy: ddp
sync_batchnorm: false
