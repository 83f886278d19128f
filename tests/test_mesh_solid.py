"""Meshes as solids (issue 16): the winding-number solid of messy meshes, hull budgets that are
never exceeded, flat meshes split along their own faces, curved ones within the tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polysim.errors import PolysimError
from polysim.io._common import RawMesh
from polysim.io.mesh_solid import load_mesh_solid, mesh_solid
from polysim.config import Config
from polysim.evaluation.metrics import mesh_volume_iou
from polysim.pipeline import reconstruct
from polysim.stages.mesh_decompose import MAX_HULL_FACES, DecomposeConfig, decompose


def _soup(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle with its own three vertices (as STL stores them)."""
    v = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].reshape(-1, 3)
    return v, np.arange(len(v)).reshape(-1, 3)


def test_open_duplicated_multibody_mesh_gives_a_sensible_solid():
    """A unit cube as a triangle soup with one face missing, an internal face across it and an
    overlapping second box: the solid is the union of the two boxes, not the sheet."""
    cube = trimesh.creation.box((1, 1, 1))
    v, f = _soup(cube)
    f = f[2:]  # open: one square face removed
    inner = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0]])  # an internal face
    other = trimesh.creation.box((1, 1, 1), transform=trimesh.transformations.translation_matrix([0.5, 0.5, 0.5]))
    ov, of = _soup(other)
    vertices = np.vstack([v, inner, ov])
    faces = np.vstack([f, [[len(v), len(v) + 1, len(v) + 2]], of + len(v) + 3])
    solid = mesh_solid(RawMesh(vertices, faces), "messy.stl")
    union = 2.0 - 0.125
    assert abs(solid.volume - union) < 0.08 * union
    assert solid.contains(np.array([[0.0, 0.0, 0.25], [0.75, 0.75, 0.75]])).all()
    assert not solid.contains(np.array([[2.0, 2.0, 2.0], [-0.4, 0.9, 0.9]])).any()


def test_a_mesh_wound_inward_is_the_same_solid(tmp_path):
    """Every face flipped (winding number -1 inside, as some visual meshes are): the same solid and
    the same reconstruction as the outward-wound mesh, not an empty one."""
    mesh = trimesh.creation.box((1.0, 0.6, 0.4))
    flipped = RawMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)[:, ::-1])
    outward = mesh_solid(RawMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), "box.stl")
    inward = mesh_solid(flipped, "box.stl")
    assert abs(inward.volume - 0.24) < 0.05 * 0.24
    assert np.array_equal(inward.inside, outward.inside)
    path = tmp_path / "inward.stl"
    trimesh.Trimesh(flipped.vertices, flipped.faces, process=False).export(path)
    rec = reconstruct(path)
    assert len(rec.polytopes) == 1
    assert mesh_volume_iou([p.vertices for p in rec.polytopes], outward) > 0.95


def test_a_mesh_enclosing_nothing_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "sheet.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    with pytest.raises(PolysimError, match="sheet.obj") as err:
        reconstruct(path)
    assert "\n" not in str(err.value)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(vertices=st.sampled_from([8, 12, 20, 64]), parts=st.sampled_from([1, 2, 3, None]),
       shape=st.sampled_from(["sphere", "capsule", "torus"]))
def test_hull_budgets_are_never_exceeded(vertices, parts, shape):
    mesh = {"sphere": lambda: trimesh.creation.icosphere(3),
            "capsule": lambda: trimesh.creation.capsule(1.0, 0.5),
            "torus": lambda: trimesh.creation.torus(1.0, 0.3)}[shape]()
    solid = mesh_solid(RawMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), shape)
    result = decompose(solid, DecomposeConfig(tolerance=0.03, max_hull_vertices=vertices, max_parts=parts))
    assert parts is None or len(result.hulls) <= parts
    for hull in result.hulls:
        assert len(hull.vertices) <= vertices
        assert len(hull.faces) <= MAX_HULL_FACES
        assert len(hull.planes) <= 255  # polygon faces, the default max_hull_faces
        assert np.all(hull.vertices @ hull.planes[:, :3].T - hull.planes[:, 3] <= 1e-9 * solid.diagonal)
    if parts == 1 and shape == "torus":  # one part cannot follow a torus: the budget bound, and says so
        assert "max_parts" in result.info["bound"]


