"""The real files the issue names, reconstructed end to end with both solvers: part counts and, where a
reference solid exists, volume IoU (issue 5: test_points.vg -> 3 boxes at IoU >= 0.95 against
test_mesh.ply, PC93.xyz -> 3 parts, two_intersecting_boxes.ply -> 2 parts)."""

from __future__ import annotations

import pytest
import trimesh

from polysim.evaluation.metrics import volume_iou
from polysim.pipeline import Config, reconstruct
from polysim.geometry.polytope import Polytope


def closed_bodies(path) -> list[trimesh.Trimesh]:
    """The mesh's closed bodies (abspy's bracket mesh is two overlapping ones)."""
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    return [p for p in mesh.split(only_watertight=False) if p.is_volume]


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["ea", "exact"])
def test_bracket_scan_is_three_parts_matching_its_mesh(data_dir, solver):
    rec = reconstruct(data_dir / "test_points.vg", Config(solver=solver), seed=0)
    reference = closed_bodies(data_dir / "test_mesh.ply")
    assert len(reference) >= 1
    iou = volume_iou([Polytope(p.planes) for p in rec.polytopes], reference)
    print(f"test_points.vg {solver}: {len(rec.polytopes)} parts, IoU {iou:.3f}")
    # the skin filter takes the 1.5%-high ridges and chamfer slivers the scan shows (6 parts -> 3)
    assert len(rec.polytopes) == 3
    assert iou >= 0.95


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["ea", "exact"])
@pytest.mark.parametrize("name, parts", [("PC93.xyz", 3), ("two_intersecting_boxes.ply", 2)])
def test_real_scans_give_their_part_counts(data_dir, solver, name, parts):
    rec = reconstruct(data_dir / name, Config(solver=solver), seed=0)
    assert len(rec.polytopes) == parts
