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


def _lidar_wings(seed: int = 5) -> tuple[PointCloud, float]:
    """An airborne-LiDAR-like scan of a tall block with a low wing beside it (z up, no floor): the
    roofs sampled densely, the walls sparsely, the wall between the roofs not at all. The wing is
    0.08 tall, a few point spacings: the outside votes' voxels see no interior in it. Returns the
    cloud and the wing's roof height."""
    rng = np.random.default_rng(seed)
    spacing, wing = 0.012, 0.08

    def sheet(lo, hi, z, normal, step):
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step), indexing="ij")
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
        return pts, np.tile(normal, (len(pts), 1))

    def wall(a, b, z0, z1, normal, step):
        t = np.arange(0.0, 1.0, step / np.linalg.norm(np.subtract(b, a)))
        zs = np.arange(z0, z1, step)
        xy = np.asarray(a) + t[:, None] * (np.subtract(b, a))
        pts = np.column_stack([np.repeat(xy, len(zs), axis=0), np.tile(zs, len(xy))])
        return pts, np.tile(normal, (len(pts), 1))

    parts = [sheet((0.0, 0.0), (0.5, 0.4), 0.3, (0, 0, 1), spacing),  # the tall block's roof
             sheet((0.5 + spacing, 0.0), (0.8, 0.4), wing, (0, 0, 1), spacing),  # the wing's roof
             wall((0.0, 0.0), (0.8, 0.0), 0.0, wing, (0, -1, 0), 3 * spacing),  # sparse outer walls
             wall((0.0, 0.4), (0.8, 0.4), 0.0, wing, (0, 1, 0), 3 * spacing),
             wall((0.0, 0.0), (0.0, 0.4), 0.0, 0.3, (-1, 0, 0), 3 * spacing)]
    pts = np.vstack([p for p, _ in parts]) + rng.normal(0.0, 0.1 * spacing, (sum(len(p) for p, _ in parts), 3))
    return PointCloud(pts, np.vstack([n for _, n in parts]).astype(float), name="wings"), wing


def test_a_low_wing_keeps_its_roof_up_and_its_volume():
    from polysim.config import Config
    from polysim.geometry.frames import projected_inliers
    from polysim.solvers.problem import object_target
    from polysim.stages.open_scan import enclosed, extract_closed_planes, with_assumed
    from polysim.stages.planes import extract_planes
    from polysim.stages.structure import structure

    cloud, wing = _lidar_wings()
    scan = find_open_sides(cloud)
    assert scan.columns is not None and any(side.startswith("bottom:") for side in scan.sides)
    closed = closed_cloud(cloud, scan)
    scanned = len(closed) - len(scan.fill_points)
    roof = (np.abs(closed.points[:scanned, 2] - wing) < 0.01) & (closed.points[:scanned, 0] > 0.55)
    assert roof.sum() > 300
    assert np.mean(closed.normals[:scanned][roof, 2] > 0) > 0.95  # the wing's roof faces up, not into the wing
    # the step between the roofs is an assumed wall: a vertical face at x = 0.5 from the wing's roof up
    steps = [p for p in scan.face_planes if abs(p[0]) > 0.99 and abs(abs(p[3]) - 0.5) < 0.02]
    assert steps and any(s.startswith("steps:") for s in scan.sides)
    # and the target volume holds the wing (a step in from its surface)
    config = Config()
    planes = extract_closed_planes(closed, scan, extract_planes, config.planes, random_state=np.random.default_rng(0))
    structured = structure(closed, planes, config.structure)
    target = enclosed(object_target(structured, with_assumed(projected_inliers(closed, planes), scan), config.volume,
                                    closed.diagonal), closed.points, scan)
    nodes = target.nodes
    inner = (nodes[:, 0] > 0.6) & (nodes[:, 0] < 0.75) & (nodes[:, 1] > 0.05) & (nodes[:, 1] < 0.35) \
        & (nodes[:, 2] > 0.02) & (nodes[:, 2] < wing - 0.02)
    assert inner.sum() > 50 and np.mean(target.values.ravel()[inner] < 0) > 0.99


def _single_viewpoint(name: str, seed: int = 0):
    """``name`` scanned from one viewpoint in front (-y), to the right (+x) and above: the bottom, the
    back (+y) and the left side (-x) are never seen."""
    from polysim.evaluation.shapes import sample_from_viewpoint

    solid = get_solid(name)
    lo, hi = solid.bounds
    direction = np.array([0.55, -0.7, 0.45]) / np.linalg.norm([0.55, -0.7, 0.45])
    cloud = sample_from_viewpoint(solid, 30000, 0.5 * (lo + hi) + 3.0 * solid.diagonal * direction, 0.003,
                                  random_state=seed)
    return cloud, solid


def test_a_single_viewpoint_scan_sees_only_the_faces_towards_it():
    cloud, solid = _single_viewpoint("box")
    normals = cloud.normals
    assert 0.3 * 30000 < len(cloud) < 0.7 * 30000
    assert np.all(normals @ np.array([0.55, -0.7, 0.45]) > 0)  # no face turned away is sampled
    assert {tuple(np.rint(n).astype(int)) for n in normals} == {(1, 0, 0), (0, -1, 0), (0, 0, 1)}
    again, _ = _single_viewpoint("box")
    assert np.array_equal(cloud.points, again.points)  # seeded


def test_a_single_viewpoint_scan_names_the_sides_it_never_saw():
    cloud, _ = _single_viewpoint("l_bracket")
    scan = find_open_sides(cloud)
    assert any(side.startswith("bottom:") for side in scan.sides)
    walls = next(side for side in scan.sides if side.startswith("walls:"))
    assert "facing +y, -x)" in walls  # the back and the left side: closed by assumption


@pytest.mark.slow
@pytest.mark.parametrize("name", ["box", "l_bracket"])
def test_reconstructing_a_single_viewpoint_scan_gives_the_closed_solid(name):
    cloud, solid = _single_viewpoint(name)
    rec = reconstruct(cloud, seed=0)
    assert len(rec.polytopes) == solid.part_count
    assert volume_iou(rec.meshes(), list(solid.parts)) >= 0.9
    fid = rec.fidelity
    assert fid.passed, fid.failures
    assert fid.input_to_parts.p95 <= 0.015 and fid.parts_to_input.p95 <= 0.02
    assert any("facing +y, -x" in side for side in fid.closed_sides)
