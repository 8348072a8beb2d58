"""Signed distance fields of watertight meshes: a grid exact at its nodes, queried in torch.

The grid holds exact signed distances (negative inside) at the nodes of a regular lattice
over the mesh's bounding box padded by ``margin`` metres, and is queried by trilinear
interpolation with :func:`torch.nn.functional.grid_sample`, which runs on any device and
is differentiable with respect to the query points. Between the nodes the field is that
interpolation, not the exact distance: it is within half a cell diagonal of it, and a
part thinner than the node spacing can have no node inside it, so that the field is
positive all through it (:func:`missed_interior` tells when a grid misses an object's
inside).

Outside the padded box a query ``p`` is answered with

    sdf(p) = |p - c| + grid(c),   c = clamp(p, box_lo, box_hi)

i.e. the distance to the box plus the interpolated value at the nearest box point. Every
point of the mesh lies inside the box, so by the triangle inequality this is an upper
bound of the true distance, it is continuous across the box faces, positive (the box
faces lie ``margin`` away from the mesh) and exact where the nearest surface point lies
straight behind ``c`` (e.g. along the axes of a sphere).

Exact node values come from libigl's ``signed_distance`` (AABB tree, sign from the
angle-weighted pseudo-normal, which is exact for the watertight, consistently wound
meshes that :mod:`effgrasp.objects.loading` guarantees). Chosen by measurement on this
project's 2-core CPU machine (shared with other jobs, so +-50%), 64^3 = 262,144 nodes:

    =============================  ======  ===============================================
    builder                        faces   time for one 64^3 grid
    =============================  ======  ===============================================
    igl, pseudo-normal sign        12      0.06 s   (box)
    igl, pseudo-normal sign        1,280   0.27-0.62 s (sphere; max error vs. the analytic
                                                     sphere 0.23 mm, the facets' own)
    igl, pseudo-normal sign        2,100   0.39-0.85 s (mug 0)
    igl, pseudo-normal sign        20,480  1.16 s
    igl, fast winding number sign  1,280   0.42 s   (slower, and no more exact here)
    trimesh.proximity              1,280   0.14 s per 2,000 nodes, i.e. ~18 s
    =============================  ======  ===============================================

libigl runs single-threaded here and holds the GIL (two threads gave no speed-up); ~85%
of the time goes to nodes far from the surface, and per-bucket distance bounds did not
make those cheaper. ``resolution=48`` halves the time (mug: 0.17 s) at 4/3 the spacing.

Queries (``python -m effgrasp.benchmarks.sdf``, 2M points, 64^3, float32, 2 threads):
9-14 M points/s without autograd, 4-6 M/s with a backward pass. Accuracy on the mug
within 1 cm of the surface vs. exact distances: median 0.015 mm, 99th percentile 1.0 mm,
max 1.3 mm (at the rim and the handle's joints, where the SDF has kinks).
"""

from __future__ import annotations

import hashlib
import io
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import trimesh

from effgrasp.atomic import atomic_write_bytes

__all__ = ["SDFGrid", "check_points", "default_cache_dir", "exact_signed_distance", "mesh_hash", "missed_interior"]

# Bump when the meaning of a cached grid changes, so stale files are never read.
_CACHE_FORMAT = 1


