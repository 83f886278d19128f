"""Plates and walls about 1 % of the diagonal thick reconstruct as parts (issue 17): their exact
normals are kept (the outside votes of thin sheets), and the target volume refines its grid."""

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
