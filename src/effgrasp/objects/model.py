"""ObjectModel: one rigid object as the energies and the networks see it."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import trimesh

from effgrasp.errors import ConfigError, MeshError
from effgrasp.objects.cleaning import outer_solid
from effgrasp.objects.loading import load_mesh
from effgrasp.objects.repair import RepairSettings, repair_mesh
from effgrasp.objects.sdf import SDFGrid, check_points, default_cache_dir, missed_interior
from effgrasp.objects.surface import nearest_points, sample_surface
from effgrasp.objects.units import check_extent

__all__ = ["DEFAULT_N_POINTS", "ObjectModel"]

log = logging.getLogger(__name__)

DEFAULT_N_POINTS = 4096


class ObjectModel:
    """A watertight object mesh in metres, its surface point cloud and its SDF.

    The object's frame is the mesh's own (procedural shapes are centred on their centre
    of mass); nothing is moved on loading. Meshes that are not closed get a watertight
    proxy (:func:`effgrasp.objects.repair.repair_mesh`): the SDF, the point cloud, the
    simulator's convex parts and Pen all use the proxy (its mass too); ``display_mesh``
    is the source as given (scaled), for rerun and figures. A hollow solid (a sealed
    can) keeps its cavity for its mass, and the SDF, the cloud and the convex parts are
    of ``solid``, its cavities filled: no hand reaches them but through the wall.

    Attributes:
        name: object name (a file's stem for :meth:`from_file`).
        mesh: the scaled, watertight, outward-wound ``trimesh.Trimesh``, metres (the
            source itself when it was closed, else its proxy).
        solid: ``mesh`` with the shells that lie inside its other shells dropped
            (:func:`effgrasp.objects.cleaning.outer_solid`): ``mesh`` itself unless
            the object is hollow (``repair["sealed_shells"]`` > 0).
        display_mesh: the scaled source mesh, unrepaired (UVs and parts as given).
        repair: JSON-safe report of what was done to get ``mesh`` (``status`` "closed",
            "merged" or "remeshed", ``steps``, ``hausdorff_mm``, ...; see
            :class:`effgrasp.objects.repair.RepairResult`), plus ``extent_m``,
            ``size_warning``, ``sealed_shells`` (cavity shells filled in ``solid``) and, once the SDF grid is built, ``sdf_warning``
            (:meth:`check_sdf_grid`).
        scale: factor applied to the source mesh's vertices.
        mesh_path: the source file, or None for meshes built in memory.
        points: (N, 3) surface points sampled uniformly by area, the same for the same
            (mesh, n_points, seed).
        normals: (N, 3) unit outward normals at ``points``.
        device, dtype: where ``points`` and ``normals`` live.
        sdf_resolution, sdf_margin: settings of the SDF grid (built on first use).
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        name: str,
        *,
        scale: float = 1.0,
        mesh_path: str | os.PathLike[str] | None = None,
        n_points: int = DEFAULT_N_POINTS,
        seed: int = 0,
        sdf_resolution: int | Sequence[int] = 64,
        sdf_margin: float = 0.03,
        cache_dir: str | os.PathLike[str] | None = None,
        disk_cache: bool = True,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        size_check: str = "warn",
        repair_settings: RepairSettings | None = None,
    ):
        """Scale, check and repair ``mesh`` and sample its surface; prefer the classmethods.

        Args:
            mesh: source mesh, units of the source; not modified.
            name: object name.
            scale: multiplies the vertices (to metres).
            mesh_path: file the mesh came from, if any.
            n_points: surface points N.
            seed: seed of the point sampling.
            sdf_resolution: SDF grid nodes per axis, int or (nx, ny, nz). Keep the node
                spacing (extent + 2 * margin) / (resolution - 1) under the thinnest wall:
                64 gives ~2.5 mm for a 10 cm object, enough for a mug's 5 mm wall.
            sdf_margin: padding of the SDF grid's box around the mesh, metres.
            cache_dir: directory of SDF grids and proxy meshes cached on disk (under
                ``sdf/`` and ``proxy/``, keyed by mesh hash and settings); None means
                :func:`effgrasp.objects.default_cache_dir` (``$EFFGRASP_CACHE`` or
                ``~/.cache/effgrasp``), looked up when the grid is first built.
            disk_cache: False keeps grids and proxies in memory only.
            device, dtype: of ``points`` and ``normals``.
            size_check: "warn" (log the likely fix when the largest extent is outside
                1-50 cm), "error" (raise instead) or "off".
            repair_settings: knobs of the watertight proxy; default
                :class:`~effgrasp.objects.repair.RepairSettings`.

        Raises:
            ConfigError: non-positive or non-finite scale.
            MeshError: a mesh with no volume (flat, a lone triangle, an open sheet),
                no area or non-finite vertices; with ``size_check="error"``, an
                implausible size.
        """
        if not 0 < scale < float("inf"):
            raise ConfigError(f"{mesh_path or name}: scale must be a finite number > 0, got {scale}")
        label = str(mesh_path or name)
        scaled = mesh.copy()
        if scale != 1.0:
            scaled.apply_scale(scale)
        directory = (Path(cache_dir) if cache_dir is not None else default_cache_dir()) if disk_cache else None
        repaired = repair_mesh(scaled, name=label, settings=repair_settings, cache_dir=directory)
        self.mesh: trimesh.Trimesh = repaired.mesh
        self.display_mesh: trimesh.Trimesh = scaled
        extent = float(np.max(self.mesh.extents))
        warning = check_extent(extent, label, scale, size_check)
        self.solid, sealed = outer_solid(self.mesh)
        self.repair: dict = {**repaired.report, "extent_m": extent, "size_warning": warning,
                             "sealed_shells": sealed}
        (log.debug if repaired.report["status"] == "closed" else log.info)("%s", repaired.summary(label))
        self.name = name
        self.scale = float(scale)
        self.mesh_path = None if mesh_path is None else str(mesh_path)
        self.n_points = int(n_points)
        self.seed = int(seed)
        self.sdf_resolution = sdf_resolution
        self.sdf_margin = float(sdf_margin)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.disk_cache = bool(disk_cache)
        self._sdf_grid: SDFGrid | None = None
        points, normals = sample_surface(self.solid, self.n_points, self.seed)  # no points on a cavity's wall
        self.device = torch.device(device)
        self.dtype = dtype
        self.points = torch.as_tensor(points, dtype=dtype, device=self.device)
        self.normals = torch.as_tensor(normals, dtype=dtype, device=self.device)

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        scale: float = 1.0,
        *,
        name: str | None = None,
        n_points: int = DEFAULT_N_POINTS,
        seed: int = 0,
        sdf_resolution: int | Sequence[int] = 64,
        sdf_margin: float = 0.03,
        cache_dir: str | os.PathLike[str] | None = None,
        disk_cache: bool = True,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        size_check: str = "warn",
        repair_settings: RepairSettings | None = None,
    ) -> ObjectModel:
        """Load a .obj/.stl/.ply/.glb/.gltf/.off file (a scene's nodes are placed and concatenated).

        Open, textured and multi-part meshes are accepted: see :class:`ObjectModel`.

        Args:
            path: mesh file.
            scale: multiplies the file's vertices (to metres).
            name: object name; default the file's stem.
            n_points, seed, sdf_resolution, sdf_margin, cache_dir, disk_cache, device, dtype,
                size_check, repair_settings: as for :class:`ObjectModel`.

        Raises:
            FileNotFoundError: no file at ``path``.
            MeshError: unknown format, empty or unreadable file, no triangles, or a
                mesh with no volume (see :class:`ObjectModel`).
        """
        return cls(
            load_mesh(path),
            name or Path(path).stem,
            scale=scale,
            mesh_path=path,
            n_points=n_points,
            seed=seed,
            sdf_resolution=sdf_resolution,
            sdf_margin=sdf_margin,
            cache_dir=cache_dir,
            disk_cache=disk_cache,
            device=device,
            dtype=dtype,
            size_check=size_check,
            repair_settings=repair_settings,
        )

    @classmethod
    def from_trimesh(
        cls,
        mesh: trimesh.Trimesh,
        name: str,
        scale: float = 1.0,
        *,
        n_points: int = DEFAULT_N_POINTS,
        seed: int = 0,
        sdf_resolution: int | Sequence[int] = 64,
        sdf_margin: float = 0.03,
        cache_dir: str | os.PathLike[str] | None = None,
        disk_cache: bool = True,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        size_check: str = "warn",
        repair_settings: RepairSettings | None = None,
    ) -> ObjectModel:
        """Wrap an in-memory mesh (not modified); arguments as for :class:`ObjectModel`.

        Raises:
            MeshError: not a non-empty Trimesh, or a mesh with no volume.
        """
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise MeshError(f"{name}: expected a non-empty trimesh.Trimesh, got {type(mesh).__name__}")
        return cls(
            mesh,
            name,
            scale=scale,
            n_points=n_points,
            seed=seed,
            sdf_resolution=sdf_resolution,
            sdf_margin=sdf_margin,
            cache_dir=cache_dir,
            disk_cache=disk_cache,
            device=device,
            dtype=dtype,
            size_check=size_check,
            repair_settings=repair_settings,
        )

    # -- geometry ------------------------------------------------------------------
    @property
    def volume(self) -> float:
        """Enclosed volume, cubic metres."""
        return float(self.mesh.volume)

    @property
    def center(self) -> np.ndarray:
        """(3,) centre of mass (uniform density), metres."""
        return np.asarray(self.mesh.center_mass, dtype=np.float64)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lowest and highest corners of the axis-aligned bounding box, metres."""
        return np.asarray(self.mesh.bounds, dtype=np.float64)

    # -- distances -----------------------------------------------------------------
    @property
    def sdf_grid(self) -> SDFGrid:
        """The SDF grid, built (or read from the disk cache) on first access; a grid that
        misses the object's inside logs a warning then (see :meth:`check_sdf_grid`)."""
        if self._sdf_grid is None:
            self.check_sdf_grid()
        return self._sdf_grid

    def check_sdf_grid(self, log_warning: bool = True) -> str | None:
        """Build the SDF grid if it is not yet, and say whether it misses the object's inside.

        A part thinner than the node spacing (a plate) can have no node inside it, and the
        penetration energy is then blind to it (:func:`effgrasp.objects.sdf.missed_interior`).
        The message is kept as ``repair["sdf_warning"]`` and logged once, when the grid is built.

        Args:
            log_warning: False builds the grid without logging, for a caller that prints
                the message itself (effgrasp-data mesh's report).

        Returns:
            The warning, or None when the grid sees the object's inside.
        """
        if self._sdf_grid is None:
            directory = (self.cache_dir or default_cache_dir()) if self.disk_cache else None
            grid = SDFGrid.from_mesh(self.solid, resolution=self.sdf_resolution, margin=self.sdf_margin,
                                     cache_dir=directory)
            self.repair["sdf_warning"] = missed_interior(grid, self.solid, str(self.mesh_path or self.name))
            if self.repair["sdf_warning"] and log_warning:
                log.warning("%s", self.repair["sdf_warning"])
            self._sdf_grid = grid
        return self.repair.get("sdf_warning")

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance to the surface, negative inside (see :mod:`effgrasp.objects.sdf`).

        Args:
            points: (..., 3) floating tensor, metres, object frame, any device.

        Returns:
            (...) tensor on the device and of the dtype of ``points``, differentiable
            w.r.t. ``points``.

        Raises:
            ValueError: the last dimension is not 3.
        """
        check_points(points)
        return self.sdf_grid(points)

    def sdf_numpy(self, points: np.ndarray) -> np.ndarray:
        """:meth:`sdf` for numpy callers (the simulator): (..., 3) float array -> (...) float64, no autograd."""
        with torch.no_grad():
            return self.sdf(torch.as_tensor(points, dtype=torch.float32)).cpu().numpy().astype(np.float64)

    def nearest_surface_distance(
        self, points: torch.Tensor, return_index: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Unsigned distance from each query to the nearest point of ``self.points``.

        This is the point-cloud distance the energies use (it over-estimates the distance
        to the true surface by at most the cloud's spacing); use ``sdf(points).abs()``
        for the distance to the mesh itself.

        Args:
            points: (..., 3) floating tensor, e.g. (B, N, 3) hand points, any device.
            return_index: also return the index of the nearest object point.

        Returns:
            distance: (...) tensor, dtype and device of ``points``, differentiable.
            index: (...) int64 indices into ``self.points``, if ``return_index``.

        Raises:
            ValueError: the last dimension is not 3.
        """
        check_points(points)
        distance, index = nearest_points(points, self.points)
        return (distance, index) if return_index else distance

    def translated(self, offset: Sequence[float] | np.ndarray) -> ObjectModel:
        """A copy of this object moved by `offset`: meshes, points and SDF grid.

        The grid's box moves with the mesh and its values are kept (distances do not
        change under a translation), so the copy costs no SDF build. `effgrasp-sample`
        samples a user's mesh moved to its centre of mass, where the training objects
        sit, and moves the grasps back.

        Args:
            offset: (3,) metres added to every vertex and point.

        Returns:
            A new ObjectModel (``mesh_path`` kept, as the source file it came from);
            this one is not changed.
        """
        off = np.asarray(offset, dtype=np.float64).reshape(3)
        grid = self.sdf_grid  # built (or read from the cache) for this mesh, then moved
        new = object.__new__(ObjectModel)
        new.__dict__.update(self.__dict__)
        new.repair = dict(self.repair)
        new.mesh = self.mesh.copy()
        new.mesh.apply_translation(off)
        if self.solid is self.mesh:
            new.solid = new.mesh
        else:
            new.solid = self.solid.copy()
            new.solid.apply_translation(off)
        new.display_mesh = self.display_mesh.copy()
        new.display_mesh.apply_translation(off)
        new.points = self.points + torch.as_tensor(off, dtype=self.dtype, device=self.device)
        new.normals = self.normals.clone()
        new._sdf_grid = SDFGrid(grid.values, grid.lower + off, grid.upper + off, grid.build_seconds)
        new._sdf_grid.to(self.device, self.dtype)
        return new

    # -- devices -------------------------------------------------------------------
    def to(self, device: str | torch.device | None = None, dtype: torch.dtype | None = None) -> ObjectModel:
        """Move ``points``/``normals`` (and a built SDF grid) in place; returns self."""
        self.device = torch.device(device) if device is not None else self.device
        self.dtype = dtype or self.dtype
        self.points = self.points.to(self.device, self.dtype)
        self.normals = self.normals.to(self.device, self.dtype)
        if self._sdf_grid is not None:
            self._sdf_grid.to(self.device, self.dtype)
        return self

    def __repr__(self) -> str:
        ext = np.round(self.mesh.extents * 100, 1).tolist()
        return (
            f"ObjectModel(name={self.name!r}, faces={len(self.mesh.faces)}, extents_cm={ext}, "
            f"n_points={self.n_points}, device={self.device})"
        )
