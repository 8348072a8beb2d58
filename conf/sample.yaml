# effgrasp-sample: grasps from a checkpoint for an object mesh or a dataset split.
#   effgrasp-sample object=mug.obj object_scale=0.001 n=32 nfe=100 guidance=eff out=grasps.pt rerun=traj.rrd
#   effgrasp-sample data=synthetic split=test n=16 guidance=none
#   effgrasp-sample -m guidance.scale=0,10,30 object=mug.obj   # sensitivity sweep, summary table at the end
defaults:
  - _self_
  - paths: default
  - data: null
  - guidance: eff
  - energy: eff
  - hydra: default
  - study: null
  - optional local: default

task_name: sample
ckpt_path: checkpoints/synthetic_small.ckpt
object: null             # a mesh file (.obj/.stl/.ply/.glb) in metres x object_scale
object_scale: 1.0
objects_file: null       # several meshes in one run: a JSON list of {"name", "mesh_path", "scale"}
size_check: warn         # an object whose largest extent is outside 1-50 cm: warn | error | off
sdf_resolution: null     # object= / objects_file=: SDF grid nodes per axis, an int or [nx, ny, nz] (null: 64);
                         # finer for parts thinner than ~2.5 mm (the grid then warns); kept in the grasp
                         # file, so effgrasp-eval's Pen reads the same grid
centre_objects: true     # object= / objects_file=: sample each mesh moved to its centre of mass (where
                         # the training objects sit) and move the grasps back into the file's frame
object_points: null      # object points the network sees (null: as many as it was trained on)
split: test              # with data=...: the split whose objects are sampled
max_objects: null        # with data=...: at most this many objects
n: 32                    # grasps per object
nfe: 100                 # sampling steps (paper: 100)
method: null             # euler | heun (flow), ancestral (ddpm); null: the checkpoint's
seed: 0
device: cpu              # cpu | cuda
hand_urdf: null          # the dataset's hand URDF, where it is not the gymnasium-robotics MJCF
n_surface_points: 512    # hand points for the energies. 512 holds Suc.6 against 2048 on 270 test
                         # grasps at NFE 20 (pybullet +1.5 [-2.6, +5.9], MuJoCo +1.5 [-3.3, +6.7]
                         # points; docs/results/guidance_cost) at a quarter of the energy's cost
out: ${paths.output_dir}/grasps.pt
evaluate: false          # also simulate the grasps (effgrasp.sim) and add Suc.6/Suc.1/Pen/Div
eval_workers: null       # simulation processes (null: all cores)
eval_engine: both        # pybullet | mujoco | both (both: Suc.6 of each engine and their agreement)
rerun: null              # write the sampling trajectories of the first object here (.rrd)
rerun_grasps: 4
rerun_mode: points       # points | mesh