def check_points(points: torch.Tensor, what: str = "points") -> None:
    """Raise if ``points`` is not a floating tensor of shape ``(..., 3)``.

    Args:
        points: query tensor, expected ``(..., 3)``.
        what: name used in the error message.

    Raises:
        ValueError: the last dimension is not 3.
        TypeError: not a floating-point tensor.
    """
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"{what} must be a torch.Tensor of shape (..., 3), got {type(points).__name__}")
    if points.ndim == 0 or points.shape[-1] != 3:
        raise ValueError(f"{what} must have shape (..., 3), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise TypeError(f"{what} must be a floating-point tensor, got {points.dtype}")


def default_cache_dir() -> Path:
    """Directory for cached grids: ``$EFFGRASP_CACHE`` if set, else ``~/.cache/effgrasp``."""
    env = os.environ.get("EFFGRASP_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "effgrasp"


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 of a mesh's vertices (float64) and faces (int64), as hex.

    Two meshes with the same hash give the same SDF, whatever file they came from.
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def _resolution3(resolution: int | Sequence[int]) -> tuple[int, int, int]:
    res = (resolution,) * 3 if isinstance(resolution, int) else tuple(int(r) for r in resolution)
    if len(res) != 3 or min(res) < 2:
        raise ValueError(f"resolution must be an int >= 2 or three of them, got {resolution!r}")
    return res  # type: ignore[return-value]


def exact_signed_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Exact signed distance from points to a watertight mesh (negative inside).

    Args:
        mesh: watertight, outward-wound mesh.
        points: (N, 3) float array.

    Returns:
        (N,) float64 array.
    """
    import igl  # imported here: only grid builds need it, and it is a heavy import

    out = igl.signed_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(mesh.faces, dtype=np.int64),
        igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL,
    )
    return np.asarray(out[0], dtype=np.float64)


class SDFGrid:
    """A signed distance grid over a padded box, queried by trilinear interpolation.

    Attributes:
        values: (nz, ny, nx) float32 tensor on the CPU, ``values[k, j, i]`` is the
            signed distance at ``(x_i, y_j, z_k)``; the (D, H, W) layout that
            ``grid_sample`` reads with coordinates ordered (x, y, z).
        lower: (3,) float64 array, the box's lowest corner (metres).
        upper: (3,) float64 array, the box's highest corner (metres).
        build_seconds: time spent computing exact distances (0.0 when read from disk).
    """

    def __init__(self, values: torch.Tensor, lower: np.ndarray, upper: np.ndarray, build_seconds: float = 0.0):
        if values.ndim != 3:
            raise ValueError(f"values must have shape (nz, ny, nx), got {tuple(values.shape)}")
        self.values = values.detach().to("cpu", torch.float32).contiguous()
        self.lower = np.asarray(lower, dtype=np.float64).reshape(3)
        self.upper = np.asarray(upper, dtype=np.float64).reshape(3)
        self.build_seconds = float(build_seconds)
        # Copies per (device, dtype), made on first use, so queries never pay a transfer.
        self._copies: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, ...]] = {}
        self._lipschitz: float | None = None

    @property
    def resolution(self) -> tuple[int, int, int]:
        """Number of nodes along (x, y, z)."""
        nz, ny, nx = self.values.shape
        return (nx, ny, nz)

    @property
    def spacing(self) -> np.ndarray:
        """(3,) node spacing along x, y, z in metres."""
        return (self.upper - self.lower) / (np.asarray(self.resolution) - 1)

    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        resolution: int | Sequence[int] = 64,
        margin: float = 0.03,
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> SDFGrid:
        """Build the grid for a watertight mesh, or read it from ``cache_dir``.

        Args:
            mesh: watertight, outward-wound mesh in metres.
            resolution: nodes per axis, one int or (nx, ny, nz).
            margin: padding of the bounding box on every side, metres; must be > 0 so
                the box faces lie outside the object.
            cache_dir: directory of cached grids keyed by mesh hash and settings; None
                builds in memory only.

        Returns:
            The grid.
        """
        res = _resolution3(resolution)
        if not margin > 0:
            raise ValueError(f"margin must be > 0 metres, got {margin}")
        cache_file = None
        if cache_dir is not None:
            key = hashlib.sha256(f"{mesh_hash(mesh)}|{res}|{float(margin)!r}|{_CACHE_FORMAT}".encode()).hexdigest()
            cache_file = Path(cache_dir) / "sdf" / f"{key[:32]}.npz"
            cached = cls._read(cache_file)
            if cached is not None:
                return cached

        lower = np.asarray(mesh.bounds[0], dtype=np.float64) - margin
        upper = np.asarray(mesh.bounds[1], dtype=np.float64) + margin
        axes = [np.linspace(lower[i], upper[i], res[i]) for i in range(3)]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        nodes = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
        start = time.perf_counter()
        dist = exact_signed_distance(mesh, nodes)
        seconds = time.perf_counter() - start
        grid = cls(torch.from_numpy(dist.reshape(res[2], res[1], res[0])), lower, upper, seconds)
        if cache_file is not None:
            try:
                grid.save(cache_file)
            except OSError as exc:  # a read-only or full cache costs time, not correctness
                warnings.warn(f"could not cache the SDF grid at {cache_file}: {exc}", RuntimeWarning, stacklevel=2)
        return grid

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the grid to ``path`` (.npz) atomically: a temp file, then a rename.

        Readers never see a half-written file, even with several processes building
        the same grid at once.
        """
        buf = io.BytesIO()
        np.savez(buf, values=self.values.numpy(), lower=self.lower, upper=self.upper, format=_CACHE_FORMAT)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SDFGrid:
        """Read a grid written by :meth:`save`.

        Raises:
            ValueError: the file is not a grid of this format.
        """
        try:
            with np.load(path) as data:
                if int(data["format"]) != _CACHE_FORMAT:
                    raise ValueError(f"{path}: SDF cache format {int(data['format'])}, expected {_CACHE_FORMAT}")
                return cls(torch.from_numpy(np.array(data["values"])), data["lower"], data["upper"])
        except (OSError, KeyError, EOFError) as exc:  # np.load's ways of saying "not ours"
            raise ValueError(f"{path}: not an effgrasp SDF grid ({exc})") from exc

    @classmethod
    def _read(cls, path: Path) -> SDFGrid | None:
        # A missing or unreadable cache file is rebuilt, never an error.
        if not path.is_file():
            return None
        try:
            return cls.load(path)
        except ValueError:
            return None

    def to(self, device: str | torch.device, dtype: torch.dtype = torch.float32) -> SDFGrid:
        """Make (and keep) a copy for ``device``/``dtype``; returns self."""
        self._on(torch.device(device), dtype)
        return self

    def _on(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        """(1, 1, D, H, W) volume, the box's (3,) lower and upper corners, the (3,)
        factor 2 / (upper - lower) and (3,) offset -1 - lower * factor (p * factor +
        offset is p in grid_sample's [-1, 1] coordinates), on ``device`` in ``dtype``."""
        key = (device, dtype)
        if key not in self._copies:
            volume = self.values.to(device=device, dtype=dtype)[None, None]  # (1, 1, D, H, W)
            lower = torch.as_tensor(self.lower, device=device, dtype=dtype)
            upper = torch.as_tensor(self.upper, device=device, dtype=dtype)
            factor = 2.0 / (upper - lower)
            self._copies[key] = (volume, lower, upper, factor, -1.0 - lower * factor)
        return self._copies[key]

    @property
    def lipschitz(self) -> float:
        """A Lipschitz constant of the field :meth:`__call__` answers, everywhere in space.

        Inside a cell the trilinear interpolant's partial derivative along axis ``a`` is a
        bilinear interpolation of the cell's four node differences along ``a`` divided by
        the spacing, so it is at most that cell's ``L_a = max |v[i+1] - v[i]| / h_a`` over
        those four edges, and ``|grad| <= sqrt(L_x^2 + L_y^2 + L_z^2)`` in the cell.
        Outside the box the gradient of ``|p - c| + grid(c)`` (c = the box point nearest
        to p, in a cell on the box's boundary) is a unit vector on the clamped axes plus
        the grid's partials on the free ones, so ``|grad|^2 <= 1 + sum of L_a^2`` over
        the axes along the face, for the cells on each face. The field is continuous and
        piecewise smooth, so the largest of these bounds over all cells holds between any
        two points. For exact distances each L_a <= 1, so the bound is at most sqrt(3);
        where the distance is smooth a cell's partials make up a unit gradient, and the
        bound is 1.3-1.6 on the shipped shapes. Every cull in `effgrasp.energy` relies on
        it (``sdf(p) >= sdf(c) - lipschitz * |p - c|``) and culls more the smaller it is.
        """
        if self._lipschitz is None:
            v = self.values.double()
            h = self.spacing  # along x, y, z = dims 2, 1, 0 of values
            if min(v.shape) < 2:  # a flat grid: the per-axis maxima (no cells)
                la = [float((v.diff(dim=dim).abs().max() / h[axis]).item()) if v.shape[dim] > 1 else 0.0
                      for axis, dim in ((0, 2), (1, 1), (2, 0))]
                sq = [x * x for x in la]
                self._lipschitz = float(np.sqrt(max(sum(sq), 1.0 + sum(sq) - min(sq))))
                return self._lipschitz
            # Per cell (nz-1, ny-1, nx-1) and axis: the largest |difference| / h over the
            # cell's four edges along that axis, squared.
            sq = []
            for axis, dim in ((0, 2), (1, 1), (2, 0)):
                d = (v.diff(dim=dim).abs() / h[axis]).unsqueeze(0).unsqueeze(0)
                window = [2, 2, 2]
                window[dim] = 1
                sq.append(torch.nn.functional.max_pool3d(d, window, stride=1)[0, 0] ** 2)
            sx, sy, sz = sq
            inside = float((sx + sy + sz).max())
            faces = [(sy + sz)[:, :, [0, -1]], (sx + sz)[:, [0, -1], :], (sx + sy)[[0, -1]]]
            outside = 1.0 + max(float(f.max()) for f in faces)
            self._lipschitz = float(np.sqrt(max(inside, outside)))
        return self._lipschitz

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance at ``points``.

        Args:
            points: (..., 3) floating tensor, metres, on any device.

        Returns:
            (...) tensor, same device and dtype; negative inside. Differentiable with
            respect to ``points``.
        """
        check_points(points)
        volume, lower, upper, factor, offset = self._on(points.device, points.dtype)
        flat = points.reshape(-1, 3)
        if flat.shape[0] == 0:
            return points.new_zeros(points.shape[:-1])
        # align_corners=True: -1 and +1 are the centres of the first and last nodes, and
        # padding_mode="border" clips the coordinates to them, i.e. reads the value at
        # the box point nearest to p (clamp(p)) with a zero gradient along clipped axes,
        # so no clamp of its own is needed. One fused p * factor + offset per point:
        # measured on the 2-core CPU, the former clamp, subtract, scale and norm cost as
        # much as the grid_sample itself (~50 ns per point).
        unit = torch.addcmul(offset, flat, factor)
        value = F.grid_sample(
            volume, unit.view(1, -1, 1, 1, 3), mode="bilinear", padding_mode="border", align_corners=True
        ).view(-1)
        # The distance to the box only for queries with a point outside it (two cheap
        # reductions decide; the energies' hand points near the object never are).
        # On accelerators the norm is cheaper than the host sync of the test.
        lo, hi = flat.detach().aminmax(dim=0)
        if flat.device.type != "cpu" or bool(((lo < lower) | (hi > upper)).any()):
            value = value + torch.linalg.vector_norm(flat - torch.clamp(flat, lower, upper), dim=-1)
        return value.view(points.shape[:-1])

    def __repr__(self) -> str:
        lower, upper = self.lower.round(4).tolist(), self.upper.round(4).tolist()
        return f"SDFGrid(resolution={self.resolution}, lower={lower}, upper={upper})"


def missed_interior(grid: SDFGrid, mesh: trimesh.Trimesh, name: str, min_fraction: float = 0.5) -> str | None:
    """A warning when `grid` misses the inside of `mesh`, or None.

    The penetration energy sees a hand point inside the object only where the grid's
    interpolated value is negative, and an object thinner than the node spacing (a
    plate, a sheet) may have no node inside it: the field is then positive all through
    it. The test: the nodes with a negative value, each counted as one cell's volume,
    add up to less than `min_fraction` of the mesh's volume. At 64^3 nodes that
    fraction is 0.83-1.15 on 10 seeds of every procedural family (mugs with 5-8 mm
    walls, tori), pybullet_data's duck, mug, teddy, bunny, soccer ball and first 20
    ``random_urdfs``, and a can with 2 mm walls; 0 for a 10 x 10 cm plate 0.5 mm thick.

    Args:
        grid: the grid built for `mesh`.
        mesh: the watertight mesh (positive volume).
        name: object or file name for the message.
        min_fraction: the smallest fraction of the volume the nodes may cover.

    Returns:
        The message (what is wrong and what to do), or None when the grid sees the inside.
    """
    volume = float(mesh.volume)
    covered = float((grid.values < 0).sum()) * float(np.prod(grid.spacing))
    if not volume > 0 or covered >= min_fraction * volume:
        return None
    nx, ny, nz = grid.resolution
    spacing = " x ".join(f"{1000 * h:.2f}" for h in grid.spacing)
    return (f"{name}: its SDF grid ({nx} x {ny} x {nz} nodes, spacing {spacing} mm) has nodes inside only "
            f"{100 * covered / volume:.0f}% of its volume: the object is thinner than the spacing (mean "
            f"thickness 2 x volume / area = {2000 * volume / float(mesh.area):.2f} mm), and the penetration "
            f"energy (ERF) cannot see a hand inside it; build the object with a finer sdf_resolution (an int, "
            f"or (nx, ny, nz) for more nodes along a thin axis) or a smaller sdf_margin")
