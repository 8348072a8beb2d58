# The embedded synthetic dataset (data/synthetic, built by `effgrasp-data synth`).
_target_: data_modules.synthetic.SyntheticDataModule
root: null               # null: the shipped data/synthetic
cache_dir: null          # point clouds are rebuilt from the recipes here (default ~/.cache/effgrasp)
num_points: 2048
rotation: state          # state (33-D, paper) | object (27-D, DGA)
bounds: hand             # joint limits of the gymnasium-robotics ShadowHand, +-0.3 m
batch_size: 128
eval_batch_size: null
num_workers: 0
seed: ${seed}
val_split: val
downsample: true
max_grasps_per_object: null
grasps_per_cloud: 1      # >1: groups of grasps of one object share a point subset, encoded once
families: null           # keep only these shape families, e.g. [box, sphere] (null: all)
exclude_families: []     # drop these families, e.g. [mug, torus, l_shape] (train on the rest)
hand_convention: null     # null: gymnasium_mjcf (made on the simulated hand)
