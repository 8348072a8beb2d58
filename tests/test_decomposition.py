"""Convex decomposition: CoACD runs in a child process, and a crash there falls back to V-HACD."""

from __future__ import annotations

import sys

import pytest

from effgrasp.objects.shapes import make_object
from effgrasp.sim import decomposition
from effgrasp.sim.decomposition import convex_parts_file, read_parts_file


def test_a_crashing_coacd_falls_back_to_vhacd_with_a_warning(tmp_path, monkeypatch) -> None:
    """CoACD segfaults on pybullet_data's teddy2_VHACD_CHs.obj (at scale 0.1); in-process
    that killed the evaluator. A child that dies by SIGSEGV stands in for it here."""
    pytest.importorskip("coacd")  # without CoACD, V-HACD is the only method anyway
    crash = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    monkeypatch.setattr(decomposition, "COACD_COMMAND", crash)
    mesh = make_object("l_shape", seed=0).mesh  # non-convex: it is decomposed, not hulled
    with pytest.warns(RuntimeWarning, match=r"CoACD ended with signal SIGSEGV; decomposing it with V-HACD"):
        path, method = convex_parts_file(mesh, cache=tmp_path)
    assert method == "vhacd" and path.is_file()
    parts = read_parts_file(path)
    assert len(parts) >= 2  # an L-shape is not one hull
    lo = min(p.min(axis=0).min() for p in parts)
    assert lo >= mesh.bounds[0].min() - 0.01  # the parts cover the object, not something else
    assert convex_parts_file(mesh, cache=tmp_path) == (path, "cached")


def test_coacd_in_a_child_process_gives_parts(tmp_path) -> None:
    pytest.importorskip("coacd")
    mesh = make_object("l_shape", seed=0).mesh
    path, method = convex_parts_file(mesh, cache=tmp_path)
    assert method == "coacd" and len(read_parts_file(path)) >= 2


def test_a_hollow_object_collides_as_its_outer_solid(tmp_path) -> None:
    """A sealed can's convex parts are its outer cylinder (one hull): CoACD had cut the
    hollow mesh into 16 parts holding 124 of the cylinder's 502 cm^3, with gaps a finger
    could slip through into the cavity."""
    import trimesh

    outer = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    inner = trimesh.creation.cylinder(radius=0.038, height=0.096, sections=64)
    inner.invert()
    path, method = convex_parts_file(trimesh.util.concatenate([outer, inner]), cache=tmp_path)
    parts = read_parts_file(path)
    assert method == "hull" and len(parts) == 1
    assert trimesh.Trimesh(parts[0]).convex_hull.volume == pytest.approx(outer.volume, rel=1e-6)
