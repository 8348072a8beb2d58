guided_sampling:
  _target_: callbacks.guided_sampling.GuidedSamplingCallback
  every_n_epochs: 5
  split: val
  max_objects: 4
  grasps_per_object: 8
  guidance: ${guidance}
  energy: ${energy}
  nfe: null              # the model's (sampler.nfe)
  n_surface_points: 1024
  hand_urdf: null        # the dataset's hand URDF (DGA's sr_grasp_description) where needed
  seed: ${seed}
