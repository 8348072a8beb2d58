"""Atomic file writes: a temp file in the same folder, then a rename.

A crash or a concurrent reader never sees a half-written dataset, checkpoint, cache
entry or report. No heavy imports, so every subpackage can use it.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_json"]


def _temp_beside(path: Path) -> tuple[int, str]:
    """(fd, name) of a new temp file in `path`'s folder, with the permissions of a file
    created normally (mkstemp makes 0600; a dataset or report should read like any other)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return fd, tmp


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temp path beside `path` for writers that open their file by name (a rerun
    recording, `torch.save`): renamed over `path` when the block ends, removed if it raises.

    Example:
        with atomic_path(out) as tmp:
            recording.save(str(tmp))
    """
    path = Path(path)
    fd, tmp = _temp_beside(path)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write `data` to `path` through a temp file in the same folder and a rename, so a
    crash never leaves a half-written file where a reader expects a whole one."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | os.PathLike[str], obj: object, indent: int = 1) -> None:
    """`obj` as JSON (NaN refused), written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=indent, allow_nan=False) + "\n").encode())
