"""Plates and walls down to 0.5 % of the diagonal thick reconstruct as parts (issue 17): their exact
normals are kept (the outside votes of thin sheets, also where the sheets interleave under noise),
their edge strips get planes (a second detection among the points the sheets crowd out), and the
target volume refines its grid."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.evaluation.metrics import volume_iou
from polysim.evaluation.shapes import TestSolid, get_solid, random_rigid_transform, sample_surface
from polysim.geometry.cloud import PointCloud
from polysim.geometry.polytope import Polytope
from polysim.pipeline import Config, reconstruct


def plate(fraction: float) -> TestSolid:
    """A 1 x 0.6 plate ``fraction`` of its own diagonal thick."""
    thickness = fraction * np.sqrt(1.36 / (1.0 - fraction**2))
    return TestSolid(f"plate{fraction:g}", [Polytope.box(np.zeros(3), np.array([1.0, 0.6, thickness]))])


def _run(solid: TestSolid, noise: float):
    moved = solid.transformed(random_rigid_transform(7, size=solid.diagonal))
    sample = sample_surface(moved, 30000, noise, 0.0, random_state=1)
    rec = reconstruct(PointCloud(sample.points, sample.normals, name=solid.name), Config(), seed=0)
    return rec, volume_iou(rec.meshes(), list(moved.parts))


@pytest.mark.slow
def test_a_plate_one_percent_thick_is_one_part():
    """It was refused ("no convex part fits the points")."""
    solid = plate(0.01)
    assert np.linalg.norm(np.ptp(solid.parts[0].mesh().vertices, axis=0)) == pytest.approx(solid.diagonal)
    rec, iou = _run(solid, 0.001)
    assert len(rec.polytopes) == 1 and iou >= 0.95
    assert rec.volume.spacing < 0.5 * Config().volume.spacing  # the thin-wall grid resolved it


@pytest.mark.slow
def test_thin_box_with_one_percent_walls_is_its_five_parts():
    rec, iou = _run(get_solid("thin_box"), 0.001)
    assert len(rec.polytopes) == 5 and iou >= 0.95


@pytest.mark.slow
def test_a_plate_half_a_percent_thick_under_its_own_noise_is_one_part():
    """0.3 % noise on a 0.5 % plate: its file normals were flipped on half the points (the sheets
    interleave) and its edge strips found no plane, so it was refused."""
    rec, iou = _run(plate(0.005), 0.003)
    assert len(rec.planes) == 6
    assert len(rec.polytopes) == 1 and iou >= 0.95


def test_sheet_votes_see_the_other_sheet_of_a_plate_thinner_than_its_noise():
    """Two sheets 1 apart under noise 1: a probe along one point's normal cannot tell them apart,
    the offset of the two sheets' neighbour means can."""
    from scipy.spatial import cKDTree

    from polysim.io.normals import _sheet_votes

    rng = np.random.default_rng(0)
    n = 4000
    xy = rng.uniform(0, 60, size=(n, 2))
    top = rng.random(n) < 0.5
    z = np.where(top, 0.5, -0.5) + rng.normal(scale=1.0, size=n)
    pts = np.c_[xy, z]
    normals = np.zeros((n, 3))
    normals[:, 2] = np.where(top, 1.0, -1.0)
    votes = _sheet_votes(cKDTree(pts), pts, normals, np.arange(n))
    assert np.mean(votes > 0) > 0.5 and np.mean(votes < 0) < 0.01  # right where they vote
    flipped = _sheet_votes(cKDTree(pts), pts, -normals, np.arange(n))  # inward normals vote against
    assert np.mean(flipped < 0) > 0.5 and np.mean(flipped > 0) < 0.01
    one_sheet = _sheet_votes(cKDTree(pts[top]), pts[top], normals[top], np.arange(top.sum()))
    assert np.isnan(one_sheet).all()  # nothing facing away in reach: no vote
