"""Grasp files: what the sampler writes and the evaluator reads.

A grasp file is a `torch.save`d dict (format "effgrasp.grasps/1"):

- ``format``: "effgrasp.grasps/1"
- ``states``: (N, 33) float32, de-normalised, object frame (DESIGN.md state layout)
- ``object_index``: (N,) int64 into ``objects``
- ``objects``: list of dicts, each ``{"name", "mesh_path", "scale", "mesh_sha256"}`` or, for
  procedural shapes, ``{"name", "recipe": {"family", "seed"}, "scale"}``; ``mesh_sha256``
  (written by `save_grasps`, optional; `mesh_digest`) pins the mesh file, with a .gltf's
  external buffers: `load_object` refuses a file that has changed since
- ``hand``: the hand description, e.g. ``{"name": "shadowhand_gymnasium_robotics",
  "mjcf": "<path>"}``
- ``meta``: sampler settings and anything else (JSON-like values)
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from effgrasp.atomic import atomic_write_bytes
from effgrasp.errors import MeshError
from effgrasp.hand_names import DGA_HAND, GYMNASIUM_HAND, HAND_CONVENTIONS

__all__ = [
    "FORMAT",
    "STATE_DIM",
    "default_hand",
    "load_grasps",
    "load_object",
    "mesh_digest",
    "save_grasps",
    "validate_grasps",
]

log = logging.getLogger(__name__)

FORMAT = "effgrasp.grasps/1"
STATE_DIM = 33


def default_hand() -> dict:
    """Description of the default hand (gymnasium-robotics ShadowHand)."""
    try:
        from effgrasp.hand.assets import shadowhand_mjcf_path

        mjcf = str(shadowhand_mjcf_path())
    except FileNotFoundError:
        mjcf = None
    return {"name": GYMNASIUM_HAND, "mjcf": mjcf}


def hand_record(hand: Any | None, convention: str | None) -> dict:
    """The hand record to store beside states: whose hand they pose.

    `hand.record()` (default: the gymnasium hand's), except that states in DGA's URDF
    convention (a DGA dataset's, or a model trained on one) posed on the gymnasium hand,
    that is without `hand_urdf`, are labelled as DGA's: they are not poses of the
    simulated hand, and `effgrasp.sim.evaluate` refuses them rather than judging other
    grasps (docs/datasets.md, "Hand convention").

    Args:
        hand: the `HandModel` the states were sampled or scored with, or None.
        convention: `HAND_CONVENTIONS` member, or None (the hand's own).
    """
    record = dict(hand.record()) if hand is not None else default_hand()
    if convention == "dga_urdf" and record.get("name") == GYMNASIUM_HAND:
        return {"name": DGA_HAND, "convention": "dga_urdf",
                "note": "states pose DGA's ShadowHand URDF (sr_grasp_description), not the simulated MJCF hand"}
    return record


def _object_entry(obj: Any, i: int) -> dict:
    if isinstance(obj, dict):
        entry = dict(obj)
    elif hasattr(obj, "name") and hasattr(obj, "mesh"):  # an ObjectModel
        recipe = getattr(obj.mesh, "metadata", {}).get("effgrasp_shape")
        entry = {"name": obj.name, "scale": float(getattr(obj, "scale", 1.0))}
        if getattr(obj, "mesh_path", None):
            entry["mesh_path"] = str(obj.mesh_path)
        elif recipe:
            entry["recipe"] = {"family": recipe["family"], "seed": int(recipe["seed"])}
        else:
            raise ValueError(
                f"objects[{i}] ({obj.name}): an in-memory mesh with neither mesh_path nor a procedural recipe "
                "cannot be written to a grasp file; save the mesh and pass {'name', 'mesh_path', 'scale'}"
            )
    else:
        raise ValueError(
            f"objects[{i}]: expected a dict or an ObjectModel, got {type(obj).__name__}"
        )
    entry.setdefault("scale", 1.0)
    entry.setdefault("mesh_path", None)
    if entry["mesh_path"] and "mesh_sha256" not in entry and Path(entry["mesh_path"]).is_file():
        entry["mesh_sha256"] = mesh_digest(entry["mesh_path"])
    return entry


def mesh_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) that pins the object a grasp file's grasps were made for.

    The digest of the file's bytes; for a .gltf that keeps its geometry in external
    buffers (`"buffers": [{"uri": "mesh.bin"}]`, read beside it), of the file's bytes
    followed by each such buffer's SHA-256, in the file's order, so that rewriting a
    buffer changes it too. Images do not change the shape and are left out, as are an
    OBJ's .mtl; every other file (a .gltf with embedded buffers included) has the digest
    of its bytes alone, as before.

    Raises:
        MeshError: a .gltf that is not JSON or names a buffer that is not there.
    """
    path = Path(path)
    data = path.read_bytes()
    digest = hashlib.sha256(data)
    if path.suffix.lower() == ".gltf":
        for buffer in _gltf_buffers(path, data):
            digest.update(hashlib.sha256(buffer.read_bytes()).digest())
    return digest.hexdigest()


def _pin_holds(path: Path, pinned: str) -> bool:
    """`path` is the mesh a grasp file pinned as `pinned` (its `mesh_sha256`)."""
    if mesh_digest(path) == pinned:
        return True
    if path.suffix.lower() == ".gltf" and hashlib.sha256(path.read_bytes()).hexdigest() == pinned:
        # Pinned before the digest covered a .gltf's buffers: the file itself is as it was.
        log.warning("%s: pinned by an older effgrasp, by the .gltf's bytes alone: its external buffers, where the "
                    "geometry lies, cannot be checked; sample again to pin them too", path)
        return True
    return False


def _gltf_buffers(path: Path, data: bytes) -> list[Path]:
    """The external buffer files a .gltf names (`data:` URIs are inside it), in its order."""
    import json
    from urllib.parse import unquote

    try:
        buffers = json.loads(data.decode("utf-8-sig")).get("buffers") or []
    except (ValueError, AttributeError) as exc:  # not UTF-8 or not JSON (ValueErrors), or not a JSON object
        raise MeshError(f"{path}: not a glTF file (its JSON could not be read: {' '.join(str(exc).split())})") from exc
    files = []
    for i, buffer in enumerate(buffers):
        uri = buffer.get("uri") if isinstance(buffer, dict) else None
        if not isinstance(uri, str) or uri.startswith("data:"):
            continue
        file = path.parent / unquote(uri)
        if not file.is_file():
            raise MeshError(f"{path}: buffer {i} ({uri}) is not there ({file}); a .gltf's geometry lies in it")
        files.append(file)
    return files


def _cpu_tensor(x, np_dtype: type, dtype: torch.dtype) -> torch.Tensor:
    """A tensor, array or sequence as a detached, contiguous CPU tensor of `dtype`."""
    if not torch.is_tensor(x):
        x = torch.as_tensor(np.asarray(x, dtype=np_dtype))
    return x.detach().to("cpu", dtype).contiguous()


def save_grasps(
    path: str | os.PathLike[str],
    states: torch.Tensor | np.ndarray,
    object_index: torch.Tensor | np.ndarray | Sequence[int],
    objects: Sequence[Any],
    hand: dict | None = None,
    **meta: Any,
) -> Path:
    """Write a grasp file atomically (temporary file + os.replace).

    Args:
        path: destination (conventionally `.pt`).
        states: (N, 33) de-normalised states.
        object_index: (N,) index into `objects` of each grasp's object.
        objects: object entries (dicts as in the module docstring) or ObjectModels.
        hand: hand description (default: `default_hand()`).
        **meta: sampler settings etc., stored under `meta`.

    Returns:
        The path written.

    Raises:
        ValueError: naming the field, as `validate_grasps`.
    """
    path = Path(path)
    data = {
        "format": FORMAT,
        "states": _cpu_tensor(states, np.float32, torch.float32),
        "object_index": _cpu_tensor(object_index, np.int64, torch.int64),
        "objects": [_object_entry(o, i) for i, o in enumerate(objects)],
        "hand": dict(hand) if hand is not None else default_hand(),
        "meta": dict(meta),
    }
    validate_grasps(data, str(path))
    buffer = io.BytesIO()
    torch.save(data, buffer)
    atomic_write_bytes(path, buffer.getvalue())  # and readable like any other file (mkstemp's is 0600)
    return path


def validate_grasps(data: Any, source: str = "<grasps>") -> dict:
    """Check a loaded grasp dict; raise ValueError naming `source` and the field.

    Returns:
        `data` itself.
    """
    if not isinstance(data, dict):  # one error type for every bad file, as documented
        msg = f"{source}: a grasp file holds a dict, got {type(data).__name__}"
        raise ValueError(msg)  # noqa: TRY004
    fmt = data.get("format")
    if fmt != FORMAT:
        raise ValueError(f"{source}: field 'format' is {fmt!r}, expected {FORMAT!r}")
    for key in ("states", "object_index", "objects"):
        if key not in data:
            raise ValueError(f"{source}: missing field {key!r}")
    states, index, objects = data["states"], data["object_index"], data["objects"]
    if not torch.is_tensor(states) or states.dim() != 2 or states.shape[1] != STATE_DIM:
        shape = (
            tuple(states.shape) if torch.is_tensor(states) else type(states).__name__
        )
        raise ValueError(
            f"{source}: field 'states' must be a (N, {STATE_DIM}) tensor, got {shape}"
        )
    if not states.is_floating_point():
        raise ValueError(
            f"{source}: field 'states' must be floating point, got {states.dtype}"
        )
    bad = ~torch.isfinite(states).all(dim=1)
    if bad.any():
        rows = torch.nonzero(bad).flatten()[:5].tolist()
        raise ValueError(
            f"{source}: field 'states' has NaN/inf in {int(bad.sum())} rows (first: {rows})"
        )
    if (
        not torch.is_tensor(index)
        or index.dim() != 1
        or index.shape[0] != states.shape[0]
    ):
        shape = tuple(index.shape) if torch.is_tensor(index) else type(index).__name__
        raise ValueError(
            f"{source}: field 'object_index' must be a ({states.shape[0]},) tensor, got {shape}"
        )
    if index.dtype not in (torch.int64, torch.int32):
        raise ValueError(
            f"{source}: field 'object_index' must be int64, got {index.dtype}"
        )
    if not isinstance(objects, (list, tuple)) or not objects:
        raise ValueError(
            f"{source}: field 'objects' must be a non-empty list of object entries"
        )
    if index.numel() and (int(index.min()) < 0 or int(index.max()) >= len(objects)):
        raise ValueError(
            f"{source}: field 'object_index' has values in [{int(index.min())}, {int(index.max())}], "
            f"outside [0, {len(objects) - 1}] (there are {len(objects)} objects)"
        )
    for i, entry in enumerate(objects):
        if not isinstance(entry, dict) or "name" not in entry:
            raise ValueError(f"{source}: objects[{i}] must be a dict with a 'name'")
        recipe = entry.get("recipe")
        if not entry.get("mesh_path") and not recipe:
            raise ValueError(
                f"{source}: objects[{i}] ({entry['name']}) has neither 'mesh_path' nor 'recipe'"
            )
        if recipe and (
            not isinstance(recipe, dict)
            or "family" not in recipe
            or "seed" not in recipe
        ):
            raise ValueError(
                f"{source}: objects[{i}].recipe must be {{'family', 'seed'}}, got {recipe!r}"
            )
        scale = entry.get("scale", 1.0)
        if not isinstance(scale, (int, float)) or not scale > 0:
            raise ValueError(
                f"{source}: objects[{i}].scale must be a positive number, got {scale!r}"
            )
    return data


def load_grasps(path: str | os.PathLike[str]) -> dict:
    """Read and validate a grasp file.

    Returns:
        The dict described in the module docstring (`hand` and `meta` filled in if absent).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a grasp file, or a field is malformed (the message names both).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a grasp file (a .pt written by effgrasp-sample or "
                         f"effgrasp-data export)")
    if not path.is_file():
        raise FileNotFoundError(f"grasp file {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle errors, truncated files, non-torch files
        raise ValueError(f"{path}: not a grasp file: expected a torch file written by effgrasp-sample or "
                         f"effgrasp-data export; {_unreadable(path, exc)}") from exc
    validate_grasps(data, str(path))
    data.setdefault("hand", default_hand())
    data.setdefault("meta", {})
    data["object_index"] = data["object_index"].to(torch.int64)
    return data


def _unreadable(path: Path, exc: Exception) -> str:
    """Why `torch.load(path, weights_only=True)` failed, in a clause: not a torch file at
    all (a mesh, say), or what torch refused in one (without torch's advice to load it
    with weights_only=False, which would run whatever code the file holds)."""
    with open(path, "rb") as handle:
        head = handle.read(4)
    if not head.startswith((b"PK\x03\x04", b"\x80")):  # torch.save's zip, or its legacy pickle
        from effgrasp.objects.loading import MESH_SUFFIXES

        mesh = path.suffix.lower() in MESH_SUFFIXES
        return "this is not a torch file" + (
            f" (a {path.suffix} mesh? sample grasps for it with effgrasp-sample object={path})" if mesh else "")
    detail = " ".join(str(exc).split())
    refused = re.search(r"WeightsUnpickler error: (.*?)(?: Please use| Check the documentation|$)", detail)
    if refused:
        return f"torch refused what it holds ({refused.group(1).rstrip('. ')})"
    return f"torch could not read it ({type(exc).__name__}: {detail.split('. ')[0].rstrip('.')})"  # a truncated file


def load_object(entry: dict, **kwargs: Any):
    """Build the ObjectModel of a grasp file's object entry.

    Args:
        entry: `{"name", "mesh_path", "scale"}` or `{"name", "recipe": {"family", "seed"}, "scale"}`,
            optionally with "sdf_resolution" (an int or three: the SDF grid's nodes per axis).
        **kwargs: passed to ObjectModel (e.g. `n_points`, `seed`, `cache_dir`); an
            `sdf_resolution` here wins over the entry's.

    Returns:
        `effgrasp.objects.ObjectModel`.
    """
    from effgrasp.objects import ObjectModel, make_shape

    scale = float(entry.get("scale", 1.0))
    if entry.get("sdf_resolution") is not None and "sdf_resolution" not in kwargs:
        # the grid the grasps were sampled with (effgrasp-sample sdf_resolution=), so Pen reads the same one
        res = entry["sdf_resolution"]
        kwargs["sdf_resolution"] = int(res) if isinstance(res, int) else tuple(int(r) for r in res)
    if entry.get("mesh_path"):
        mesh, pinned = Path(entry["mesh_path"]), entry.get("mesh_sha256")
        if pinned and mesh.is_file() and not _pin_holds(mesh, pinned):
            # The grasps were made for the file as it was; on another object their verdicts
            # would be wrong without a sign of it.
            what = "the mesh file or a buffer it names has" if mesh.suffix.lower() == ".gltf" else "the mesh file has"
            raise MeshError(f"{mesh}: {what} changed since the grasps of object {entry['name']!r} were written "
                            f"(its SHA-256 differs from the grasp file's mesh_sha256); sample again for the new "
                            f"mesh, or delete the entry's 'mesh_sha256' to use it anyway")
        return ObjectModel.from_file(
            entry["mesh_path"], scale=scale, name=entry["name"], **kwargs
        )
    recipe = entry["recipe"]
    mesh = make_shape(recipe["family"], int(recipe["seed"]))
    return ObjectModel.from_trimesh(mesh, name=entry["name"], scale=scale, **kwargs)
