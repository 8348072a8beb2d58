# MultiDexDataModule: DGA's release of the dataset; bring the files and set data.root (or EFFGRASP_MULTIDEX_ROOT).
_target_: data_modules.multidex.MultiDexDataModule
root: ${oc.env:EFFGRASP_MULTIDEX_ROOT,null}   # a folder (docs/datasets.md); with ~ quote it: 'data.root="~/multidex"'
num_points: 2048
rotation: state          # state (33-D, paper) | object (27-D, DGA: object rotated by R^T)
bounds: null             # null: dga (DGA's fixed bounds), or hand for hand_convention=gymnasium_mjcf | hand (joint limits, +-0.3 m) | data
batch_size: 128
eval_batch_size: null
num_workers: 0
seed: ${seed}
val_split: test
downsample: true
max_grasps_per_object: null
grasps_per_cloud: 1      # >1: groups of grasps of one object share a point subset, encoded once
hand_convention: null     # null: dga_urdf (the states pose DGA's URDF hand); gymnasium_mjcf for files made on the simulated hand
