"""Rerun recording of objects, hands and sampling trajectories."""
