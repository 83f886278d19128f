"""Issue 18's asset options, judged by their consumers: units in every format (MuJoCo, glTF, USD),
the size/mass warnings, friction where pybullet and Gazebo read it, package:// resolved by pybullet
and yourdfpy, and one option set for reconstruct and export."""

from __future__ import annotations

import functools
import os
import shutil

import mujoco
import numpy as np
import pybullet
import pytest
import trimesh
import yourdfpy
from lxml import etree

from exporters import ExportOptions, export
from exporters.gltf import read_glb_json
from exporters.units import likely_unit, metres_per_unit, scale_warnings
from polysim.cli import main
from polysim.commands.demo import demo_input
from polysim.errors import PolysimError
from polysim.evaluation.shapes import get_solid


def _parts(name: str = "l_bracket") -> list[trimesh.Trimesh]:
    return [p.mesh() for p in get_solid(name).parts]


def test_units_are_metres_in_every_format(tmp_path):
    parts = [p.copy().apply_scale(100.0) for p in _parts()]  # the bracket drawn in centimetres
    metres = export(_parts(), tmp_path / "m", "bracket", formats="mjcf,gltf,usd")
    cm = export(parts, tmp_path / "cm", "bracket", formats="mjcf,gltf,usd",
                options=ExportOptions(scale=metres_per_unit("cm")))
    a, b = (mujoco.MjModel.from_xml_path(str(w["mjcf"])) for w in (metres, cm))
    np.testing.assert_allclose(b.body_mass, a.body_mass, rtol=1e-6)  # 1000 kg/m³ of the same solid
    np.testing.assert_allclose(b.mesh_vert, a.mesh_vert, atol=1e-6)
    gm, gc = (read_glb_json(w["gltf"].read_bytes()) for w in (metres, cm))
    np.testing.assert_allclose([x["max"] for x in gc["accessors"] if "max" in x],
                               [x["max"] for x in gm["accessors"] if "max" in x], atol=1e-6)
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(cm["usd"]))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    extent = UsdGeom.Mesh(stage.GetPrimAtPath("/bracket/collision/bracket_part00")).GetExtentAttr().Get()
    assert max(extent[1]) == pytest.approx(0.8, rel=1e-6)  # the bracket is 0.8 m long, not 80


def test_size_and_mass_warnings_name_the_likely_unit():
    assert likely_unit(300.0) == "mm" and likely_unit(40.0) == "cm" and likely_unit(0.3) == "m"
    big = scale_warnings(116.6, 1.8e8, 1.0)
    assert len(big) == 2 and all("--units mm" in line for line in big)
    assert scale_warnings(0.3, 5.0, 1.0) == []
    tiny = scale_warnings(0.0003, 1e-5, 1.0)  # a 30 cm object read as kilometres? no: 0.3 mm in metres
    assert len(tiny) == 1 and "under 1 mm" in tiny[0]
    with pytest.raises(PolysimError, match="units"):
        metres_per_unit("furlong")
    with pytest.raises(PolysimError, match="scale"):
        metres_per_unit("m", -1.0)


def test_export_warns_about_implausible_sizes_on_stderr(tmp_path, capsys):
    huge = [p.copy().apply_scale(1000.0) for p in _parts()]
    export(huge, tmp_path, "bracket", formats="mjcf")
    err = capsys.readouterr().err
    assert "polysim: warning: the object is" in err and "--units mm" in err


@pytest.mark.slow
def test_the_mm_scan_warns_and_passes_the_check_with_units_mm(data_dir, tmp_path, capsys):
    scan = data_dir / "two_intersecting_boxes.ply"
    main(["reconstruct", str(scan), "-o", str(tmp_path / "raw"), "--quiet", "--no-preview"])
    out = capsys.readouterr()  # the drops are judged on the object's own time scale, so metres may pass
    assert "--units mm" in out.err and "116.6 m across" in out.err
    raw = mujoco.MjModel.from_xml_path(str(tmp_path / "raw" / "two_intersecting_boxes.xml"))
    assert raw.body_mass.sum() > 1e7  # what a user without --units gets: a 184 000 t object
    assert main(["reconstruct", str(scan), "-o", str(tmp_path / "mm"), "--quiet", "--no-preview",
                 "--units", "mm"]) == 0
    out = capsys.readouterr()
    assert "warning" not in out.err and "check    PASS" in out.out, out
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "mm" / "two_intersecting_boxes.xml"))
    assert 0.05 < model.stat.extent < 1.0 and model.body_mass.sum() < 1000.0
    assert main(["check", str(tmp_path / "mm" / "two_intersecting_boxes.xml"), "--quick"]) == 0


def _pybullet_load(urdf, search_path=None):
    client = pybullet.connect(pybullet.DIRECT)
    try:
        if search_path is not None:
            pybullet.setAdditionalSearchPath(str(search_path), physicsClientId=client)
        body = pybullet.loadURDF(str(urdf), physicsClientId=client)
        dynamics = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)
        shapes = pybullet.getCollisionShapeData(body, -1, physicsClientId=client)
        return dynamics, shapes
    finally:
        pybullet.disconnect(client)


