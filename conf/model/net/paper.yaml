# DGA / SceneDiffuser sizes: d_model 512, 4 blocks, 8 heads, 8 object tokens x 512.
_target_: effgrasp.nets.build_net
preset: paper
d_x: ${state_dim:${data.rotation}}
