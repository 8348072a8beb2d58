"""Rerun recordings of objects, hands and sampling trajectories (files; `rerun FILE.rrd` plays them)."""

from .recording import MODES, write_trajectory_recording

__all__ = ["MODES", "write_trajectory_recording"]