def test_urdf_friction_is_read_by_pybullet_and_written_for_gazebo(tmp_path):
    written = export(_parts(), tmp_path, "bracket", formats="urdf",
                     options=ExportOptions(friction=(0.6, 0.02, 0.003), mass=2.0))
    dynamics, shapes = _pybullet_load(written["urdf"])
    assert dynamics[0] == pytest.approx(2.0)
    assert dynamics[1] == pytest.approx(0.6)  # lateral friction (pybullet's default is 0.5)
    assert (dynamics[6], dynamics[7]) == (pytest.approx(0.003), pytest.approx(0.02))  # rolling, spinning
    assert len(shapes) == 2
    gazebo = etree.parse(str(written["urdf"])).getroot().find("gazebo[@reference='bracket']")
    assert float(gazebo.findtext("mu1")) == float(gazebo.findtext("mu2")) == 0.6


def test_package_paths_resolve_in_pybullet_and_yourdfpy_through_the_search_path(tmp_path):
    workspace = tmp_path / "ws"
    written = export(_parts(), workspace / "my_objects", "bracket", formats="urdf,mjcf",
                     options=ExportOptions(package="my_objects"))
    manifest = etree.parse(str(written["package"])).getroot()
    assert manifest.get("format") == "3" and manifest.findtext("name") == "my_objects"
    second = export(_parts("table"), workspace / "my_objects", "table", formats="urdf",
                    options=ExportOptions(package="my_objects"))  # a second object joins the package
    assert second["package"] == written["package"] and (workspace / "my_objects" / "table.urdf").is_file()
    with pytest.raises(PolysimError, match="package.xml: output exists"):
        export(_parts("table"), workspace / "my_objects", "chair", formats="urdf",
               options=ExportOptions(package="other_package"))
    meshes = [m.get("filename") for m in etree.parse(str(written["urdf"])).getroot().iter("mesh")]
    assert meshes and all(m.startswith("package://my_objects/assets/") for m in meshes)
    # loaded from another folder: pybullet finds the URDF on its search path (as pybullet_data's
    # robots are found) and package://my_objects/ in the URDF's ancestors; yourdfpy, given the
    # package root (its filename handlers drop "package://<name>/"), resolves a copy kept elsewhere
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    urdf = shutil.copy(written["urdf"], elsewhere / "bracket.urdf")
    cwd = os.getcwd()
    os.chdir(elsewhere)
    try:
        _, shapes = _pybullet_load("my_objects/bracket.urdf", search_path=workspace)
        assert len(shapes) == 2
        robot = yourdfpy.URDF.load(str(urdf), build_collision_scene_graph=True, load_collision_meshes=True,
                                   force_collision_mesh=False,
                                   filename_handler=functools.partial(yourdfpy.filename_handler_magic,
                                                                      dir=str(workspace / "my_objects")))
    finally:
        os.chdir(cwd)
    volumes = sorted(g.volume for g in robot.collision_scene.geometry.values())
    np.testing.assert_allclose(volumes, sorted(p.volume for p in _parts()), rtol=1e-6)
    with pytest.raises(PolysimError, match="package"):
        export(_parts(), tmp_path / "bad", "x", formats="urdf", options=ExportOptions(package="My Objects"))
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_reconstruct_takes_the_asset_options_of_export(tmp_path, capsys):
    out = tmp_path / "pkg"
    args = ["reconstruct", str(demo_input()), "-o", str(out), "--quiet", "--no-preview", "--no-check",
            "--formats", "mjcf,urdf,usd", "--name", "bracket", "--mass", "2.5", "--fixed",
            "--friction", "0.6", "0.01", "0.001", "--package", "pkg", "--units", "cm"]
    assert main(args) == 0
    stdout = capsys.readouterr().out
    assert stdout.rstrip().splitlines()[-1] == f"view it: python -m mujoco.viewer --mjcf {out / 'bracket.scene.xml'}"
    model = mujoco.MjModel.from_xml_path(str(out / "bracket.xml"))
    assert model.njnt == 0 and model.body_mass.sum() == pytest.approx(2.5)
    coll = [g for g in range(model.ngeom) if model.geom_group[g] == 3]
    np.testing.assert_allclose(model.geom_friction[coll], [[0.6, 0.01, 0.001]] * len(coll))
    assert (out / "package.xml").is_file() and (out / "bracket.usda").is_file()
    assert "package://pkg/assets/bracket_part00.obj" in (out / "bracket.urdf").read_text()
    assert model.stat.extent < 0.1  # the demo bracket read as centimetres
    # export takes the same flags
    assert main(["export", str(out / "bracket.polytopes.json"), "-o", str(tmp_path / "e"), "--formats", "mjcf",
                 "--mass", "2.5", "--fixed", "--units", "cm", "--name", "bracket"]) == 0
    again = mujoco.MjModel.from_xml_path(str(tmp_path / "e" / "bracket.xml"))
    np.testing.assert_allclose(again.mesh_vert, model.mesh_vert, atol=1e-6)
