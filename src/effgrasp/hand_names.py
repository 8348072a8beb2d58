"""The names of hand descriptions and of state conventions, in one torch-free place.

Grasp files, checkpoints and the evaluators compare these strings: the simulators run
one hand (`GYMNASIUM_HAND`), and a grasp file whose record names another is refused
rather than judged (docs/datasets.md, "Hand convention"). `effgrasp.sim.evaluate` reads
them at import, before any torch is loaded, so this module imports nothing.
"""

from __future__ import annotations

__all__ = ["DGA_HAND", "GYMNASIUM_HAND", "HAND_CONVENTIONS"]

#: The record name of the gymnasium-robotics ShadowHand (MJCF): the hand both simulators run.
GYMNASIUM_HAND = "shadowhand_gymnasium_robotics"

#: The record name of states in DGA's ShadowHand URDF convention posed without that URDF.
DGA_HAND = "shadowhand_dga_urdf"

#: Whose hand a dataset's states pose (`data_modules`' `hand_convention`).
HAND_CONVENTIONS = ("dga_urdf", "gymnasium_mjcf")
