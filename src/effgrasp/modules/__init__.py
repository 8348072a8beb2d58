"""LightningModules: FlowMatchingModule (EFF-Grasp) and DiffusionModule (DDPM baseline)."""

from .base import CHECKPOINT_FORMAT, GraspGenerationModule, checkpoint_kind, load_module
from .diffusion import DiffusionModule
from .flow_matching import FlowMatchingModule

__all__ = [
    "CHECKPOINT_FORMAT",
    "DiffusionModule",
    "FlowMatchingModule",
    "GraspGenerationModule",
    "checkpoint_kind",
    "load_module",
]
