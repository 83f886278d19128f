"""Voxel downsampling: the budget, even density, normals, thin plates, labels, outliers, seeds, frames."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.geometry.cloud import PointCloud
from polysim.io.downsample import DownsampleConfig, downsample
from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope
from polysim.evaluation.shapes import TestSolid, get_solid, sample_surface


@pytest.fixture(scope="module")
def bracket():
    return sample_surface(get_solid("l_bracket"), 120_000, noise=0.001, random_state=1)


def _face_of_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float) -> np.ndarray:
    """Index 0..5 of the box face each point lies on (-1 when none): -x, +x, -y, +y, -z, +z."""
    face = np.full(len(points), -1)
    for axis in range(3):
        face[np.abs(points[:, axis] - lo[axis]) < tol] = 2 * axis
        face[np.abs(points[:, axis] - hi[axis]) < tol] = 2 * axis + 1
    return face


def test_budget_is_met_and_mostly_filled(bracket):
    out, info = downsample(bracket, 20_000)
    assert 0.8 * 20_000 <= len(out) <= 20_000 == 20_000
    assert info["downsampled"] and info["input_points"] == len(bracket) and info["output_points"] == len(out)
    assert 0 < info["cell_fraction"] < 0.05 and info["voxels"] <= len(bracket) and np.isclose(info["cell"], info["cell_fraction"] * bracket.diagonal)
    assert out.meta["downsample"] == info
    small, info = downsample(bracket, len(bracket))
    assert small is bracket and not info["downsampled"]
    for bad in (3, 0, 2.5, "10"):
        with pytest.raises(PolysimError, match="max_points"):
            downsample(bracket, bad)


def test_points_stay_on_the_surface_with_their_normals(bracket):
    out, _ = downsample(bracket, 15_000)
    solid = get_solid("l_bracket")
    distance = np.abs(np.min([np.abs(p.signed_distance(out.points)) for p in solid.parts], axis=0))
    assert np.percentile(distance, 95) < 0.01 * solid.diagonal
    assert np.allclose(np.linalg.norm(out.normals, axis=1), 1.0)
    # each output normal agrees with the true plane of its majority label
    planes = bracket.plane_equations[out.plane_labels]
    assert np.mean(np.einsum("ij,ij->i", out.normals, planes[:, :3]) > 0.9) > 0.97


def test_labels_are_the_majority_of_their_voxel(bracket):
    out, _ = downsample(bracket, 15_000)
    eq = bracket.plane_equations[out.plane_labels]
    off_plane = np.abs(np.einsum("ij,ij->i", out.points, eq[:, :3]) - eq[:, 3])
    assert np.mean(off_plane < 0.01 * bracket.diagonal) > 0.98
    parts = out.meta["part_labels"]
    assert parts.shape == (len(out),) and set(np.unique(parts)) <= set(np.unique(bracket.meta["part_labels"]))


def test_a_ten_times_denser_face_comes_out_even():
    """A box scan whose +z face has 10× the density: afterwards every face has about the same density."""
    solid = get_solid("box")
    cloud = sample_surface(solid, 60_000, random_state=0)
    lo, hi = solid.bounds
    top = cloud.points[:, 2] > hi[2] - 1e-9
    extra = sample_surface(solid, 600_000, random_state=1)
    extra = extra.subset(extra.points[:, 2] > hi[2] - 1e-9)
    dense = PointCloud(np.vstack([cloud.points, extra.points]), np.vstack([cloud.normals, extra.normals]), name="dense")
    face = _face_of_box(dense.points, lo, hi, 1e-9)
    area = np.array([np.prod(np.delete(hi - lo, a)) for a in range(3) for _ in range(2)])
    before = np.bincount(face[face >= 0], minlength=6) / area
    assert before[5] > 8 * np.median(before[:5]) and top.any()
    out, _ = downsample(dense, 20_000)
    face = _face_of_box(out.points, lo, hi, 0.004 * solid.diagonal)
    after = np.bincount(face[face >= 0], minlength=6) / area
    assert after[5] < 1.5 * np.median(after[:5])


def test_both_sides_of_a_thin_plate_are_kept():
    """A plate 1% as thick as wide: voxels span both sides; opposite normals are not averaged away."""
    plate = TestSolid("plate", (Polytope.box([0, 0, 0], [1, 1, 0.01]),))
    cloud = sample_surface(plate, 100_000, random_state=0)
    out, info = downsample(cloud, 10_000)
    assert info["cell"] > 0.01  # the voxels are thicker than the plate
    big = out.subset(np.abs(out.normals[:, 2]) > 0.9)
    up, down = np.sum(big.normals[:, 2] > 0), np.sum(big.normals[:, 2] < 0)
    assert min(up, down) > 0.4 * (up + down) and len(big) > 0.8 * len(out)
    # each point keeps its own side: +z normals on the top sheet, -z on the bottom one
    assert np.mean((big.normals[:, 2] > 0) == (big.points[:, 2] > 0.005)) > 0.99
    merged, _ = downsample(cloud, 10_000, config=DownsampleConfig(split_opposite_normals=False))
    mixed = np.abs(merged.points[:, 2] - 0.005) < 0.0025  # centroids of both sheets, between them
    assert mixed.mean() > 0.2 and np.mean(np.abs(big.points[:, 2] - 0.005) < 0.0025) < 0.01


def test_sparse_outliers_do_not_take_over_the_budget():
    """1% outliers in a 300k-point scan reduced 10×: each stray point would take a voxel of its own
    (~10% of the output); the neighbourhood rule keeps them near their share."""
    cloud = sample_surface(get_solid("l_bracket"), 300_000, outliers=0.01, random_state=2)
    outliers_in = np.mean(cloud.meta["part_labels"] < 0)
    out, info = downsample(cloud, 30_000)
    outliers_out = np.mean(out.meta["part_labels"] < 0)
    assert outliers_out < 3.5 * outliers_in and info["sparse_dropped"] > 0 and len(out) > 0.9 * 30_000
    naive, _ = downsample(cloud, 30_000, config=DownsampleConfig(sparse_fraction=0.0))
    assert np.mean(naive.meta["part_labels"] < 0) > 3 * outliers_out  # what the sparse rule prevents


def test_same_seed_same_bytes_other_seed_other_grid(bracket):
    a, _ = downsample(bracket, 10_000, random_state=7)
    b, _ = downsample(bracket, 10_000, random_state=7)
    c, _ = downsample(bracket, 10_000, random_state=8)
    assert a.points.tobytes() == b.points.tobytes() and a.normals.tobytes() == b.normals.tobytes()
    assert len(a) != len(c) or not np.array_equal(a.points, c.points)


@pytest.mark.parametrize("scale, offset", [(1e-3, 0.0), (1e3, 0.0), (1.0, 1e6)])
def test_scaling_and_moving_change_nothing(bracket, scale, offset):
    ref, info_ref = downsample(bracket, 10_000)
    moved = PointCloud(bracket.points * scale + offset, bracket.normals, bracket.plane_labels, name="m")
    out, info = downsample(moved, 10_000)
    assert len(out) == len(ref) and np.isclose(info["cell_fraction"], info_ref["cell_fraction"])
    err = np.abs((out.points - offset) / scale - ref.points).max()
    assert err < 1e-6 * bracket.diagonal
    assert np.array_equal(out.plane_labels, ref.plane_labels)


@pytest.mark.slow
def test_missing_normals_are_estimated_after_thinning_a_dense_noisy_cloud():
    """On a dense cloud a point's 16 neighbours span less than the noise, so normals estimated
    before thinning are noise; estimated on the thinned cloud they see the surface."""
    from polysim.config import Config
    from polysim.evaluation.metrics import volume_iou
    from polysim.pipeline import reconstruct

    solid = get_solid("l_bracket")
    sample = sample_surface(solid, 150_000, noise=0.008, outliers=0.0, random_state=3)
    rec = reconstruct(PointCloud(sample.points, None, name="dense"), Config(max_points=15_000), seed=0)
    assert rec.info["downsample"]["downsampled"] and rec.cloud.meta["normals"] == "estimated"
    assert len(rec.cloud.points) == len(rec.cloud.normals) == rec.info["downsample"]["output_points"]
    assert "normals" in rec.timings  # the stage ran on the thinned cloud
    iou = volume_iou([p.mesh() for p in rec.polytopes], list(solid.parts))
    assert len(rec.polytopes) == 2 and iou >= 0.85, (len(rec.polytopes), iou)
