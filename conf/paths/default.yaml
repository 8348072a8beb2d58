# Where runs write. root_dir is the directory effgrasp-* was started in.
root_dir: ${launch_dir:}
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
