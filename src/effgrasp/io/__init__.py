"""Grasp files (`effgrasp.grasps/1`) and dataset formats (DGA's layout)."""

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
    "read_dga_grasps",
    "read_object_pcds",
    "read_split_json",
    "save_grasps",
    "validate_grasps",
    "write_dga_grasps",
    "write_object_pcds",
    "write_split_json",
]
