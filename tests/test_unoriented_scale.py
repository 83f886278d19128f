"""Issue 17's scaling bar without normals: a 1M-point cloud against its own 30k subsample."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.evaluation.metrics import volume_iou
from polysim.evaluation.shapes import get_solid, sample_surface
from polysim.geometry.cloud import PointCloud
from polysim.pipeline import reconstruct


@pytest.mark.slow
@pytest.mark.parametrize("name", ["l_bracket", "table"])
def test_million_points_without_normals_give_the_subsample_count(name):
    """Voxel-downsampled to 100k points with normals estimated there: the true count at both sizes.
    The table's thin top rims still cost IoU (see CHANGELOG), so its bound is looser than the bar."""
    solid = get_solid(name)
    big = sample_surface(solid, 1_000_000, 0.003, 0.01, random_state=7)
    pick = np.sort(np.random.default_rng(1).choice(len(big.points), 30_000, replace=False))
    results = []
    for points in (big.points[pick], big.points):
        rec = reconstruct(PointCloud(points, None, name=name), seed=0)
        results.append((len(rec.polytopes), volume_iou(rec.meshes(), list(solid.parts))))
    (small_parts, small_iou), (big_parts, big_iou) = results
    assert small_parts == big_parts == solid.part_count
    assert min(small_iou, big_iou) >= 0.9 and abs(small_iou - big_iou) <= 0.03
