"""Mesh decomposition fidelity: a closed thin part over a wide shallow concavity is split until
its parts hold little empty volume, not only until they are within the distance tolerance."""

from __future__ import annotations

import numpy as np
import trimesh
from shapely.geometry import Polygon

from polysim.evaluation.metrics import mesh_volume_iou
from polysim.io._common import RawMesh
from polysim.io.mesh_solid import mesh_solid
from polysim.stages.mesh_decompose import DecomposeConfig, decompose


def _valley_plate() -> trimesh.Trimesh:
    """A 2 x 2 plate 0.1 thick whose top dips in a shallow arc 0.03 deep (about 1% of the
    diagonal, within the default tolerance): one hull over it is a fifth empty."""
    x = np.linspace(1.0, -1.0, 97)
    top = np.column_stack([x, 0.1 - 0.03 * (1.0 - x**2)])
    outline = np.vstack([[[-1.0, 0.0], [1.0, 0.0]], top])
    return trimesh.creation.extrude_polygon(Polygon(outline), 2.0)


def test_a_thin_closed_part_over_a_shallow_valley_keeps_its_volume():
    mesh = _valley_plate()
    assert mesh.is_watertight
    solid = mesh_solid(RawMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), "valley.stl")
    assert not solid.info["planar"]
    loose = decompose(solid, DecomposeConfig(gap_share=None))
    tight = decompose(solid)
    loose_iou = mesh_volume_iou([h.vertices for h in loose.hulls], solid)
    tight_iou = mesh_volume_iou([h.vertices for h in tight.hulls], solid)
    assert loose_iou < 0.85  # the distance tolerance alone bridges the valley
    assert tight_iou >= 0.93
    assert all(h.gap <= 0.015 * h.volume for h in tight.hulls)


def test_a_mesh_run_does_not_import_the_clouds_clustering_library():
    """sklearn's import costs about a second; only the point-cloud clustering uses it."""
    import os
    import subprocess
    import sys

    code = "import sys, polysim.pipeline, polysim.config; print('sklearn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert out.stdout.strip() == "False"


def test_convex_part_inside_test_with_merged_coplanar_planes_matches_the_winding_number():
    from polysim.checks.fidelity import inside, part_inside

    part = trimesh.creation.box((1.0, 2.0, 0.5))  # 12 triangles on 6 planes
    queries = np.random.default_rng(3).uniform(-1.2, 1.2, (5000, 3))
    queries[:4] = [[0.5, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.25], [0.5 + 1e-9, 0.0, 0.0]]
    expected = inside(part.vertices, part.faces, queries)
    got = part_inside(part, queries)
    assert np.array_equal(got[4:], expected[4:])
    assert got[:3].all() and not got[3]  # on a face: inside; just beyond it: outside
