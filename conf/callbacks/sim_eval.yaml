sim_eval:
  _target_: callbacks.sim_eval.SimulationEvalCallback
  workers: null          # all cores
  primary: guided
  protocol: {}           # overrides of effgrasp.sim.SimProtocol (DGA's constants by default)
  engine: both           # pybullet | mujoco | both (both: val/<variant>/suc6_mujoco and agreement too)
  engine_settings: {}    # overrides of effgrasp.sim.mujoco_world.MujocoSettings