def test_tray_stays_five_boxes(data_dir):
    rec = reconstruct(data_dir / "tray_textured.obj")
    solid = load_mesh_solid(data_dir / "tray_textured.obj")
    assert len(rec.polytopes) == 5
    assert mesh_volume_iou([p.vertices for p in rec.polytopes], solid) >= 0.98


def test_curved_icosphere_reaches_iou_0_9_and_passes_the_quick_check(tmp_path):
    from polysim.checks import quick_check

    path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(3).export(path)
    rec = reconstruct(path)
    solid = load_mesh_solid(path)
    assert mesh_volume_iou([p.vertices for p in rec.polytopes], solid) >= 0.9
    assert all(len(p.vertices) <= 64 for p in rec.polytopes)
    report = quick_check(rec.meshes())
    assert all(not p.failures for p in report.parts), [p.failures for p in report.parts]


@pytest.mark.slow
def test_curved_robot_link_reaches_iou_0_9():
    import pybullet_data
    from pathlib import Path

    path = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "meshes" / "link_3.stl"
    rec = reconstruct(path)
    solid = load_mesh_solid(path)
    assert mesh_volume_iou([p.vertices for p in rec.polytopes], solid) >= 0.9


def test_same_mesh_gives_the_same_bytes(data_dir):
    config = Config(mesh=DecomposeConfig(tolerance=0.04))
    first = reconstruct(data_dir / "cubes.off", config).to_json()
    assert first == reconstruct(data_dir / "cubes.off", config).to_json()
    assert len(reconstruct(data_dir / "cubes.off", config).polytopes) == 2


def test_fidelity_answers_to_the_solids_boundary_not_to_faces_inside_it(tmp_path):
    """A visual mesh with an internal wall (a disc across a sphere): the wall's samples lie inside
    the parts, so they are not input the parts' surface must reach."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    ring = np.column_stack([0.8 * np.cos(np.linspace(0, 2 * np.pi, 13)[:-1]),
                            0.8 * np.sin(np.linspace(0, 2 * np.pi, 13)[:-1]), np.zeros(12)])
    disc = np.vstack([[0.0, 0.0, 0.0], ring])
    fan = np.array([[0, 1 + i, 1 + (i + 1) % 12] for i in range(12)]) + len(sphere.vertices)
    path = tmp_path / "walled.ply"
    trimesh.Trimesh(np.vstack([sphere.vertices, disc]), np.vstack([sphere.faces, fan]), process=False).export(path)
    rec = reconstruct(path)
    radii = np.linalg.norm(rec.cloud.points, axis=1)
    assert radii.min() > 0.95  # the disc's samples (radius <= 0.8) are not the input
    assert rec.fidelity.passed, rec.fidelity.failures


@pytest.mark.slow
def test_a_solid_does_not_depend_on_what_the_process_read_before():
    """libigl's winding numbers vary in their last bits from call to call; the faces inside
    lego_vhacd's solid (both sides read 1) took their outward side from that noise, so a batch
    worker's output depended on the items it had run before."""
    import dataclasses

    import pybullet_data

    from polysim.io.mesh_solid import load_mesh_solid

    data = Path(pybullet_data.getDataPath())

    def arrays(solid):
        return {f.name: getattr(solid, f.name) for f in dataclasses.fields(solid)
                if isinstance(getattr(solid, f.name), np.ndarray)}

    first = arrays(load_mesh_solid(data / "lego" / "lego_vhacd.obj"))
    load_mesh_solid(data / "objects" / "mug_col.obj")
    again = arrays(load_mesh_solid(data / "lego" / "lego_vhacd.obj"))
    for name, value in first.items():
        assert np.array_equal(value, again[name]), name
