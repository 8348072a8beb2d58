# Trains in minutes on 2 CPU cores: d_model 128, 2 blocks, 4 heads, 8 object tokens x 128.
_target_: effgrasp.nets.build_net
preset: small
d_x: ${state_dim:${data.rotation}}
