"""URDF export judged by pybullet (loads and steps) and yourdfpy (one collision per part)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pytest
import trimesh
import yourdfpy
from lxml import etree

from exporters import ExportOptions, union_mass_properties, write_urdf
from polysim.evaluation.shapes import get_solid


def _parts(name="u_channel") -> list[trimesh.Trimesh]:
    return [p.mesh() for p in get_solid(name).parts]


def test_inertial_is_the_union(tmp_path):
    parts = _parts()
    path = write_urdf(parts, tmp_path, "channel", ExportOptions(density=500.0))["urdf"]
    props = union_mass_properties(parts, density=500.0)
    inertial = etree.parse(str(path)).getroot().find("link/inertial")
    assert float(inertial.find("mass").get("value")) == pytest.approx(props.mass, rel=1e-8)
    np.testing.assert_allclose([float(v) for v in inertial.find("origin").get("xyz").split()], props.com, atol=1e-8)
    tensor = inertial.find("inertia")
    got = np.array([[tensor.get(f"i{a}{b}") if f"i{a}{b}" in tensor.attrib else tensor.get(f"i{b}{a}")
                     for b in "xyz"] for a in "xyz"], dtype=float)
    np.testing.assert_allclose(got, props.inertia, rtol=1e-7, atol=1e-12)


def test_pybullet_loads_and_steps(tmp_path):
    parts = _parts()
    path = write_urdf(parts, tmp_path, "channel")["urdf"]
    props = union_mass_properties(parts)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), basePosition=[0, 0, 0.5], physicsClientId=client,
                                 flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        info = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)
        assert info[0] == pytest.approx(props.mass, rel=1e-6)
        np.testing.assert_allclose(sorted(info[2]), props.principal()[0], rtol=1e-5)
        shapes = pybullet.getCollisionShapeData(body, -1, physicsClientId=client)
        assert len(shapes) == len(parts)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=client)
        pybullet.createMultiBody(0, plane, physicsClientId=client)
        for _ in range(480):
            pybullet.stepSimulation(physicsClientId=client)
        pos, _ = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
        assert np.isfinite(pos).all() and -0.01 < pos[2] < 0.5  # fell and rests on the plane
    finally:
        pybullet.disconnect(client)


def test_yourdfpy_sees_one_collision_per_part(tmp_path):
    parts = _parts("table")
    path = write_urdf(parts, tmp_path, "table")["urdf"]
    robot = yourdfpy.URDF.load(str(path), force_collision_mesh=False, build_collision_scene_graph=True,
                               load_collision_meshes=True)
    link = robot.link_map["table"]
    assert len(link.collisions) == len(parts) and len(link.visuals) == 1
    volumes = sorted(g.volume for g in robot.collision_scene.geometry.values())
    np.testing.assert_allclose(volumes, sorted(p.volume for p in parts), rtol=1e-6)


def test_package_uris(tmp_path):
    parts = _parts("l_bracket")
    path = write_urdf(parts, tmp_path, "bracket", ExportOptions(package="my_pkg"))["urdf"]
    names = [m.get("filename") for m in etree.parse(str(path)).getroot().iter("mesh")]
    assert all(n.startswith("package://my_pkg/assets/") for n in names)

    def handler(fname: str) -> str:
        return str(tmp_path / fname.removeprefix("package://my_pkg/"))

    robot = yourdfpy.URDF.load(str(path), force_collision_mesh=False, filename_handler=handler,
                               build_collision_scene_graph=True, load_collision_meshes=True)
    assert len(robot.collision_scene.geometry) == len(parts)


def test_relative_paths_resolve_from_the_urdf_folder(tmp_path):
    path = write_urdf(_parts("l_bracket"), tmp_path / "out", "bracket")["urdf"]
    for mesh in etree.parse(str(path)).getroot().iter("mesh"):
        rel = Path(mesh.get("filename"))
        assert not rel.is_absolute() and (path.parent / rel).is_file()
