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
