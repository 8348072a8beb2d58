"""Reading meshes from disk, as they are: open, textured, multi-part, any units.

Nothing is repaired here (see :mod:`effgrasp.objects.repair`): the mesh comes back with
its file's vertices, faces and visual attributes, so that it can be shown as it is.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import trimesh

from effgrasp.errors import MeshError

__all__ = ["MESH_SUFFIXES", "load_mesh", "make_watertight"]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")

# Formats whose files are (or may be, or start with) text that trimesh decodes as UTF-8.
_TEXT_SUFFIXES = (".obj", ".off", ".stl", ".ply")


def load_mesh(path: str | os.PathLike[str]) -> trimesh.Trimesh:
    """Read a triangle mesh with trimesh; a scene's geometries become one mesh.

    Args:
        path: a .obj, .stl, .ply, .glb, .gltf or .off file.

    Returns:
        The mesh in the file's own units and frame, vertices as the file has them
        (``process=False``: UV seams stay split until the repair merges by position).
        A scene's nodes are placed with their transforms and concatenated.

    Raises:
        FileNotFoundError: no file at ``path``.
        MeshError: a folder, an unknown suffix, an empty or unreadable file, or no triangles.
    """
    path = Path(path)
    if path.is_dir():
        raise MeshError(f"{path}: is a folder, not a mesh file; expected one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{path}: unknown mesh format {suffix or '(no suffix)'!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty; expected a triangle mesh ({suffix})")
    try:
        loaded = _load(path, suffix)
    except Exception as exc:  # trimesh raises many types for bad files; one message for all
        if isinstance(exc, (ImportError, UnicodeDecodeError)):
            # trimesh guesses a text file's encoding with an optional module; where that is
            # missing it says "No module named ...", which is not the file's problem.
            detail = _not_utf8(path) or "text in an encoding trimesh could not read"
        else:
            detail = " ".join(str(exc).split()) or type(exc).__name__
        raise MeshError(f"{path}: could not be read as a {suffix} triangle mesh ({detail})") from exc
    if isinstance(loaded, trimesh.Scene):
        # Scene.to_mesh applies each node's transform before concatenating.
        meshes = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        loaded = loaded.to_mesh() if meshes else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        kind = type(loaded).__name__ if loaded is not None else "no geometry"
        raise MeshError(f"{path}: holds no triangles ({kind}); expected a triangle mesh")
    return loaded


def _load(path: Path, suffix: str):
    """`trimesh.load` of `path`; text that is not UTF-8 is read as Latin-1 first.

    Text formats carry comments, names and exporters' banners in whatever encoding the
    tool wrote them (a Latin-1 "\xe9" in a comment is common), and trimesh, given bytes
    that are not UTF-8, either guesses the encoding with the optional `charset_normalizer`
    or fails. Latin-1 maps every byte to a character, and the numbers that make the mesh
    are ASCII, so the geometry comes out as the file has it.
    """
    data = _as_utf8(path.read_bytes(), suffix) if suffix in _TEXT_SUFFIXES else None
    if data is None:
        return trimesh.load(path, force=None, process=False)
    # From memory, so the MTL and textures an OBJ names are looked up beside the file.
    resolver = trimesh.resolvers.FilePathResolver(str(path))
    return trimesh.load(io.BytesIO(data), file_type=suffix.lstrip("."), force=None, process=False,
                        resolver=resolver)


def _as_utf8(data: bytes, suffix: str) -> bytes | None:
    """The text parts of a mesh file re-encoded as UTF-8, or None when it is fine as it is.

    OBJ, OFF and ASCII STL are text throughout; a PLY has a text header (and, for
    ``format ascii``, a text body); binary STL, binary PLY and glTF are left alone.
    """
    if suffix in (".obj", ".off") or (suffix == ".stl" and not _binary_stl(data)):
        return None if _is_utf8(data) else data.decode("latin-1").encode("utf-8")
    if suffix == ".ply":
        end = data.find(b"end_header")
        if end < 0:
            return None
        end = data.find(b"\n", end) + 1 or len(data)
        header = data[:end]
        if b"format ascii" in header:
            return None if _is_utf8(data) else data.decode("latin-1").encode("utf-8")
        return None if _is_utf8(header) else header.decode("latin-1").encode("utf-8") + data[end:]
    return None


def _binary_stl(data: bytes) -> bool:
    """A binary STL: an 80-byte header, a triangle count, then 50 bytes per triangle."""
    return len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def _is_utf8(data: bytes) -> bool:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def _not_utf8(path: Path) -> str | None:
    """Where `path` stops being UTF-8 text ("not UTF-8 text: byte 0xe9 at offset 120"), or None."""
    try:
        path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        return f"not UTF-8 text: byte 0x{exc.object[exc.start]:02x} at offset {exc.start}"
    except OSError:
        return None
    return None


def make_watertight(mesh: trimesh.Trimesh, name: str = "mesh") -> trimesh.Trimesh:
    """A closed, outward-wound proxy of ``mesh`` (``repair_mesh(mesh, name).mesh``, not cached).

    Raises:
        MeshError: the mesh has no volume (see :func:`effgrasp.objects.repair.repair_mesh`).
    """
    from effgrasp.objects.repair import repair_mesh

    return repair_mesh(mesh, name).mesh
