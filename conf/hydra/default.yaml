# Run directories under logs/ (git-ignored); multiruns get one numbered subdir per job.
# The time has microseconds: two runs of one task started in the same second (a script
# launching several) would otherwise share a directory, its checkpoints and its logs.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S-%f}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S-%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
job_logging:
  handlers:
    file:
      filename: ${hydra.runtime.output_dir}/${task_name}.log
callbacks:
  sweep_summary:
    _target_: effgrasp.cli.sweep.SweepSummary
