"""Metrics: volume IoU and exact symmetric surface distance on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from polysim.errors import PolysimError
from polysim.evaluation.metrics import hulls_contain, part_count, surface_distance, volume_iou
from polysim.geometry.polytope import Polytope
from polysim.evaluation.shapes import get_solid

UNIT = Polytope.box([0, 0, 0], [1, 1, 1])
SHIFTED = Polytope.box([0.25, 0, 0], [1.25, 1, 1])


def test_identical_sets_give_iou_one_and_zero_distance():
    solid = get_solid("table")
    assert volume_iou(list(solid.parts), solid) == pytest.approx(1.0, abs=1e-12)
    mean, p95 = surface_distance(list(solid.parts), solid, n_samples=5000)
    assert mean < 1e-12 and p95 < 1e-12


def test_same_union_from_different_parts_is_identical():
    # the L-bracket split the other way: full-height upright plus the rest of the base
    other = [Polytope.box([0, 0, 0], [0.15, 0.3, 0.6]), Polytope.box([0.15, 0, 0], [0.8, 0.3, 0.15])]
    solid = get_solid("l_bracket")
    assert volume_iou(other, solid) == pytest.approx(1.0, abs=1e-12)
    mean, p95 = surface_distance(other, solid, n_samples=3000)
    assert mean < 1e-12 and p95 < 1e-12


def test_distances_are_exact_not_nearest_sample():
    # with only 50 samples a nearest-sample distance would be a sizeable fraction of the diagonal
    mean, p95 = surface_distance([UNIT], [UNIT.mesh()], n_samples=50)
    assert mean < 1e-12 and p95 < 1e-12


def test_shifted_box_iou_and_distance():
    assert volume_iou([SHIFTED], [UNIT]) == pytest.approx(0.75 / 1.25, rel=1e-12)
    assert volume_iou(SHIFTED, UNIT) == pytest.approx(0.6, rel=1e-12)
    mean, p95 = surface_distance([SHIFTED], [UNIT], n_samples=20000, random_state=1)
    # per box surface (area 6), distances to the other box's surface: the trailing face 0.25;
    # the leading face (inside the other box) min(0.25, distance to the face's rim), mean 0.875/6;
    # the four side faces 0.25 - x on their first quarter (mean 0.125 over area 4 * 0.25), else 0.
    expect = (0.25 + 0.875 / 6 + 4 * 0.25 * 0.125) / 6 / np.sqrt(3)
    assert mean == pytest.approx(expect, rel=0.03)
    assert p95 == pytest.approx(0.25 / np.sqrt(3), rel=1e-9)  # > 5% of the samples sit at 0.25


def test_grown_box():
    # inner-to-outer distances are all exactly 0.1; outer-to-inner ones are >= 0.1 (corners farther)
    grown = Polytope.box([-0.1, -0.1, -0.1], [1.1, 1.1, 1.1])
    mean, p95 = surface_distance([grown], [UNIT], n_samples=4000)
    diag = np.sqrt(3)
    assert mean >= 0.1 / diag - 1e-12 and p95 > 0.1 / diag
    assert p95 <= np.sqrt(3) * 0.1 / diag + 1e-12  # no point is farther than the corner offset
    assert volume_iou([grown], [UNIT]) == pytest.approx(1 / 1.2**3, rel=1e-12)


def test_metrics_are_scale_and_translation_free():
    solid = get_solid("ramp")
    parts = [Polytope.box([0, 0, 0], [1.0, 0.4, 0.25])]
    ref_iou = volume_iou(parts, solid)
    ref_dist = surface_distance(parts, solid, n_samples=4000)
    mat = np.diag([7.0, 7.0, 7.0, 1.0])
    mat[:3, 3] = [100.0, -50.0, 3.0]
    moved = [p.transformed(mat) for p in parts]
    assert volume_iou(moved, solid.transformed(mat)) == pytest.approx(ref_iou, rel=1e-9)
    dist = surface_distance(moved, solid.transformed(mat), n_samples=4000)
    assert dist == pytest.approx(ref_dist, rel=0.05)
    assert 0 < ref_iou < 1 and ref_dist[0] > 0


def test_disjoint_and_empty():
    far = Polytope.box([5, 5, 5], [6, 6, 6])
    assert volume_iou([far], [UNIT]) == 0.0
    assert volume_iou([], [UNIT]) == 0.0
    with pytest.raises(PolysimError):
        volume_iou([], [])
    with pytest.raises(PolysimError):
        surface_distance([], [UNIT])
    with pytest.raises(PolysimError):
        volume_iou("cube.obj", [UNIT])


def test_accepts_meshes_and_counts_parts():
    mesh = trimesh.creation.box(extents=(1, 1, 1))
    mesh.apply_translation([0.5, 0.5, 0.5])
    assert volume_iou([mesh], UNIT) == pytest.approx(1.0, abs=1e-12)
    assert part_count(get_solid("chair")) == 4
    assert part_count([UNIT, SHIFTED]) == 2
    assert part_count(mesh) == 1


def test_hulls_contain_agrees_with_a_delaunay_test_on_hulls_of_thousands_of_faces():
    """Fine hulls (as CoACD writes them) are tested in several blocks of points; every block counts."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(3)
    spheres = [trimesh.creation.icosphere(subdivisions=4).vertices + offset for offset in ((0, 0, 0), (1.5, 0, 0))]
    points = rng.uniform([-1.2, -1.2, -1.2], [2.7, 1.2, 1.2], size=(8000, 3))
    expected = np.zeros(len(points), dtype=bool)
    for verts in spheres:
        expected |= Delaunay(verts).find_simplex(points) >= 0
    got = hulls_contain(spheres, points)
    assert 0.2 < expected.mean() < 0.8
    assert np.count_nonzero(got != expected) <= 5  # points within rounding of a face may go either way
