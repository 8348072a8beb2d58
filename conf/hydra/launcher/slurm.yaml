# SLURM clusters: `-m hydra/launcher=slurm hydra.launcher.partition=gpu ...` (submitit).
defaults:
  - submitit_slurm
timeout_min: 720
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 32
partition: null
