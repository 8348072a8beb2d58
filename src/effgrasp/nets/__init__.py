"""Networks: a PointNet++-style object encoder and a SceneDiffuser/DGA-style U-Net."""

from .config import PRESETS, EncoderConfig, NetConfig, UNetConfig, net_config
from .model import ObjectConditionedNet, build_net
from .pointnet import PointNetEncoder, farthest_point_sample, knn_group
from .unet import UNet, timestep_embedding

__all__ = [
    "PRESETS",
    "EncoderConfig",
    "NetConfig",
    "ObjectConditionedNet",
    "PointNetEncoder",
    "UNet",
    "UNetConfig",
    "build_net",
    "farthest_point_sample",
    "knn_group",
    "net_config",
    "timestep_embedding",
]
