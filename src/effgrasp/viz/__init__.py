"""Rerun recordings of objects, hands and sampling trajectories (files; `rerun FILE.rrd` plays them)."""

from .recording import MODES, sim_text, write_trajectory_recording

__all__ = ["MODES", "sim_text", "write_trajectory_recording"]
