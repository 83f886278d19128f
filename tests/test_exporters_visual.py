"""The visual apart from the collision parts: a cloud gets the union of the parts as one mesh (no
faces shared between overlapping parts, so nothing z-fights), a mesh keeps its own objects,
materials and textures (OBJ+MTL, glTF), and ``--visual`` overrides both."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pybullet
import pybullet_data
import pytest
import trimesh
from lxml import etree

from exporters import ExportOptions, export
from polysim.cli import main
from polysim.evaluation.shapes import get_solid

TRAY = Path(pybullet_data.getDataPath()) / "tray" / "tray_textured.obj"  # 5 objects, MTL and JPEG texture
TRAY_OBJECTS = ["edge_4_Cube.001", "edge_1_Cube.003", "edge_2_Cube", "base_Cube.004", "edge_3_Cube.002"]


def _cubes() -> list[trimesh.Trimesh]:
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b = a.copy()
    b.apply_translation((0.5, 0.0, 0.0))
    return [a, b]


def _visual_geoms(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_group[g] == 2]


def test_cloud_parts_get_their_union_as_one_visual_mesh(tmp_path):
    written = export(_cubes(), tmp_path, "cubes", formats="mjcf,urdf")
    model = mujoco.MjModel.from_xml_path(str(written["mjcf"]))
    assert len(_visual_geoms(model)) == 1
    visual = trimesh.load(tmp_path / "assets" / "cubes_visual.obj", force="mesh")
    assert visual.is_watertight
    assert visual.volume == pytest.approx(1.5) and visual.area == pytest.approx(8.0)  # parts: 2 and 12
    # no face of the visual lies inside a part: every face centroid is on the union's boundary
    centroids = visual.triangles_center
    inside = [trimesh.proximity.signed_distance(p, centroids) for p in _cubes()]
    assert np.max(np.min(np.abs(inside), axis=0)) < 1e-9
    urdf = etree.parse(str(written["urdf"])).getroot()
    assert [m.get("filename") for m in urdf.iterfind("link/visual/geometry/mesh")] == ["assets/cubes_visual.obj"]


@pytest.mark.skipif(not TRAY.is_file(), reason="pybullet_data has no textured tray")
def test_a_mesh_keeps_its_objects_materials_and_texture(tmp_path):
    parts = [p.mesh() for p in get_solid("l_bracket").parts]
    written = export(parts, tmp_path, "tray", formats="mjcf,urdf", options=ExportOptions(visual=TRAY))
    model = mujoco.MjModel.from_xml_path(str(written["mjcf_scene"]))
    visual = _visual_geoms(model)
    assert [model.geom(g).name for g in visual] == [f"scene/tray/{n}" for n in TRAY_OBJECTS]
    assert model.ntex == 2  # the floor's checker and the tray's own texture, shared by its 5 objects
    assert all(model.mat_texid[model.geom_matid[g]][mujoco.mjtTextureRole.mjTEXROLE_RGB] >= 0 for g in visual)
    assert all(model.mesh_texcoordnum[model.geom_dataid[g]] > 0 for g in visual)  # texture coordinates kept
    assert [f.name for f in (tmp_path / "assets").glob("*.png")] == ["tray_tex00.png"]
    mtl = (tmp_path / "assets" / "tray_visual03.mtl").read_text()
    assert "map_Kd tray_tex00.png" in mtl
    urdf = etree.parse(str(written["urdf"])).getroot()
    textures = [t.get("filename") for t in urdf.iterfind("link/visual/material/texture")]
    assert textures == ["assets/tray_tex00.png"] * 5
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(written["urdf"]), physicsClientId=client)
        assert len(pybullet.getVisualShapeData(body, physicsClientId=client)) == 5
    finally:
        pybullet.disconnect(client)


def test_gltf_materials_are_kept(tmp_path):
    red, blue = (trimesh.creation.box(extents=(1, 1, 1)), trimesh.creation.box(extents=(0.5, 0.5, 2)))
    for mesh, colour in ((red, [255, 0, 0, 255]), (blue, [0, 0, 255, 255])):
        mesh.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(baseColorFactor=colour))
    scene = trimesh.Scene()
    scene.add_geometry(red, node_name="red_box")
    scene.add_geometry(blue, node_name="blue_post")
    scene.export(tmp_path / "look.glb")
    written = export(_cubes(), tmp_path / "out", "thing", formats="mjcf",
                     options=ExportOptions(visual=tmp_path / "look.glb"))
    model = mujoco.MjModel.from_xml_path(str(written["mjcf"]))
    colours = {model.geom(g).name: tuple(model.mat_rgba[model.geom_matid[g]]) for g in _visual_geoms(model)}
    assert colours == {"thing/red_box": (1, 0, 0, 1), "thing/blue_post": (0, 0, 1, 1)}


def test_visual_flag_overrides_the_union(tmp_path, capsys):
    parts = tmp_path / "parts.obj"
    trimesh.util.concatenate(_cubes()).export(parts)
    look = tmp_path / "look.stl"
    trimesh.creation.icosphere(radius=0.7).export(look)
    assert main(["export", str(parts), "-o", str(tmp_path / "out"), "--visual", str(look), "--formats", "mjcf"]) == 0
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "out" / "parts.xml"))
    (g,) = _visual_geoms(model)
    assert model.mesh_facenum[model.geom_dataid[g]] == len(trimesh.creation.icosphere(radius=0.7).faces)
    assert main(["export", str(parts), "-o", str(tmp_path / "bad"), "--visual", str(tmp_path / "nope.obj")]) == 2
    assert "nope.obj" in capsys.readouterr().err and not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_reconstructing_a_mesh_keeps_its_own_look(data_dir, tmp_path):
    out = tmp_path / "out"
    assert main(["reconstruct", str(data_dir / "tray_textured.obj"), "-o", str(out), "--formats", "mjcf",
                 "--no-preview", "--no-check", "--quiet"]) == 0
    model = mujoco.MjModel.from_xml_path(str(out / "tray_textured.xml"))
    names = [model.geom(g).name for g in _visual_geoms(model)]
    assert names == [f"tray_textured/{n}" for n in TRAY_OBJECTS]  # the objects' own names, not _partNN
    pieces = [trimesh.load(out / "assets" / f"tray_textured_visual{i:02d}.obj", force="mesh") for i in range(5)]
    source = trimesh.load(data_dir / "tray_textured.obj", force="mesh")
    np.testing.assert_allclose(trimesh.util.concatenate(pieces).bounds, source.bounds, atol=1e-6)
