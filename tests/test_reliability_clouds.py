"""Hostile clouds through ``polysim.reconstruct``: each one has a documented outcome, asserted here.

The rule for every case: a correct result (the true part count and a high volume IoU) or a clear
``PolysimError`` (one line) - never another exception and never a silently wrong result. Where the
outcome today is the correct result, the test asserts exactly that; where it is a clear error, the
test accepts either (a later fix that makes it correct must not fail the test). Clouds are 10k
points, written to a file when the case is about what a scan file holds (no normals, flipped ones).
The table of outcomes is in the README ("What polysim does with hostile input").
"""

from __future__ import annotations

import dataclasses

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import polysim  # noqa: E402
from polysim.geometry.cloud import PointCloud  # noqa: E402
from polysim.errors import PolysimError  # noqa: E402
from polysim.io import prepare_cloud, save_ply  # noqa: E402
from polysim.evaluation.metrics import volume_iou  # noqa: E402
from polysim.io.normals import estimate_normals, orient_normals  # noqa: E402
from polysim.pipeline import Config  # noqa: E402
from polysim.geometry.polytope import Polytope  # noqa: E402
from polysim.evaluation.shapes import TestSolid, get_solid, sample_surface  # noqa: E402

N = 10_000
BRACKET = get_solid("l_bracket")


def correct(result, solid: TestSolid, iou: float = 0.95, parts: set[int] | None = None) -> float:
    """Assert the result has the expected part count and IoU; return the IoU."""
    value = volume_iou(result.meshes(), solid)
    assert len(result.polytopes) in (parts or {solid.part_count}), len(result.polytopes)
    assert value >= iou, value
    return value


def correct_or_clear_error(source, solid: TestSolid, iou: float = 0.9, **kwargs) -> str:
    """The rule for cases whose outcome today is an error: a correct result or a one-line PolysimError."""
    try:
        result = polysim.reconstruct(source, **kwargs)
    except PolysimError as exc:
        assert "\n" not in str(exc)
        return str(exc)
    correct(result, solid, iou)
    return "ok"


@pytest.fixture(scope="module")
def bracket_scan():
    return sample_surface(BRACKET, N, noise=0.003, random_state=0)


# ----------------------------------------------------------------------------- correct results
def test_thirty_percent_uniform_outliers_in_a_file_without_normals(tmp_path):
    cloud = sample_surface(BRACKET, N, noise=0.003, outliers=0.3, random_state=0)
    assert np.mean(cloud.meta["part_labels"] < 0) == pytest.approx(0.3, abs=0.01)
    path = save_ply(tmp_path / "outliers.ply", cloud.points)
    correct(polysim.reconstruct(path), BRACKET)


@pytest.mark.slow
def test_one_face_ten_times_denser(bracket_scan):
    extra = sample_surface(BRACKET, 10 * N, noise=0.003, random_state=1)
    face = np.bincount(extra.plane_labels[extra.plane_labels >= 0]).argmax()
    extra = extra.subset(extra.plane_labels == face)
    dense = PointCloud(np.vstack([bracket_scan.points, extra.points]),
                       np.vstack([bracket_scan.normals, extra.normals]), name="dense")  # fmt: skip
    assert len(extra) > 0.5 * len(bracket_scan)
    correct(polysim.reconstruct(dense), BRACKET)


@pytest.mark.parametrize("case", ["flipped", "random signs"])
def test_flipped_and_unoriented_normals_in_a_file(bracket_scan, tmp_path, case):
    """The reader sees normals disagreeing with the outside test and re-orients their lines."""
    rng = np.random.default_rng(0)
    signs = -np.ones(N) if case == "flipped" else np.where(rng.random(N) < 0.5, -1.0, 1.0)
    path = save_ply(tmp_path / "bad_normals.ply", bracket_scan.points, bracket_scan.normals * signs[:, None])
    correct(polysim.reconstruct(path), BRACKET)


def test_flipped_normals_in_memory_through_prepare_cloud(bracket_scan):
    fixed = prepare_cloud(dataclasses.replace(bracket_scan, normals=-bracket_scan.normals, meta=dict(bracket_scan.meta)))
    assert fixed.meta["normals"] == "file-reoriented"
    assert np.mean(np.einsum("ij,ij->i", fixed.normals, bracket_scan.normals) > 0) > 0.99
    correct(polysim.reconstruct(fixed), BRACKET)


def test_flipped_normals_in_memory_directly(bracket_scan):
    correct(polysim.reconstruct(dataclasses.replace(bracket_scan, normals=-bracket_scan.normals, meta=dict(bracket_scan.meta))), BRACKET)


