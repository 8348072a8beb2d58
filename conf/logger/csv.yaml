csv:
  _target_: effgrasp.modules.csv_logger.ResumableCSVLogger  # keeps the rows of a run resumed in place
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
