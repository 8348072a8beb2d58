"""What a mesh will become before it is used: `effgrasp-data mesh MESH [--scale S] [--out FILE]`."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from effgrasp.atomic import atomic_write_bytes
from effgrasp.errors import InputError

__all__ = ["PROXY_SUFFIXES", "check_mesh", "check_proxy_path", "format_check"]

#: Suffixes the proxy can be written as: trimesh's mesh exporters that write one file
#: (.gltf is left out: it writes its buffers as further files beside it; .xyz takes points).
PROXY_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".off")


def check_proxy_path(out: str | os.PathLike[str], option: str = "out=") -> Path:
    """Refuse a proxy path whose suffix no exporter writes a mesh as, before any work.

    Args:
        out: where the proxy would be written.
        option: how the caller names it (``--out ``), for the message.

    Returns:
        `out` as a Path.

    Raises:
        InputError: the suffix is not one of :data:`PROXY_SUFFIXES`.
    """
    out = Path(out)
    if out.suffix.lower() not in PROXY_SUFFIXES:
        raise InputError(f"{option}{out}: cannot write a mesh as {out.suffix or '(no suffix)'!r}; "
                         f"expected one of {', '.join(PROXY_SUFFIXES)}")
    return out


def check_mesh(
    path: str | os.PathLike[str],
    scale: float = 1.0,
    out: str | os.PathLike[str] | None = None,
    size_check: str = "warn",
    cache_dir: str | os.PathLike[str] | None = None,
) -> dict:
    """Load and repair a mesh as :class:`~effgrasp.objects.ObjectModel` would, and describe it.

    Args:
        path: mesh file.
        scale: multiplies the file's vertices (to metres).
        out: also write the watertight proxy here, atomically; its suffix must be one of
            :data:`PROXY_SUFFIXES` (checked before any work by :func:`check_proxy_path`).
        size_check: "warn", "error" or "off" (see :func:`effgrasp.objects.units.check_extent`).
        cache_dir: proxy/SDF cache; None is the default cache.

    Returns:
        JSON-safe dict: ``path``, ``scale``, ``source`` (faces, vertices, extents_m,
        closed as given), ``proxy`` (faces, extents_m, volume_cm3, solid_volume_cm3: what
        its outer surface encloses, larger for a hollow mesh), ``sdf`` (the SDF
        grid's resolution and spacing_mm), ``repair`` (the report: status, steps,
        reason, spacing_mm, hausdorff_mm, size_warning, sdf_warning, ...) and ``out``.

    Raises:
        FileNotFoundError, MeshError: as :meth:`ObjectModel.from_file`.
        InputError: an `out` suffix that no mesh exporter writes.
        ConfigError: an unknown `size_check`.
    """
    from effgrasp.objects.model import ObjectModel
    from effgrasp.objects.units import check_extent

    check_extent(0.1, "--size-check", mode=size_check)  # an unknown mode fails before the repair
    if out is not None:
        check_proxy_path(out)
    # The size is checked here rather than by ObjectModel: the report prints the warning
    # (logging it as well showed it twice), and the fix it suggests is this command's
    # --scale, not effgrasp-sample's object_scale=.
    obj = ObjectModel.from_file(path, scale=scale, n_points=256, size_check="off", cache_dir=cache_dir)
    extent = float(np.max(obj.mesh.extents))
    obj.repair["size_warning"] = check_extent(extent, str(path), scale, size_check, option="--scale ",
                                              log_warning=False)
    obj.check_sdf_grid(log_warning=False)  # printed below, as the size warning is
    source = obj.display_mesh
    info = {
        "path": str(path),
        "scale": float(scale),
        "source": {
            "faces": int(len(source.faces)),
            "vertices": int(len(source.vertices)),
            "extents_m": np.asarray(source.extents, dtype=float).round(6).tolist(),
            "closed_as_given": bool(source.is_watertight),
        },
        "proxy": {
            "faces": int(len(obj.mesh.faces)),
            "extents_m": np.asarray(obj.mesh.extents, dtype=float).round(6).tolist(),
            "volume_cm3": float(obj.volume) * 1e6,
            "solid_volume_cm3": float(obj.solid.volume) * 1e6,
        },
        "sdf": {"resolution": list(obj.sdf_grid.resolution),
                "spacing_mm": (1000 * obj.sdf_grid.spacing).round(3).tolist()},
        "repair": dict(obj.repair),
        "out": None,
    }
    if out is not None:
        out = Path(out)
        data = obj.mesh.export(file_type=out.suffix.lower().lstrip("."))
        atomic_write_bytes(out, data.encode() if isinstance(data, str) else data)
        info["out"] = str(out)
    return info


def format_check(info: dict) -> list[str]:
    """Lines of the human-readable report printed by `effgrasp-data mesh`."""
    src, proxy, r = info["source"], info["proxy"], info["repair"]

    def cm(extents: list[float]) -> str:
        return " x ".join(f"{100 * e:.1f}" for e in extents) + " cm"

    lines = [
        f"mesh      {info['path']} (scale {info['scale']:g})",
        f"source    {src['faces']} faces, {src['vertices']} vertices, {cm(src['extents_m'])}, "
        f"{'closed' if src['closed_as_given'] else 'open'} as given",
        f"repair    {r['status']}" + (f": {'; '.join(r['steps'])}" if r["steps"] else ""),
    ]
    if r.get("reason"):
        lines.append(f"          because {r['reason']}")
    lines.append(f"proxy     {proxy['faces']} faces, {cm(proxy['extents_m'])}, volume {proxy['volume_cm3']:.1f} cm^3")
    if r.get("sealed_shells"):
        lines.append(f"          hollow: {r['sealed_shells']} shell(s) sealed inside it; mass from its "
                     f"{proxy['volume_cm3']:.1f} cm^3 of material, contact (SDF, cloud, convex parts) with the "
                     f"{proxy['solid_volume_cm3']:.1f} cm^3 its outer surface encloses")
    if r.get("hausdorff_mm") is not None:
        line = (f"distance  proxy-source Hausdorff {r['hausdorff_mm']:.2f} mm (source->proxy "
                f"{r['original_to_proxy_mm']:.2f}, proxy->source {r['proxy_to_original_mm']:.2f}, "
                f"mean {r['mean_distance_mm']:.3f})")
        lines.append(line)
        if r.get("buried_source_fraction"):
            lines.append(f"          {100 * r['buried_source_fraction']:.1f}% of the source lies inside the solid; "
                         f"the rest is within {r['exposed_original_to_proxy_mm']:.2f} mm")
    else:
        lines.append("distance  0 (the proxy is the source)")
    if r.get("spacing_mm"):
        lines.append(f"grid      winding-number grid spacing {r['spacing_mm']:.2f} mm")
    lines.append(f"size      largest extent {100 * r['extent_m']:.1f} cm"
                 + (f"  WARNING: {r['size_warning']}" if r.get("size_warning") else ""))
    if info.get("sdf"):
        sdf = info["sdf"]
        lines.append(f"sdf       {' x '.join(map(str, sdf['resolution']))} nodes, spacing "
                     f"{' x '.join(f'{h:.2f}' for h in sdf['spacing_mm'])} mm")
        if r.get("sdf_warning"):
            lines.append(f"          WARNING: {r['sdf_warning']}")
    lines.append(f"time      {r['seconds']:.2f} s" + (" (cached proxy)" if r.get("cached") else ""))
    if info.get("out"):
        lines.append(f"wrote     {info['out']}")
    return lines
