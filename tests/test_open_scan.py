"""Open scans (issue 17): a box scanned without its floor, or standing on a ground sheet, gives the
closed box, and the run says which sides it closed by assumption."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.checks.fidelity import measure
from polysim.evaluation.metrics import volume_iou
from polysim.evaluation.shapes import get_solid, sample_surface
from polysim.geometry.cloud import PointCloud
from polysim.pipeline import reconstruct
from polysim.stages.open_scan import closed_cloud, find_open_sides


def _box_without_floor(n: int = 8000, noise: float = 0.002) -> tuple[PointCloud, object]:
    """Samples of the 0.6 x 0.4 x 0.25 box (z up) with the points of its bottom face removed."""
    solid = get_solid("box")
    sample = sample_surface(solid, n, noise, 0.0, random_state=3)
    bottom = sample.normals[:, 2] < -0.9
    return PointCloud(sample.points[~bottom], sample.normals[~bottom], name="open_box"), solid


def _ground_sheet(lo: np.ndarray, hi: np.ndarray, z: float, spacing: float, seed: int = 4) -> np.ndarray:
    """A jittered square lattice of points at height ``z`` over the box [lo, hi] (x, y)."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing), indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.normal(0.0, 0.1 * spacing, (gx.size, 2))
    return np.column_stack([xy, np.full(len(xy), z) + rng.normal(0.0, 0.002, len(xy))])


def _box_on_ground() -> tuple[PointCloud, object, int]:
    cloud, solid = _box_without_floor()
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    size = hi - lo
    sheet = _ground_sheet(lo[:2] - 0.6 * size[:2], hi[:2] + 0.6 * size[:2], float(lo[2]), 0.012)
    outside = ~np.all((sheet[:, :2] > lo[:2]) & (sheet[:, :2] < hi[:2]), axis=1)  # nothing scanned under it
    sheet = sheet[outside]
    points = np.vstack([cloud.points, sheet])
    normals = np.vstack([cloud.normals, np.tile([0.0, 0.0, 1.0], (len(sheet), 1))])
    return PointCloud(points, normals, name="box_on_ground"), solid, len(sheet)


def test_a_closed_box_is_not_an_open_scan():
    sample = sample_surface(get_solid("box"), 8000, 0.002, 0.0, random_state=3)
    scan = find_open_sides(PointCloud(sample.points, sample.normals))
    assert not scan.is_open and scan.sides == () and scan.floor is None


def test_a_box_without_its_floor_is_closed_at_its_lowest_points():
    cloud, _ = _box_without_floor()
    scan = find_open_sides(cloud)
    assert not scan.ground.any()
    assert scan.floor == pytest.approx(cloud.points[:, 2].min(), abs=1e-9)
    assert any(side.startswith("bottom:") for side in scan.sides)
    assumed = scan.fill_points[scan.fill_groups == 0]
    assert np.all(scan.fill_normals[scan.fill_groups == 0] == [0.0, 0.0, -1.0])
    # the floor spans the footprint: 0.6 x 0.4 within a few point spacings
    assert np.ptp(assumed[:, 0]) == pytest.approx(0.6, abs=0.05) and np.ptp(assumed[:, 1]) == pytest.approx(0.4, abs=0.05)
    closed = closed_cloud(cloud, scan)
    scanned = len(closed) - len(scan.fill_points)
    assert scanned >= 0.98 * len(cloud)  # the box's own points are on the closed surface, none inside it
    normals = closed.normals[:scanned]
    top = (closed.points[:scanned, 2] > cloud.points[:, 2].max() - 0.01) & (np.abs(normals[:, 2]) > 0.9)
    assert np.mean(normals[top, 2] > 0) > 0.99  # the scanned top stays outward


def test_a_box_on_a_ground_sheet_leaves_the_sheet_out():
    cloud, _, sheet = _box_on_ground()
    scan = find_open_sides(cloud)
    assert scan.ground[-sheet:].mean() > 0.95 and not scan.ground[:-sheet].any()
    assert scan.floor == pytest.approx(cloud.points[:, 2].min(), abs=0.01)
    assert [s.split(":")[0] for s in scan.sides] == ["ground", "bottom", "walls"]


@pytest.mark.slow
def test_reconstructing_a_box_without_its_floor_gives_the_box():
    cloud, solid = _box_without_floor()
    rec = reconstruct(cloud, seed=0)
    assert len(rec.polytopes) == 1
    assert volume_iou(rec.meshes(), list(solid.parts)) >= 0.95
    fid = rec.fidelity
    assert fid.passed, fid.failures
    assert any(side.startswith("bottom:") for side in fid.closed_sides)
    assert rec.info["open_scan"]["closed_sides"] == list(fid.closed_sides)
    assert '"open_scan"' in rec.to_json()
    # what `polysim check --against` measures: the same verdict from the input alone
    again = measure(rec.meshes(), cloud)
    assert again.passed, again.failures
    assert again.closed_sides == fid.closed_sides


@pytest.mark.slow
def test_reconstructing_a_box_on_a_ground_sheet_gives_the_box_not_a_slab():
    cloud, solid, sheet = _box_on_ground()
    rec = reconstruct(cloud, seed=0)
    assert len(rec.polytopes) == 1
    assert volume_iou(rec.meshes(), list(solid.parts)) >= 0.95
    fid = rec.fidelity
    assert fid.ground_points >= 0.95 * sheet
    assert fid.input_to_parts.p95 <= 0.01 and fid.parts_to_input.p95 <= 0.02
    assert fid.passed, fid.failures
    assert [s.split(":")[0] for s in fid.closed_sides] == ["ground", "bottom", "walls"]
