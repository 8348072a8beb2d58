"""Grasp datasets in the layout DGA distributes (DexGraspNet, UniDexGrasp, DexGRAB, RealDex,
MultiDex), which the embedded synthetic dataset uses too.

Files (see ../shared/REFERENCE.md):
- grasps `.pt`: `{"info": {"num_per_object": {...}, ...}, "metadata": [...]}`; each
  metadata entry is a dict with `rotations` (3, 3), `joint_positions` (J,),
  `translations` (3,), `object_name`, `scale` (a number; required where the dataset's
  convention applies it, `require_scale=True`), or for MultiDex a tuple
  `(qpos (33,), object_rot_mat (3, 3), object_name, ...)`;
- `grasp.json`: `{"_train_split": [...], "_test_split": [...], "_all_split": [...]}`;
- `object_pcds_nors.pkl`: `{name: (N, 6) xyz + normal}`.

Frames. DGA's loaders rotate the object by `rotations.T` and keep the hand unrotated at
`translations`, so in the object's own (canonical) frame the hand has rotation
`R = rotations` and translation `t = R @ translations`. MultiDex stores the object
rotation instead: points are `R_o p`, the hand sits unrotated at `qpos[:3]` in that
rotated frame, so canonically `R = R_o^T`, `t = R_o^T qpos[:3]` (DGA's loader ignores
`qpos[3:9]`, and so do we). `read_dga_grasps` returns canonical-frame 33-D states
`[t, rot6d(R), q]`; `write_dga_grasps` inverts that. Rotations must be proper rotations:
R^T R = I within `ROTATION_TOL` and det R = +1.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError

from ..atomic import atomic_write_bytes
from ..hand.rotation import matrix_to_rot6d, rot6d_to_matrix

__all__ = [
    "GraspRecords",
    "ROTATION_TOL",
    "atomic_write_bytes",
    "read_dga_grasps",
    "write_dga_grasps",
    "read_split_json",
    "write_split_json",
    "read_object_pcds",
    "write_object_pcds",
]

_DICT_FIELDS = {"rotations": (3, 3), "translations": (3,)}

#: Largest |R^T R - I| entry accepted for a stored rotation. The files hold float32
#: matrices (deviations ~1e-6); a sheared or scaled matrix is off by far more.
ROTATION_TOL = 1e-3


@dataclass
class GraspRecords:
    """Grasps of a dataset file, in canonical object frames.

    Attributes:
        states: (N, 9 + J) float32 `[t, rot6d(R), q]`, metres / radians.
        object_names: N object names.
        scales: (N,) float64 object scale of each grasp as stored in the file (1.0 where
            the file has none and none is required).
        info: the file's `info` dict.
        source: the file read.
    """

    states: torch.Tensor
    object_names: list[str]
    scales: torch.Tensor
    info: dict = field(default_factory=dict)
    source: Path | None = None

    def __len__(self) -> int:
        return int(self.states.shape[0])


def _torch_save_atomic(obj: object, path: Path) -> None:
    import io

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def _as_array(value, path: Path, index: int, name: str, shape: tuple[int, ...] | None) -> np.ndarray:
    try:
        arr = np.asarray(value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: grasp {index}: field '{name}' is not numeric ({exc})") from exc
    if shape is not None and arr.shape != shape:
        raise InputError(f"{path}: grasp {index}: field '{name}' has shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{path}: grasp {index}: field '{name}' contains NaN or inf")
    return arr


def _scale_value(value, path: Path, index: int) -> float:
    """One grasp's `scale` as a Python float, > 0.

    A float32 (or float16) scalar keeps the decimal it was written from where that is the
    shortest one that rounds to it (float32 0.12 gives 0.12, not 0.11999999731779099).
    """
    arr = _as_array(value, path, index, "scale", None)
    if arr.size != 1:
        raise InputError(f"{path}: grasp {index}: field 'scale' has shape {arr.shape}, expected one number")
    raw = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    if raw.dtype in (np.float32, np.float16):
        scale = float(str(raw.reshape(-1)[0]))  # numpy prints the shortest round-trip decimal
    else:
        scale = float(arr.reshape(-1)[0])
    if not scale > 0.0:
        raise InputError(f"{path}: grasp {index}: field 'scale' is {scale}, expected a number > 0")
    return scale


def _check_rotations(rots: np.ndarray, path: Path, field_name: str) -> None:
    """Refuse any (N, 3, 3) matrix that is not a proper rotation (vectorised over grasps).

    Raises:
        InputError: naming the first bad grasp, its largest |R^T R - I| entry or its
            determinant, and how many grasps are bad.
    """
    if not len(rots):
        return
    gram = np.einsum("nji,njk->nik", rots, rots)  # R^T R
    deviation = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rots)
    bad = np.nonzero((deviation > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL))[0]
    if len(bad):
        i = int(bad[0])
        more = f" ({len(bad)} grasps in all)" if len(bad) > 1 else ""
        raise InputError(f"{path}: grasp {i}: field '{field_name}' is not a rotation matrix: largest |R^T R - I| "
                         f"entry {deviation[i]:.4g}, det {det[i]:.4f} (expected R^T R = I within {ROTATION_TOL:g} "
                         f"and det +1){more}")


def read_dga_grasps(path: str | Path, layout: str = "dict", n_joints: int = 24,
                    require_scale: bool = False) -> GraspRecords:
    """Read a DGA-layout grasp file into canonical-frame states.

    Args:
        path: the `.pt` file.
        layout: "dict" (per-grasp dicts) or "multidex" (per-grasp tuples).
        n_joints: joints per grasp (24 for ShadowHand).
        require_scale: every dict entry must have `scale` (datasets whose point clouds
            and meshes are multiplied or divided by it); False lets a missing one be 1.0.

    Returns:
        The grasps.

    Raises:
        FileNotFoundError: no such file.
        InputError: not a grasp file of that layout; the message names the grasp index
            and field for malformed entries (a missing required `scale`, a scale <= 0, a
            matrix that is not a rotation).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"grasp file not found: {path}")
    if layout not in ("dict", "multidex"):
        raise ValueError(f"layout must be 'dict' or 'multidex', got {layout!r}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # pickle/zip errors come in many types
        raise InputError(f"{path}: not a readable torch file ({exc})") from exc
    if not isinstance(data, dict) or "metadata" not in data:
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise InputError(f"{path}: expected a dict with keys 'info' and 'metadata', got {keys}")
    metadata = data["metadata"]
    n = len(metadata)
    states = np.zeros((n, 9 + n_joints), dtype=np.float64)
    rots = np.zeros((n, 3, 3))
    stored_rots = np.zeros((n, 3, 3))  # the matrices as the file has them, checked below
    names, scales = [], np.ones(n, dtype=np.float64)
    for i, entry in enumerate(metadata):
        if layout == "dict":
            if not isinstance(entry, dict):
                raise InputError(f"{path}: grasp {i}: expected a dict entry, got {type(entry).__name__}")
            for key in ("rotations", "joint_positions", "translations", "object_name"):
                if key not in entry:
                    raise InputError(f"{path}: grasp {i}: missing field '{key}' (has {sorted(entry)})")
            rot = _as_array(entry["rotations"], path, i, "rotations", (3, 3))
            trans = _as_array(entry["translations"], path, i, "translations", (3,))
            joints = _as_array(entry["joint_positions"], path, i, "joint_positions", (n_joints,))
            if "scale" in entry:
                scales[i] = _scale_value(entry["scale"], path, i)
            elif require_scale:
                raise InputError(f"{path}: grasp {i}: missing field 'scale' (has {sorted(entry)}); this dataset's "
                                 f"point clouds and meshes are scaled by each grasp's scale, so it is required")
            hand_rot, hand_t = rot, rot @ trans
            stored_rots[i] = rot
            names.append(str(entry["object_name"]))
        else:
            if not isinstance(entry, (tuple, list)) or len(entry) < 3:
                raise InputError(f"{path}: grasp {i}: expected a tuple (qpos, object_rot_mat, object_name, ...)")
            qpos = _as_array(entry[0], path, i, "qpos", (9 + n_joints,))
            obj_rot = _as_array(entry[1], path, i, "object_rot_mat", (3, 3))
            hand_rot, hand_t, joints = obj_rot.T, obj_rot.T @ qpos[:3], qpos[9:]
            stored_rots[i] = obj_rot
            names.append(str(entry[2]))
        rots[i] = hand_rot
        states[i, :3] = hand_t
        states[i, 9:] = joints
    _check_rotations(stored_rots, path, "rotations" if layout == "dict" else "object_rot_mat")
    states_t = torch.from_numpy(states).float()
    if n:
        states_t[:, 3:9] = matrix_to_rot6d(torch.from_numpy(rots).float())
    return GraspRecords(states=states_t, object_names=names, scales=torch.from_numpy(scales),
                        info=dict(data.get("info", {})), source=path)


def write_dga_grasps(path: str | Path, states: torch.Tensor, object_names: list[str], scales, info: dict | None = None,
                     extra_fields: list[dict] | None = None) -> None:
    """Write canonical-frame states as a DGA dict-layout grasp file (atomically).

    Args:
        path: destination `.pt`.
        states: (N, 9 + J) `[t, rot6d(R), q]`.
        object_names: N names.
        scales: N scales (or one float for all).
        info: extra `info` entries; `num_per_object` is computed here.
        extra_fields: optional N dicts merged into each metadata entry (e.g. simulation
            results).
    """
    states = torch.as_tensor(states, dtype=torch.float32).detach().cpu()
    n = states.shape[0]
    if len(object_names) != n:
        raise ValueError(f"{len(object_names)} object names for {n} states")
    scales = np.broadcast_to(np.asarray(scales, dtype=np.float64), (n,))
    rot = rot6d_to_matrix(states[:, 3:9])
    trans = torch.einsum("nji,nj->ni", rot, states[:, :3])  # R^T t
    counts: dict[str, int] = {}
    metadata = []
    for i in range(n):
        entry = {
            "rotations": rot[i].clone(),
            "joint_positions": states[i, 9:].clone(),
            "translations": trans[i].clone(),
            "object_name": object_names[i],
            "scale": float(scales[i]),
        }
        if extra_fields is not None:
            entry.update(extra_fields[i])
        metadata.append(entry)
        counts[object_names[i]] = counts.get(object_names[i], 0) + 1
    full_info = dict(info or {})
    full_info["num_per_object"] = counts
    _torch_save_atomic({"info": full_info, "metadata": metadata}, Path(path))


def read_split_json(path: str | Path) -> dict[str, list[str]]:
    """Read `grasp.json` into {"train": [...], "test": [...], "all": [...]} (+ "val" if present).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, or the `_train_split` / `_test_split` lists are missing.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"split file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    out = {}
    for key in ("train", "test", "val", "all"):
        value = data.get(f"_{key}_split")
        if value is None:
            if key in ("train", "test"):
                raise InputError(f"{path}: missing '_{key}_split' (expected lists '_train_split', '_test_split', "
                                 f"'_all_split')")
            continue
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise InputError(f"{path}: '_{key}_split' must be a list of object names")
        out[key] = value
    out.setdefault("all", sorted(set(out["train"]) | set(out["test"]) | set(out.get("val", []))))
    return out


def write_split_json(path: str | Path, splits: dict[str, list[str]]) -> None:
    """Write a `grasp.json` split file (atomically) from {"train": ..., "val": ..., "test": ...}."""
    payload = {f"_{k}_split": list(v) for k, v in splits.items()}
    if "_all_split" not in payload:
        payload["_all_split"] = sorted({n for v in splits.values() for n in v})
    atomic_write_bytes(path, (json.dumps(payload, indent=1) + "\n").encode())


def read_object_pcds(path: str | Path) -> dict[str, np.ndarray]:
    """Read `object_pcds_nors.pkl`: {name: (N, 6) float32 xyz + normal} (or (N, 3) xyz only).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a pickle of name -> (N, 3|6) arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"object point-cloud file not found: {path}")
    try:
        with path.open("rb") as handle:
            data = pickle.load(handle)
    except Exception as exc:
        raise InputError(f"{path}: not a readable pickle ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a dict name -> (N, 6) array, got {type(data).__name__}")
    out = {}
    for name, cloud in data.items():
        arr = np.asarray(cloud, dtype=np.float32)
        if arr.ndim != 2 or arr.shape[1] not in (3, 6) or arr.shape[0] == 0:
            raise InputError(f"{path}: object '{name}': expected an (N, 6) xyz+normal array, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise InputError(f"{path}: object '{name}': point cloud contains NaN or inf")
        out[str(name)] = arr
    return out


def write_object_pcds(path: str | Path, clouds: dict[str, np.ndarray]) -> None:
    """Write {name: (N, 6) xyz + normal} as a pickle (atomically)."""
    payload = {k: np.asarray(v, dtype=np.float32) for k, v in clouds.items()}
    atomic_write_bytes(path, pickle.dumps(payload, protocol=4))
