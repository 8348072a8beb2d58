"""What a mesh will become before it is used: `effgrasp-data mesh MESH [--scale S] [--out FILE]`."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["check_mesh", "format_check"]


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
        out: also write the watertight proxy here (any suffix trimesh writes, e.g. .obj),
            atomically.
        size_check: "warn", "error" or "off" (see :func:`effgrasp.objects.units.check_extent`).
        cache_dir: proxy/SDF cache; None is the default cache.

    Returns:
        JSON-safe dict: ``path``, ``scale``, ``source`` (faces, vertices, extents_m,
        closed as given), ``proxy`` (faces, extents_m, volume_cm3), ``repair`` (the
        report: status, steps, reason, spacing_mm, hausdorff_mm, ...) and ``out``.

    Raises:
        FileNotFoundError, MeshError: as :meth:`ObjectModel.from_file`.
    """
    from effgrasp.objects.model import ObjectModel

    obj = ObjectModel.from_file(path, scale=scale, n_points=256, size_check=size_check, cache_dir=cache_dir)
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
        },
        "repair": dict(obj.repair),
        "out": None,
    }
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=out.suffix)
        os.close(fd)
        try:
            obj.mesh.export(tmp)
            os.replace(tmp, out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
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
    lines.append(f"time      {r['seconds']:.2f} s" + (" (cached proxy)" if r.get("cached") else ""))
    if info.get("out"):
        lines.append(f"wrote     {info['out']}")
    return lines
