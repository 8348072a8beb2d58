"""Rerun recordings of sampling trajectories: the object, hands at every ODE step, energies.

A recording has
- `object`: the object mesh (static), and `object/name` its name (text) when given;
- `grasps/{i}/hand`: grasp i's hand on the `flow_step` timeline (the sampling step, for
  the DDPM's denoising steps too, so flow and DDPM recordings play side by side), as a
  mesh or as its surface points;
- `energy/{term}/{i}`: ERF, SPF, SRF and the total of grasp i per step (scalars);
- `sim/{i}`: the final simulation verdict of grasp i (text), when given; with two
  engines each engine's verdict.

Files are written, never shown: play one back with `rerun FILE.rrd` (several files:
`rerun a.rrd b.rrd`; every file is its own recording, with a fresh recording id, so two
runs' files of one name do not merge). Writing uses a temporary file and a rename, so a
crash leaves no truncated `.rrd`.

In mesh mode a hand's triangles and colour are logged once (static) and only its
vertices per step: the topology never changes, and re-logging it every step doubled the
file (4 grasps x 11 steps of a mug: 11.7 MB before, 5.9 MB now).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np
import torch
import trimesh

from ..atomic import atomic_path

__all__ = ["MODES", "sim_text", "write_trajectory_recording"]

MODES = ("mesh", "points")
_COLOURS = np.array([[230, 97, 0], [93, 58, 155], [0, 158, 115], [204, 121, 167], [0, 114, 178], [213, 94, 0]],
                    dtype=np.uint8)


def write_trajectory_recording(
    path: str | os.PathLike[str],
    object_mesh: trimesh.Trimesh,
    hand,
    trajectory: torch.Tensor,
    energies: dict[str, torch.Tensor] | None = None,
    sim_results: list[dict] | None = None,
    mode: str = "mesh",
    name: str = "effgrasp",
    times: torch.Tensor | None = None,
    object_name: str | None = None,
) -> Path:
    """Write one `.rrd` with the object and the hands along their sampling trajectories.

    Args:
        path: output `.rrd`.
        object_mesh: the object in its frame (metres).
        hand: `HandModel` that poses the states.
        trajectory: (S + 1, n, 33) de-normalised canonical states, step 0 = noise.
        energies: optional {"total"|"erf"|"spf"|"srf": (S + 1, n)} per-step energies.
        sim_results: optional n per-grasp results (`suc6`, `suc1`, `pen_mm`, ...).
        mode: "mesh" (posed hand meshes) or "points" (hand surface points; lighter).
        name: rerun application id.
        times: optional (S + 1,) flow times, logged on a `flow_time` timeline too.
        object_name: the object's name, logged as `object/name`.

    Returns:
        The written path.

    Raises:
        ValueError: unknown mode or a trajectory not shaped (S + 1, n, 33).
    """
    import rerun as rr

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if trajectory.dim() != 3 or trajectory.shape[-1] != hand.dim:
        raise ValueError(f"trajectory must be (steps, grasps, {hand.dim}), got {tuple(trajectory.shape)}")
    path = Path(path)
    # A unique temp file, renamed when complete and removed on failure: a reader never
    # sees half a recording, and two writers of one path do not share a temp file.
    with atomic_path(path) as tmp:
        # A fresh id per file: the viewer merges files of one (application, recording) id,
        # and every run names its recordings alike (epoch000_guided.rrd).
        rec = rr.RecordingStream(name, recording_id=f"{path.stem}-{uuid.uuid4().hex[:12]}")
        rec.save(str(tmp))
        rec.log("object", rr.Mesh3D(vertex_positions=np.asarray(object_mesh.vertices, dtype=np.float32),
                                    triangle_indices=np.asarray(object_mesh.faces, dtype=np.uint32),
                                    vertex_normals=np.asarray(object_mesh.vertex_normals, dtype=np.float32),
                                    albedo_factor=[0.75, 0.75, 0.78]), static=True)
        if object_name:
            rec.log("object/name", rr.TextDocument(str(object_name)), static=True)
        traj = trajectory.detach().float().cpu()
        steps, n = traj.shape[:2]
        with torch.no_grad():
            points = hand.surface_points(traj.reshape(-1, hand.dim).to(hand.device)).cpu().reshape(steps, n, -1, 3) \
                if mode == "points" else None
        for s in range(steps):
            rec.set_time("flow_step", sequence=s)
            if times is not None:
                rec.set_time("flow_time", duration=float(times[s]))
            for i in range(n):
                colour = _COLOURS[i % len(_COLOURS)]
                if mode == "points":
                    rec.log(f"grasps/{i}/hand", rr.Points3D(points[s, i].numpy(), colors=colour, radii=0.0015))
                else:
                    mesh = hand.mesh(traj[s, i])
                    if s == 0:
                        rec.log(f"grasps/{i}/hand", rr.Mesh3D.from_fields(
                            triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                            albedo_factor=(colour / 255.0).tolist()), static=True)
                    rec.log(f"grasps/{i}/hand",
                            rr.Mesh3D.from_fields(vertex_positions=np.asarray(mesh.vertices, dtype=np.float32)))
                for term, values in (energies or {}).items():
                    rec.log(f"energy/{term}/{i}", rr.Scalars([float(values[s, i])]))
        if sim_results:
            rec.set_time("flow_step", sequence=steps - 1)
            for i, res in enumerate(sim_results[:n]):
                rec.log(f"sim/{i}", rr.TextLog(sim_text(i, res)))
        rec.flush()
        del rec  # closes the file sink
    return path


def _verdict(res: dict) -> str:
    return "holds (Suc.6)" if res.get("suc6") else ("Suc.1 only" if res.get("suc1") else "fails")


def sim_text(i: int, res: dict) -> str:
    """One grasp's simulation verdict as a line: with two engines (`res["engines"]`),
    each engine's, since they can disagree; Pen does not depend on the engine."""
    engines = res.get("engines") or {}
    if len(engines) > 1:
        verdict = "; ".join(f"{name}: {_verdict(v)}" for name, v in engines.items())
    else:
        verdict = _verdict(res)
    pen = res.get("pen_mm")
    return f"grasp {i}: {verdict}" + (f", pen {pen:.1f} mm" if pen is not None else "")
