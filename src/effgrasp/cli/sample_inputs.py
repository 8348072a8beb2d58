"""What `effgrasp-sample` reads: the objects to sample for and the checkpoint, checked before any work.

The objects come from one of `object=MESH` (with `object_scale=S`), `objects_file=LIST.json`
or `data=DATASET`; `object_points` is how many of each object's points the network sees.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import hydra
from omegaconf import DictConfig

from ..errors import ConfigError, InputError
from .config import project_fallback
from .errors import UserError, one_line

if TYPE_CHECKING:
    from effgrasp.modules import GraspGenerationModule

__all__ = ["checkpoint_path", "object_entries", "object_points", "read_objects_file"]


def _is_scale(value) -> bool:
    """A mesh scale: a finite number > 0 (metres per mesh unit; booleans are not numbers here)."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and 0.0 < float(value) < float("inf")


def read_objects_file(path: Path) -> list[dict]:
    """Entries of an `objects_file`: a JSON list of {"name", "mesh_path", "scale"}.

    A relative `mesh_path` is read against the folder of the JSON file (not the folder the
    command runs in), so that a list and its meshes can be moved together. Every entry is
    checked here, before any work: a bad last entry must not cost the sampling of the others.

    Args:
        path: the JSON file (`objects_file=`).

    Returns:
        One {"name", "mesh_path" (absolute), "scale"} a listed object, in file order.

    Raises:
        UserError: no such file (or a folder), or an entry's mesh file is missing (or a folder).
        InputError: not JSON, not a non-empty list, an entry without a name, a mesh
            path or a positive scale, or two entries of one name.
    """
    if path.is_dir():
        raise UserError(f"objects_file={path}: is a folder; expected a JSON list of objects")
    if not path.is_file():
        raise UserError(f"objects_file={path}: no such file")
    try:
        entries = json.loads(path.read_bytes().decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"objects_file={path}: not JSON ({one_line(exc)})") from exc
    if not isinstance(entries, list) or not entries:
        raise InputError(f"objects_file={path}: expected a non-empty JSON list of objects")
    folder = path.resolve().parent
    out, first_of = [], {}
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not {"name", "mesh_path"} <= set(e):
            raise InputError(f"objects_file={path}: entry {i} needs 'name' and 'mesh_path' (and 'scale')")
        if not isinstance(e["mesh_path"], str) or not e["mesh_path"]:
            raise InputError(f"objects_file={path}: entry {i} ({e['name']}): mesh_path must be a file path "
                             f"(a string), got {e['mesh_path']!r}")
        scale = e.get("scale", 1.0)
        if not _is_scale(scale):
            raise InputError(f"objects_file={path}: entry {i} ({e['name']}): scale must be a number > 0, got {scale!r}")
        mesh = folder / Path(e["mesh_path"]).expanduser()  # an absolute mesh_path replaces the folder
        if mesh.is_dir():
            raise UserError(f"objects_file={path}: entry {i} ({e['name']}): mesh_path {e['mesh_path']} is a "
                            f"folder, not a mesh file")
        if not mesh.is_file():
            raise UserError(f"objects_file={path}: entry {i} ({e['name']}): no mesh file {e['mesh_path']} "
                            f"(relative paths are read from {folder})")
        name = str(e["name"])
        if name in first_of:
            # Tables, the metrics and the summary tell objects apart by name.
            raise InputError(f"objects_file={path}: entries {first_of[name]} and {i} are both named {name!r}; "
                             f"give each object its own name")
        first_of[name] = i
        out.append({"name": name, "mesh_path": str(mesh.resolve()), "scale": float(scale)})
    return out


def object_entries(cfg: DictConfig) -> tuple[list[dict], object]:
    """Object entries to sample for, and the DataModule (or None).

    Args:
        cfg: the sample config: one of `object` (with `object_scale`), `objects_file` or
            `data` (with `split`), and `max_objects`.

    Returns:
        (entries, DataModule): {"name", "mesh_path", "scale"[, "recipe"]} per object, and
        the DataModule for data= (None for object= and objects_file=).

    Raises:
        UserError: none or more than one of the three given, or a missing mesh file.
        ConfigError, InputError: a bad object_scale or objects-file entry.
    """
    given = [k for k in ("object", "objects_file", "data") if cfg.get(k) is not None]
    if len(given) > 1:
        raise UserError(f"give one of object=MESH, objects_file=LIST.json or data=DATASET, not {' and '.join(given)}")
    if cfg.get("objects_file") is not None:
        entries = read_objects_file(Path(str(cfg.objects_file)).expanduser())
        return entries[: cfg.max_objects] if cfg.max_objects else entries, None
    if cfg.object is not None:
        path = Path(str(cfg.object)).expanduser()
        if path.is_dir():
            raise UserError(f"object={path}: is a folder, not a mesh file; give one mesh, or several as "
                            f"objects_file=LIST.json")
        if not path.is_file():
            raise UserError(f"object={path}: no such mesh file")
        scale = cfg.object_scale
        if not _is_scale(scale):
            raise ConfigError(f"object_scale must be a finite number > 0 (metres per mesh unit), got {scale!r}")
        return [{"name": path.stem, "mesh_path": str(path.resolve()), "scale": float(scale)}], None
    if cfg.get("data") is None:
        raise UserError("nothing to sample for: give object=MESH (and object_scale=S), objects_file=LIST.json "
                        "or data=DATASET split=test")
    dm = hydra.utils.instantiate(cfg.data)
    dm.check_files()
    entries = [dict(name=o.name, mesh_path=o.mesh_path, scale=o.scale, **({"recipe": o.recipe} if o.recipe else {}))
               for o in dm.objects(cfg.split)]
    return entries[: cfg.max_objects] if cfg.max_objects else entries, dm


def object_points(cfg: DictConfig, module: GraspGenerationModule) -> int:
    """Object points fed to the network: `object_points`, or null for the checkpoint's
    training cloud size (the encoder's nominal size for checkpoints that do not say).

    Args:
        cfg: the sample config (`object_points`).
        module: the loaded model.

    Raises:
        UserError: object_points < 1.
    """
    n = cfg.get("object_points")
    if n is None:
        n = module.data_info.get("num_points", module.net.config.encoder.n_points)
    if int(n) < 1:
        raise UserError(f"object_points must be >= 1, got {n}")
    return int(n)


def checkpoint_path(cfg: DictConfig) -> Path:
    """`ckpt_path`, which must be a file (checked before any work).

    A relative path not found here is read against the project (the default path, run
    from another folder).

    Raises:
        UserError: a directory, or no such file.
    """
    ckpt = project_fallback(Path(str(cfg.ckpt_path)).expanduser())  # the default, run from another folder
    if ckpt.is_dir():
        raise UserError(f"ckpt_path={ckpt}: is a directory; expected a checkpoint file (.ckpt)")
    if not ckpt.is_file():
        raise UserError(f"checkpoint not found: ckpt_path={ckpt}")
    return ckpt
