"""Watertight proxies of the meshes users have: open, textured, multi-part, any size.

Real object meshes (scans, CAD exports, textured OBJ files) are rarely closed. The SDF,
the surface point clouds, the convex decomposition and Pen all need a closed,
outward-wound surface, so every mesh goes through :func:`repair_mesh`, which returns a
watertight *proxy* and a report of what was done. The source mesh is kept untouched
for display (``ObjectModel.display_mesh``).

The ladder, cheapest first:

``closed``
    The mesh is watertight as given: only the winding is made consistent and outward
    (``trimesh.repair.fix_normals``), as every mesh always got. Nothing else changes. A
    valid solid with cavities (consistently wound, its winding number 0 or 1 everywhere:
    a sealed can whose inner shell faces inward) is kept exactly as it is.
``merged``
    It closes once vertices are merged *by position* (OBJ files split a vertex at every
    UV seam and normal crease, and ``merge_vertices()`` with its defaults keeps those
    splits), degenerate and duplicate faces are dropped, triangle and quad holes are
    filled and the winding is fixed; or it
    is closed but made of overlapping parts, which are united with manifold3d (an exact
    boolean on closed 2-manifolds), so that a point inside any part is inside. A union
    that does not come out a closed solid goes to the remesh, never back to the
    overlapping parts (whose overlap would read as outside).
``remeshed``
    Anything else (holes, non-manifold edges, a mesh of more than ``max_faces`` faces,
    cavities in shells that also cross):
    the generalized winding number of the merged surface (libigl's fast winding number,
    Barnes-Hut on the triangle soup; Jacobson et al. 2013, Barill et al. 2018) is taken
    on a regular grid, its 0.5 level set is extracted by marching cubes (libigl) and
    the result is decimated (libigl, edge collapses) to at most ``target_faces`` faces;
    cavities of the level set (winding number below 0.5 inside the solid) are kept.
    The winding number is what makes open meshes have an inside: a cup without its
    bottom still encloses its wall, a box with a missing face is still a box. Grid
    spacing: the finer of 1 mm and 1/128 of the largest extent, made coarser only where
    the grid would pass ``max_nodes`` nodes. A surface with no inside (a lone triangle,
    a flat or open sheet) gives no level set and is refused.

Every repair other than ``closed`` reports how far the proxy lies from the source:
``original_to_proxy_mm`` (largest distance from points sampled on the source to the
proxy; large where the source has surface inside the solid, e.g. the buried end of a
handle), ``proxy_to_original_mm`` (large where the proxy closes a hole the source left
open) and ``hausdorff_mm``, the larger of the two. Remeshed and united proxies are
cached on disk under ``<cache>/proxy/``, keyed by the content hash of the scaled mesh
and the settings, and written atomically.

This module holds the ladder, its knobs and its report; the rungs' tools are in
:mod:`effgrasp.objects.cleaning` (cleaning, solidity, union), the remesh in
:mod:`effgrasp.objects.winding` and the cache in :mod:`effgrasp.objects.proxy_cache`.

Measured on this project's 2-core CPU machine (figures and commands in
``docs/objects.md``): pybullet_data's ``objects/mug.obj`` (864 faces, open handle)
remeshes at 0.95 mm in 6-10 s; a 1.3M-face sphere loads, is remeshed and gets its SDF
grid in 38 s at 1.1 GiB peak memory (``effgrasp-bench --only mesh``).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import trimesh

from effgrasp.objects.cleaning import (
    check_not_flat,
    clean_mesh,
    inward_shells,
    is_solid,
    open_edges,
    union_parts,
)
from effgrasp.objects.proxy_cache import cache_key, read_cached, write_cached
from effgrasp.objects.winding import winding_number_proxy

__all__ = ["RepairSettings", "RepairResult", "clean_mesh", "repair_mesh", "surface_distances_mm"]


@dataclasses.dataclass(frozen=True)
class RepairSettings:
    """Knobs of the proxy construction (see the module docstring).

    Attributes:
        spacing_m: winding-number grid spacing; None is the finer of ``max_spacing_m``
            and the largest extent / ``extent_divisions``.
        max_spacing_m: coarsest default spacing (1 mm).
        extent_divisions: the default spacing is at most the largest extent over this.
        max_nodes: grid nodes at most; the spacing grows to fit (bounds time and memory).
        max_faces: a closed mesh with more faces than this is remeshed too, so that the
            SDF build, the decomposition and the simulator get a bounded mesh.
        target_faces: the remeshed proxy is decimated to at most this many faces.
        distance_samples: points sampled on each surface for the proxy-to-source distances.
    """

    spacing_m: float | None = None
    max_spacing_m: float = 1e-3
    extent_divisions: int = 128
    max_nodes: int = 8_000_000
    max_faces: int = 200_000
    target_faces: int = 40_000
    distance_samples: int = 20_000

    def spacing_for(self, extents: np.ndarray) -> float:
        """Grid spacing (metres) for a box of the given (3,) extents."""
        extents = np.asarray(extents, dtype=np.float64)
        h = self.spacing_m if self.spacing_m is not None else min(
            self.max_spacing_m, float(extents.max()) / self.extent_divisions
        )
        # nodes ~ prod(extent / h + 5): grow h until the box fits in max_nodes.
        while np.prod(np.ceil(extents / h) + 5) > self.max_nodes:
            h *= 1.1
        return float(h)


@dataclasses.dataclass
class RepairResult:
    """A watertight proxy and what was done to get it.

    Attributes:
        mesh: closed, outward-wound ``trimesh.Trimesh`` (the input's units).
        report: JSON-safe dict: ``status`` ("closed" | "merged" | "remeshed"),
            ``steps`` (operations applied, in order), ``reason`` (why the cheaper
            rungs did not do), ``source_faces``, ``faces``, ``open_edges`` (of the
            merged source), ``spacing_mm`` (remeshed only), ``hausdorff_mm``,
            ``original_to_proxy_mm``, ``proxy_to_original_mm``, ``mean_distance_mm``,
            ``buried_source_fraction``, ``exposed_original_to_proxy_mm`` (see
            :func:`surface_distances_mm`; None for "closed": the proxy is the source),
            ``volume_cm3``, ``seconds`` and ``cached``.
    """

    mesh: trimesh.Trimesh
    report: dict

    def summary(self, name: str) -> str:
        """One line for the log: what was done and how far the proxy lies from the source."""
        r = self.report
        line = f"{name}: {r['status']}"
        if r["steps"]:
            line += f" ({', '.join(r['steps'])})"
        if r.get("reason"):
            line += f" because {r['reason']}"
        if r.get("hausdorff_mm") is not None:
            line += f"; proxy {r['faces']} faces, within {r['hausdorff_mm']:.2f} mm of the source (Hausdorff)"
            if r.get("buried_source_fraction"):
                line += (f", {r['exposed_original_to_proxy_mm']:.2f} mm but for the "
                         f"{100 * r['buried_source_fraction']:.1f}% of the source buried inside")
        return line + (" [cached]" if r.get("cached") else "")


def surface_distances_mm(
    source: trimesh.Trimesh, proxy: trimesh.Trimesh, n: int = 20_000, seed: int = 0, buried_mm: float = 0.5
) -> dict:
    """Two-sided distances between a source surface and its closed proxy, from ``n``
    area-uniform samples on each.

    Args:
        source: the (cleaned) source mesh.
        proxy: the closed proxy.
        n: samples per surface.
        seed: sampling seed.
        buried_mm: source samples deeper than this inside the proxy count as buried
            (surface inside the solid, e.g. where two parts overlap).

    Returns:
        ``original_to_proxy_mm`` and ``proxy_to_original_mm`` (largest sampled
        distances), ``hausdorff_mm`` (the larger), ``mean_distance_mm`` (over both
        samples), ``buried_source_fraction`` and ``exposed_original_to_proxy_mm`` (the
        largest distance over the source samples that are not buried).
    """
    import igl

    from effgrasp.objects.surface import sample_surface

    def arrays(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
        return np.ascontiguousarray(m.vertices, dtype=np.float64), np.ascontiguousarray(m.faces, dtype=np.int64)

    on_source, _ = sample_surface(source, n, seed)
    signed = 1000.0 * igl.signed_distance(on_source, *arrays(proxy))[0]  # proxy is closed: signs are exact
    on_proxy, _ = sample_surface(proxy, n, seed)
    d2, _, _ = igl.point_mesh_squared_distance(on_proxy, *arrays(source))
    backward = 1000.0 * np.sqrt(np.maximum(d2, 0.0))
    forward = np.abs(signed)
    buried = signed < -buried_mm
    return {
        "original_to_proxy_mm": float(forward.max()),
        "proxy_to_original_mm": float(backward.max()),
        "hausdorff_mm": float(max(forward.max(), backward.max())),
        "mean_distance_mm": float(np.concatenate([forward, backward]).mean()),
        "buried_source_fraction": float(buried.mean()),
        "exposed_original_to_proxy_mm": float(forward[~buried].max()) if (~buried).any() else 0.0,
    }


def _closed_proxy(candidate: trimesh.Trimesh, steps: list[str]) -> tuple[trimesh.Trimesh | None, str | None]:
    """The proxy of a watertight mesh, or None and why it goes to the remesh.

    A valid solid with cavities (a sealed can: its inner shell faces inward) is kept as
    it is. Otherwise the winding is made consistent and every body outward, and
    overlapping bodies are united; a union that is not a closed solid is never replaced
    by the overlapping mesh (its overlap would read as outside). Steps taken are
    appended to ``steps``.

    Returns:
        (proxy, None); or (None, reason), reason None when the mesh is not a solid even
        with its winding fixed (the caller says why).
    """
    outward = False  # every shell faces out already: fix_normals would change nothing
    if is_solid(candidate):
        try:
            cavities, valid = inward_shells(candidate)
        except ValueError as exc:
            return None, f"its parts could not be united ({exc})"
        if cavities and valid:
            return candidate, None  # turning its inner shells outward and uniting would fill them
        if cavities:
            return None, (f"it has {cavities} inward-facing inner shell(s) (cavities), but its shells cross or "
                          f"nest otherwise (its winding number is not 0 or 1 everywhere)")
        outward = valid
    if not outward:
        consistent = candidate.is_winding_consistent and candidate.volume > 0
        trimesh.repair.fix_normals(candidate, multibody=True)
        if not consistent:
            steps.append("fixed the winding")
        if not is_solid(candidate):
            return None, None
    try:
        united = union_parts(candidate)
    except ValueError as exc:
        return None, f"its parts could not be united ({exc})"
    if united is None:
        return candidate, None
    if is_solid(united):
        steps.append("united overlapping parts")
        return united, None
    return None, "the union of its overlapping parts is not a closed solid"


def repair_mesh(
    mesh: trimesh.Trimesh,
    name: str = "mesh",
    settings: RepairSettings | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> RepairResult:
    """A closed, outward-wound proxy of ``mesh`` and a report of what was done.

    Args:
        mesh: any triangle mesh in metres (already scaled); not modified.
        name: file or object name for the log and error messages.
        settings: proxy knobs; default :class:`RepairSettings`.
        cache_dir: where remeshed and united proxies are cached (under ``proxy/``);
            None computes them every time.

    Returns:
        :class:`RepairResult`; ``result.mesh`` is watertight, winding-consistent and
        has a positive volume.

    Raises:
        MeshError: no triangles, non-finite vertices, zero area, or no volume (flat,
            a lone triangle, an open sheet).
    """
    settings = settings or RepairSettings()
    start = time.perf_counter()
    source_faces = len(mesh.faces)
    # The cache first: only meshes that passed every check below were ever cached, and a
    # hit then skips the cleaning (seconds for a 1M-face scan).
    cache_file = None
    if cache_dir is not None:
        cache_file = Path(cache_dir) / "proxy" / f"{cache_key(mesh, settings)}.npz"
        cached = read_cached(cache_file)
        if cached is not None:
            hit = RepairResult(*cached)
            hit.report["seconds"] = time.perf_counter() - start
            return hit
    cleaned, clean_steps = clean_mesh(mesh, name)
    check_not_flat(cleaned, name)
    report: dict = {"status": "closed", "steps": [], "reason": None, "source_faces": source_faces,
                    "open_edges": 0, "spacing_mm": None, "hausdorff_mm": None, "original_to_proxy_mm": None,
                    "proxy_to_original_mm": None, "mean_distance_mm": None, "buried_source_fraction": None,
                    "exposed_original_to_proxy_mm": None, "cached": False}

    proxy = None
    if source_faces > settings.max_faces:
        report["reason"] = f"it has {source_faces} faces (more than max_faces={settings.max_faces})"
    else:
        # The source itself when it is closed (procedural shapes must stay as they are:
        # merging their vertices could fuse coincident seams), else the cleaned copy.
        candidate = mesh.copy() if mesh.is_watertight else cleaned.copy()
        steps = [] if mesh.is_watertight else list(clean_steps)
        if not candidate.is_watertight:
            # Triangle and quad holes only (no fans): those fills are exact for planar
            # holes; anything larger goes to the winding-number remesh.
            faces_before = len(candidate.faces)
            trimesh.repair.fill_holes(candidate, use_fan=False)
            if candidate.is_watertight:
                steps.append(f"filled {len(candidate.faces) - faces_before} triangle or quad holes")
        if candidate.is_watertight:
            proxy, report["reason"] = _closed_proxy(candidate, steps)
        if proxy is not None:
            report.update(status="merged" if steps else "closed", steps=steps)
        elif report["reason"] is None:
            report["open_edges"] = open_edges(cleaned)
            report["reason"] = (
                f"it has {report['open_edges']} open or non-manifold edges after merging vertices by position"
            )
    if proxy is None:
        proxy, spacing, decimated = winding_number_proxy(cleaned, settings, name)
        report.update(status="remeshed", steps=clean_steps + [f"winding-number remesh at {1000 * spacing:.2f} mm"],
                      spacing_mm=1000.0 * spacing)
        if decimated:
            report["steps"].append(f"decimated to {len(proxy.faces)} faces")
    if report["status"] != "closed":
        buried_mm = max(0.5, report["spacing_mm"] or 0.0)
        report.update(surface_distances_mm(cleaned, proxy, settings.distance_samples, buried_mm=buried_mm))
    report.update(faces=len(proxy.faces), volume_cm3=float(proxy.volume) * 1e6,
                  seconds=time.perf_counter() - start)
    result = RepairResult(proxy, report)
    if cache_file is not None and (report["status"] == "remeshed" or "united overlapping parts" in report["steps"]):
        write_cached(cache_file, result.mesh, result.report)
    return result