def test_two_parallel_planes_two_thousandths_of_the_diagonal_apart():
    """A step (two top faces) and a gap (two stacked slabs) 0.2% of the diagonal: below the noise
    level the planes merge; the answer is then one box, which is the solid within IoU 0.99."""
    diag = float(np.linalg.norm([1.0, 1.0, 0.3]))
    dz = 0.002 * diag
    step = TestSolid("step", (Polytope.box([0, 0, 0], [1, 0.5, 0.3]), Polytope.box([0, 0.5, 0], [1, 1, 0.3 + dz])))
    gap = TestSolid("gap", (Polytope.box([0, 0, 0], [1, 1, 0.3]), Polytope.box([0, 0, 0.3 + dz], [1, 1, 0.6])))
    for solid in (step, gap):
        correct(polysim.reconstruct(sample_surface(solid, N, noise=0.002, random_state=0)), solid, 0.99, {1, 2})


@pytest.mark.slow
def test_lidar_building_without_floor_and_with_sparse_walls(tmp_path):
    """No floor points, walls at 20% density, no normals: both parts are found; the open bottom
    is closed at the points' own bounding box (a facet on the clipping box, ``Config.margin``
    below the points, is moved up to them): IoU 0.916 measured (0.77 before that rule), 0.901
    with margin 0."""
    house = get_solid("house")
    cloud = sample_surface(house, 14_000, noise=0.003, random_state=0)
    lo = house.bounds[0]
    floor = (cloud.points[:, 2] < lo[2] + 0.01 * house.diagonal) & (cloud.normals[:, 2] < -0.9)
    wall = np.abs(cloud.normals[:, 2]) < 0.1
    keep = ~floor & (~wall | (np.random.default_rng(0).random(len(cloud)) < 0.2))
    path = save_ply(tmp_path / "building.ply", cloud.points[keep])
    correct(polysim.reconstruct(path), house, 0.9)
    correct(polysim.reconstruct(path, Config(margin=0.0)), house, 0.89)


# ----------------------------------------------------------------------------- clear errors
@pytest.mark.slow
def test_plate_one_percent_as_thick_as_wide():
    """1 × 1 × 0.01 at 10k points (1.5 point spacings thick). Today: a clear error ("no convex
    part fits the points") with the true normals and with estimated ones; never a wrong part."""
    plate = TestSolid("plate", (Polytope.box([0, 0, 0], [1, 1, 0.01]),))
    cloud = sample_surface(plate, N, random_state=0)
    correct_or_clear_error(cloud, plate)
    estimated = orient_normals(cloud.points, estimate_normals(cloud.points))
    # the two sheets are told apart by looking along the normal for the other one
    assert np.mean(np.einsum("ij,ij->i", estimated, cloud.normals) > 0) > 0.8
    correct_or_clear_error(PointCloud(cloud.points, None, name="plate"), plate)


@pytest.mark.parametrize("make, pattern", [
    (lambda: np.eye(3), "at least 4"),
    (lambda: np.linspace(0, 1, 500)[:, None] * [[1.0, 2.0, 3.0]], "one line"),
    (lambda: np.c_[np.random.default_rng(0).random((2000, 2)), np.zeros(2000)] @ get_solid("tilted_l_bracket")
     .parts[0].planes[:3, :3].T * 1e3 + 1e6, "one plane"),
])  # fmt: skip
def test_three_collinear_and_flat_clouds_are_clear_errors_from_files(tmp_path, make, pattern):
    path = save_ply(tmp_path / "degenerate.ply", make())
    with pytest.raises(PolysimError, match=pattern) as info:
        polysim.reconstruct(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_three_collinear_and_flat_clouds_in_memory():
    rng = np.random.default_rng(0)
    with pytest.raises(PolysimError, match="too few"):
        polysim.reconstruct(PointCloud(np.eye(3), name="three"))
    with pytest.raises(PolysimError, match="one line"):
        prepare_cloud(PointCloud(np.linspace(0, 1, 500)[:, None] * [[1.0, 2.0, 3.0]], name="line"))
    with pytest.raises(PolysimError, match="one plane"):
        prepare_cloud(PointCloud(np.c_[rng.random((2000, 2)), np.zeros(2000)], name="flat"))


def test_flat_and_collinear_clouds_in_memory_directly():
    flat = PointCloud(np.c_[np.random.default_rng(0).random((2000, 2)), np.zeros(2000)], name="flat")
    with pytest.raises(PolysimError, match="one plane"):
        polysim.reconstruct(flat)
    with pytest.raises(PolysimError, match="one line"):
        polysim.reconstruct(PointCloud(np.linspace(0, 1, 500)[:, None] * [[1.0, 2.0, 3.0]], name="line"))


# ----------------------------------------------------------------------------- duplicates
@pytest.mark.parametrize("twin", [0.0, 1e-9])
def test_every_point_duplicated(bracket_scan, twin):
    doubled = PointCloud(np.vstack([bracket_scan.points, bracket_scan.points + twin]),
                         np.vstack([bracket_scan.normals, bracket_scan.normals]), name="doubled")  # fmt: skip
    correct(polysim.reconstruct(doubled), BRACKET)


def test_half_the_points_duplicated(bracket_scan):
    half = PointCloud(np.vstack([bracket_scan.points, bracket_scan.points[: N // 2]]),
                      np.vstack([bracket_scan.normals, bracket_scan.normals[: N // 2]]), name="half")  # fmt: skip
    correct(polysim.reconstruct(half), BRACKET)
