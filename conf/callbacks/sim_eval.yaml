sim_eval:
  _target_: callbacks.sim_eval.SimulationEvalCallback
  workers: null          # all cores
  primary: guided
  protocol: {}           # overrides of effgrasp.sim.SimProtocol (DGA's constants by default)
