"""The per-link table says why a link fails the fidelity check: which measure, its value and where
the far points lie."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from polysim.checks.fidelity import measure
from polysim.evaluation.shapes import sample_triangles
from polysim.geometry.cloud import PointCloud
from polysim.robot.links import MeshKey, MeshParts
from polysim.robot.model import LinkRow
from polysim.robot.reasons import explain


def _cloud(mesh: trimesh.Trimesh, count: int = 6000) -> PointCloud:
    points, face = sample_triangles(np.asarray(mesh.vertices), np.asarray(mesh.faces), count, np.random.default_rng(0))
    return PointCloud(points, np.asarray(mesh.face_normals)[face], name="bar")


def test_a_hair_gap_between_parts_is_named_as_faces_inside_the_object():
    bar = trimesh.creation.box(bounds=[[0, 0, 0], [3, 1, 1]])
    parts = [trimesh.creation.box(bounds=[[0, 0, 0], [1.5, 1, 1]]),
             trimesh.creation.box(bounds=[[1.502, 0, 0], [3, 1, 1]])]
    cloud = _cloud(bar)
    fidelity = measure(parts, cloud)
    assert fidelity.parts_to_input.p95 > 0.03  # the two faces at x = 1.5 count as surface
    [why] = explain(parts, cloud.points, fidelity)
    assert why.startswith("parts->input p95") and "100% of the far surface is faces between neighbouring parts" in why


def test_a_missing_feature_is_named_as_input_points_outside_every_part():
    ell = trimesh.util.concatenate([trimesh.creation.box(bounds=[[0, 0, 0], [3, 1, 1]]),
                                    trimesh.creation.box(bounds=[[0, 0, 1], [1, 1, 3]])])
    parts = [trimesh.creation.box(bounds=[[0, 0, 0], [3, 1, 1]])]
    cloud = _cloud(ell)
    fidelity = measure(parts, cloud)
    reasons = explain(parts, cloud.points, fidelity)
    assert reasons and reasons[0].startswith("input->parts mean")
    assert "100% lie outside every part (features left out)" in reasons[0]
    coverage = [r for r in reasons if r.startswith("coverage")]
    assert coverage and "100% lie outside every part" in coverage[0]


def test_the_table_note_gives_every_reason():
    mesh = MeshParts(MeshKey(Path("x.obj")), "x", [trimesh.creation.box()], 1.0,
                     {"mean": 0.001, "p95": 0.05, "passed": False, "failures": ["a: long", "b: long"],
                      "reasons": ["first why", "second why"]})
    row = LinkRow("link")
    row.add(mesh, reused=False)
    assert row.passed is False and row.note == "first why; second why" and row.failures == ["a: long", "b: long"]
