rerun_trajectory:
  _target_: callbacks.rerun_trajectory.RerunTrajectoryCallback
  variants: [vanilla, guided]
  object_index: 0
  n_grasps: 4
  mode: points           # points | mesh
