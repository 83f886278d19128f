"""Invariance: the same scan moved, rotated or rescaled gives the same answer.

A test solid's scan (10k points, 0.3% noise, 1% outliers) is reconstructed as is and after a
random rigid motion, a uniform scale of ×0.001, ×1000 and ×1e12, an offset of 1e6 and of 1e12 along
every axis, and ×1e-9 with an offset of 1e3.
Each result is mapped back into the solid's own frame and judged there: the same part count as the
untransformed run and a volume IoU against the true solid within 0.01 of the untransformed run's.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import polysim  # noqa: E402
from polysim.geometry.cloud import PointCloud  # noqa: E402
from polysim.evaluation.metrics import volume_iou  # noqa: E402
from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface  # noqa: E402

N = 10_000
SOLIDS = ("l_bracket", "house")


def _scale(s: float) -> np.ndarray:
    return np.diag([s, s, s, 1.0])


def _offset(t: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


TRANSFORMS = {
    "rigid": lambda solid: random_rigid_transform(3, size=solid.diagonal),
    "x0.001": lambda solid: _scale(1e-3),
    "x1000": lambda solid: _scale(1e3),
    "offset 1e6": lambda solid: _offset(1e6),
    "x1e12": lambda solid: _scale(1e12),
    "offset 1e12": lambda solid: _offset(1e12),
    "x1e-9 offset 1e3": lambda solid: _offset(1e3) @ _scale(1e-9),
}


def _moved(cloud: PointCloud, m: np.ndarray) -> PointCloud:
    """The cloud under the similarity ``m`` (normals rotated, kept unit)."""
    rot = m[:3, :3] / np.cbrt(np.linalg.det(m[:3, :3]))
    return PointCloud(cloud.points @ m[:3, :3].T + m[:3, 3], cloud.normals @ rot.T, name=cloud.name)


def _judged(result, solid, m: np.ndarray) -> tuple[int, float]:
    back = np.linalg.inv(m)
    meshes = [mesh.apply_transform(back) for mesh in result.meshes()]
    return len(meshes), volume_iou(meshes, solid)


@pytest.fixture(scope="module", params=SOLIDS)
def reference(request):
    solid = get_solid(request.param)
    cloud = sample_surface(solid, N, noise=0.003, outliers=0.01, random_state=0)
    parts, iou = _judged(polysim.reconstruct(cloud), solid, np.eye(4))
    assert parts == solid.part_count and iou > 0.9  # the untransformed run is itself right
    return solid, cloud, parts, iou


@pytest.mark.slow
@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_same_parts_and_iou_in_the_solids_frame(reference, name):
    solid, cloud, parts, iou = reference
    m = TRANSFORMS[name](solid)
    moved_parts, moved_iou = _judged(polysim.reconstruct(_moved(cloud, m)), solid, m)
    assert moved_parts == parts
    assert abs(moved_iou - iou) <= 0.01, (moved_iou, iou)
