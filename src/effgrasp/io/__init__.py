"""Grasp files (`effgrasp.grasps/1`), dataset formats (DGA's layout) and checkpoint weights."""

from effgrasp.io.checkpoint import load_weights, weights_mismatch
from effgrasp.io.dga import (
    GraspRecords,
    read_dga_grasps,
    read_object_pcds,
    read_split_json,
    write_dga_grasps,
    write_object_pcds,
    write_split_json,
)
from effgrasp.io.grasps import (
    FORMAT,
    STATE_DIM,
    default_hand,
    load_grasps,
    load_object,
    save_grasps,
    validate_grasps,
)

__all__ = [
    "FORMAT",
    "STATE_DIM",
    "GraspRecords",
    "default_hand",
    "load_grasps",
    "load_object",
    "load_weights",
    "read_dga_grasps",
    "read_object_pcds",
    "read_split_json",
    "save_grasps",
    "validate_grasps",
    "weights_mismatch",
    "write_dga_grasps",
    "write_object_pcds",
    "write_split_json",
]
