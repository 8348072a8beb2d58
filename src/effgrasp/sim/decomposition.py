"""Convex decomposition of object meshes for pybullet, cached on disk per mesh hash.

pybullet turns a dynamic body's mesh collision shape into its convex hull (concave
triangle meshes are for static bodies only), so a mug would hold a finger inside its
handle's hole. Non-convex objects are split into convex parts: CoACD when installed
(`pip install coacd`, the default; ~0.1-6 s per household mesh with the fast settings
below), else pybullet's V-HACD. Convex meshes (volume within 1 % of the hull's) skip
the decomposition. The parts go into one OBJ with an `o` group per part, which pybullet
loads as a compound of convex hulls.

CoACD runs in a child process (`effgrasp.sim._coacd_worker`): it is native code that
crashes on some real meshes (a segfault on one of pybullet_data's), and in-process that
took the evaluator, and a whole study, down with it. When the child fails (a signal, an
error or a 10-minute timeout) the mesh is decomposed with V-HACD instead, with a
warning that names the mesh and how CoACD ended.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import trimesh

from effgrasp.objects.cleaning import outer_solid
from effgrasp.sim.urdf import cache_dir

__all__ = ["CONVEX_RATIO", "DecompositionError", "convex_parts", "convex_parts_file", "mesh_digest", "read_parts_file"]

#: A mesh whose volume is at least this fraction of its hull's is treated as convex.
CONVEX_RATIO = 0.99
_METHOD_VERSION = "1"

#: CoACD's fast settings: no manifold pre-processing (object meshes are watertight
#: already) and a shallow tree search; concavity threshold 0.05 of the size.
COACD_SETTINGS = dict(threshold=0.05, max_convex_hull=16, preprocess_mode="off", mcts_iterations=50,
                      mcts_max_depth=2, resolution=1000)

#: The child process that runs CoACD (a test swaps in one that crashes).
COACD_COMMAND = [sys.executable, "-m", "effgrasp.sim._coacd_worker"]
COACD_TIMEOUT_S = 600.0


class DecompositionError(RuntimeError):
    """The CoACD child process did not return parts (it crashed, failed or timed out)."""


def _ended(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"signal {signal.Signals(-returncode).name}"
        except ValueError:
            return f"signal {-returncode}"
    return f"exit status {returncode}"


def _coacd_isolated(mesh: trimesh.Trimesh, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD's parts of `mesh`, computed in a child process.

    Raises:
        DecompositionError: the child crashed, failed or ran past `COACD_TIMEOUT_S`.
    """
    with tempfile.TemporaryDirectory(prefix="effgrasp_coacd_") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, vertices=np.asarray(mesh.vertices, dtype=np.float64),
                 faces=np.asarray(mesh.faces, dtype=np.int64), seed=np.int64(seed),
                 settings=np.array(json.dumps(COACD_SETTINGS)))
        try:
            proc = subprocess.run([*COACD_COMMAND, str(src), str(dst)], capture_output=True, text=True,
                                  timeout=COACD_TIMEOUT_S)
        except subprocess.TimeoutExpired as err:
            raise DecompositionError(f"CoACD ran past {COACD_TIMEOUT_S:.0f} s") from err
        if proc.returncode != 0 or not dst.is_file():
            tail = (proc.stderr or "").strip().splitlines()[-3:]
            raise DecompositionError(f"CoACD ended with {_ended(proc.returncode)}"
                                     + (f": {' | '.join(tail)}" if tail else ""))
        data = np.load(dst)
        n = len([k for k in data.files if k.startswith("v")])
        return [(data[f"v{i}"], data[f"f{i}"]) for i in range(n)]


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    """Hash of a mesh's vertices and faces (float64 / int64 bytes), 16 hex digits."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def _decompose(
    mesh: trimesh.Trimesh, seed: int = 0
) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    hull = mesh.convex_hull
    if mesh.is_volume and mesh.volume >= CONVEX_RATIO * hull.volume:
        return [(np.asarray(hull.vertices), np.asarray(hull.faces))], "hull"
    if importlib.util.find_spec("coacd") is None:  # it runs in a child process: no need to load it here
        return _vhacd(mesh), "vhacd"
    coarse = _coarse(mesh)
    try:
        parts = _coacd_isolated(coarse, seed)
    except DecompositionError as err:
        warnings.warn(f"convex decomposition of mesh {mesh_digest(mesh)} ({len(mesh.faces)} faces): {err}; "
                      "decomposing it with V-HACD instead", RuntimeWarning, stacklevel=3)
        return _vhacd(mesh), "vhacd"
    out = []
    for verts, faces in parts:
        h = trimesh.Trimesh(verts, faces, process=False).convex_hull
        out.append((np.asarray(h.vertices), np.asarray(h.faces)))
    return out, "coacd"


#: Meshes with more faces are decimated before CoACD. Its concavity threshold (5 % of
#: the size, ~5 mm on a household object) dwarfs the 1-2 mm a 10,000-face copy moves,
#: and remeshed proxies (40,000 faces) took 24 s instead of 14 s on the 2-core machine.
#: The procedural shapes have at most ~2,300 faces: their parts do not change.
DECOMPOSE_MAX_FACES = 10_000


def _coarse(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    if len(mesh.faces) <= DECOMPOSE_MAX_FACES:
        return mesh
    import igl

    U, G, _, _ = igl.decimate(np.asfortranarray(mesh.vertices, dtype=np.float64),
                              np.asfortranarray(mesh.faces, dtype=np.int32), DECOMPOSE_MAX_FACES)
    coarse = trimesh.Trimesh(U, G, process=True)
    return coarse if coarse.is_watertight and coarse.volume > 0 else mesh


def _vhacd(mesh: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]]:
    from effgrasp.sim.pybullet_client import import_pybullet, quiet_stdout

    pybullet = import_pybullet()
    with tempfile.TemporaryDirectory() as tmp, quiet_stdout():  # V-HACD logs to stdout

        src, dst, log = (os.path.join(tmp, n) for n in ("in.obj", "out.obj", "log.txt"))
        mesh.export(src)
        client = pybullet.connect(pybullet.DIRECT)
        try:
            pybullet.vhacd(src, dst, log, resolution=100000, physicsClientId=client)
        finally:
            pybullet.disconnect(client)
        # Its output has an `o` group per part; trimesh 5 would load them as one
        # geometry (one hull for the whole object), so the groups are read by hand.
        out = []
        for verts in read_parts_file(dst):
            h = trimesh.convex.convex_hull(verts)
            out.append((np.asarray(h.vertices), np.asarray(h.faces)))
        return out


def _write_parts(path: Path, parts: list[tuple[np.ndarray, np.ndarray]]) -> None:
    lines, offset = [], 1
    for i, (verts, faces) in enumerate(parts):
        lines.append(f"o part{i}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces]
        offset += len(verts)
    path.write_text("\n".join(lines) + "\n")


def convex_parts_file(
    mesh: trimesh.Trimesh, cache: Path | None = None
) -> tuple[Path, str]:
    """Path of an OBJ holding `mesh`'s convex parts, computing it on a cache miss.

    The parts are of the solid a hand meets (:func:`effgrasp.objects.cleaning.outer_solid`):
    a hollow mesh's cavities are filled, as no convex part can hold a sealed cavity.

    Args:
        mesh: watertight object mesh, metres, object frame.
        cache: cache root (default: `effgrasp.sim.urdf.cache_dir()`).

    Returns:
        (path, method): the OBJ and how it was made ("hull", "coacd" or "vhacd"; "cached"
        when read from the cache).
    """
    mesh, _ = outer_solid(mesh)
    root = (cache or cache_dir()) / "convex"
    path = root / f"{mesh_digest(mesh)}_v{_METHOD_VERSION}.obj"
    if path.is_file():
        return path, "cached"
    root.mkdir(parents=True, exist_ok=True)
    # Workers that meet the same new object at once wait for the first one's parts
    # instead of each spending seconds on the same decomposition.
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.is_file():
            return path, "cached"
        parts, method = _decompose(mesh)
        fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".obj", dir=root)
        os.close(fd)
        try:
            _write_parts(Path(tmp), parts)
            os.replace(tmp, path)  # atomic: readers without the lock never see half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path, method


def read_parts_file(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """The vertices of each part of a parts OBJ (one array per ``o``/``g`` group).

    Read by hand, not with trimesh: trimesh 5.x loads the file as *one* geometry (it does
    not split on ``o``), and both simulators need the parts apart (MuJoCo takes the
    convex hull of each mesh geom, so one geometry turned an L-shape, a mug or a torus
    into its convex hull; issue 11).

    Raises:
        ValueError: no part with 4 or more vertices (naming the file).
    """
    verts: list[list[float]] = []
    groups: list[set[int]] = [set()]
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("o ") or line.startswith("g "):
            if groups[-1]:
                groups.append(set())
        elif line.startswith("f "):
            for token in line.split()[1:]:
                k = int(token.split("/")[0])
                groups[-1].add(k - 1 if k > 0 else len(verts) + k)
    table = np.asarray(verts, dtype=np.float64)
    parts = [table[sorted(g)] for g in groups if len(g) >= 4]
    if not parts:
        raise ValueError(f"no convex part with 4 or more vertices in {path}")
    return parts


def convex_parts(mesh: trimesh.Trimesh, cache: Path | None = None) -> list[trimesh.Trimesh]:
    """The convex parts of `mesh` (from the cache when possible), one convex trimesh each."""
    path, _ = convex_parts_file(mesh, cache)
    return [trimesh.convex.convex_hull(v) for v in read_parts_file(path)]
