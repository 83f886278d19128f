"""polysim robot: new collision geometry for every link of a URDF or MJCF, everything else kept."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pybullet_data
import pytest
import trimesh

from polysim.cli import main
from polysim.errors import PolysimError
from polysim.robot import RobotOptions, convert_robot
from polysim.robot.links import LinkBudget, LinkDecomposer, MeshKey
from polysim.robot.model import resolve_mesh
from polysim.robot.verify import counts, fk_difference, start_contacts

DATA = Path(pybullet_data.getDataPath())
#: Affordable per-link budget for tests: a short polytope search.
BUDGET = LinkBudget(time_limit=1.0)

TWO_LINKS = """<?xml version="1.0"?>
<robot name="pair">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="base">
    <inertial><mass value="1.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><mesh filename="package://parts/box.obj" scale="{scale}"/></geometry>
      <material name="grey"/></visual>
    <collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
  </link>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="arm"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="5" velocity="2"/></joint>
  <link name="arm">
    <inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><mesh filename="package://parts/box.obj" scale="{scale}"/></geometry></visual>
  </link>
</robot>
"""


def _two_link_robot(tmp_path: Path, scale: str = "1 1 1") -> tuple[Path, Path]:
    """A two-link URDF whose links share one box mesh found through package://parts (in ``pkgs/``)."""
    pkgs = tmp_path / "pkgs" / "parts"
    pkgs.mkdir(parents=True)
    trimesh.creation.box((0.1, 0.06, 0.04)).export(pkgs / "box.obj")
    model = tmp_path / "model" / "pair.urdf"
    model.parent.mkdir()
    model.write_text(TWO_LINKS.format(scale=scale))
    return model, tmp_path / "pkgs"


def test_package_urls_resolve_through_package_paths_and_say_what_was_searched(tmp_path):
    model, pkgs = _two_link_robot(tmp_path)
    assert resolve_mesh("package://parts/box.obj", model.parent, [pkgs]) == (pkgs / "parts" / "box.obj").resolve()
    assert resolve_mesh("package://parts/box.obj", model.parent, [pkgs / "parts"]) == \
        (pkgs / "parts" / "box.obj").resolve()
    with pytest.raises(PolysimError, match="package 'parts' not found.*--package-path"):
        resolve_mesh("package://parts/box.obj", model.parent, [])


def test_a_shared_mesh_is_decomposed_once_and_its_scale_honoured(tmp_path):
    model, pkgs = _two_link_robot(tmp_path, scale="2 1 0.5")
    result = convert_robot(model, tmp_path / "out", RobotOptions(package_paths=(pkgs,), budget=BUDGET, quiet=True))
    assert result.meshes == 1
    assert [r.link for r in result.rows] == ["base", "arm"]
    assert result.rows[1].shared and result.rows[1].seconds == 0
    assert all(r.parts >= 1 and r.passed for r in result.rows)
    parts = sorted((tmp_path / "out" / "meshes").glob("*.obj"))
    assert parts and all(p.name.startswith("box_s2_1_0p5_part") for p in parts)
    extent = np.ptp(np.vstack([trimesh.load(p, process=False).vertices for p in parts]), axis=0)
    np.testing.assert_allclose(extent, [0.2, 0.06, 0.02], rtol=0.05)  # the box scaled by 2, 1, 0.5
    text = result.model.read_text()
    assert '<box size' not in text and 'name="grey"' in text and 'effort="5"' in text and '<mass value="1.5"/>' in text
    assert counts(result.model)["pybullet_joints"] == 1
    assert fk_difference(model, result.model, package_paths=(pkgs,)) < 1e-9


def test_cli_robot_refuses_existing_outputs_and_unknown_models(tmp_path, capsys):
    model, pkgs = _two_link_robot(tmp_path)
    args = ["robot", str(model), "-o", str(tmp_path / "out"), "--package-path", str(pkgs), "--time-limit", "1",
            "--quiet"]
    assert main(args) == 0
    assert "| base | box | " in capsys.readouterr().out
    assert main(args) == 2
    assert "output exists" in capsys.readouterr().err
    bad = tmp_path / "robot.sdf"
    bad.write_text("<sdf/>")
    assert main(["robot", str(bad), "-o", str(tmp_path / "o2")]) == 2
    assert "not a robot model" in capsys.readouterr().err


def _check_urdf(source: Path, out: Path, package_paths=()) -> None:
    result = convert_robot(source, out, RobotOptions(package_paths=package_paths, budget=BUDGET, quiet=True))
    before, after = counts_of_source(source), counts(result.model)
    assert after["yourdfpy_links"] == before["yourdfpy_links"] and after["yourdfpy_joints"] == before["yourdfpy_joints"]
    assert after["pybullet_joints"] == before["pybullet_joints"]
    movable = sum(j.type != "fixed" for j in _joints(result.model))
    assert after["mujoco_joints"] == movable
    assert fk_difference(source, result.model) < 1e-9
    assert len(result.rows) == before["yourdfpy_links"]
    assert "| link | meshes | parts | fidelity mean %" in result.table.read_text()
    decomposed = [r for r in result.rows if r.meshes]
    assert decomposed and all(r.parts >= 1 or "collision kept" in r.note for r in decomposed)
    # Every overlap in the starting pose is in the report, neighbours or not.
    assert result.contacts == start_contacts(result.model)
    summary = result.table.read_text()
    assert all(f"start overlap {c.body1} / {c.body2}" in summary for c in result.contacts)


def counts_of_source(source: Path) -> dict:
    import yourdfpy

    from polysim.robot.verify import _pybullet

    robot = yourdfpy.URDF.load(str(source), load_meshes=False, build_collision_scene_graph=False,
                               load_collision_meshes=False)
    with _pybullet() as pb:
        pb.setAdditionalSearchPath(str(source.parent))
        joints = pb.getNumJoints(pb.loadURDF(str(source), useFixedBase=True))
    return {"yourdfpy_links": len(robot.link_map), "yourdfpy_joints": len(robot.joint_map), "pybullet_joints": joints}


def _joints(path: Path):
    import yourdfpy

    return yourdfpy.URDF.load(str(path), load_meshes=False).robot.joints


@pytest.mark.slow
@pytest.mark.parametrize("model", ["kuka_iiwa/model.urdf", "franka_panda/panda.urdf", "xarm/xarm6_robot.urdf"])
def test_pybullet_robots_convert_load_in_three_clients_and_keep_their_kinematics(model, tmp_path):
    _check_urdf(DATA / model, tmp_path / "out")


@pytest.mark.slow
def test_mjcf_written_by_mujoco_converts_with_everything_else_kept(tmp_path):
    urdf = (DATA / "kuka_iiwa" / "model.urdf").read_text()
    head = urdf[urdf.index("<robot"):urdf.index(">", urdf.index("<robot")) + 1]
    urdf = urdf.replace(head, f'<robot name="iiwa"><mujoco><compiler meshdir="{DATA / "kuka_iiwa"}/" '
                        'discardvisual="false" fusestatic="false"/></mujoco>')
    mujoco.MjModel.from_xml_string(urdf)
    source = tmp_path / "src" / "iiwa.xml"
    source.parent.mkdir()
    mujoco.mj_saveLastXML(str(source), mujoco.MjModel.from_xml_string(urdf))
    spec = mujoco.MjSpec.from_file(str(source))  # give it a site, an actuator and an exclusion to keep
    spec.body("lbr_iiwa_link_7").add_site(name="tool", pos=[0, 0, 0.1])
    spec.add_actuator(name="motor1", target="lbr_iiwa_joint_1", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    spec.add_exclude(bodyname1="lbr_iiwa_link_2", bodyname2="lbr_iiwa_link_4")
    spec.compile()
    source.write_text(spec.to_xml())
    result = convert_robot(source, tmp_path / "out", RobotOptions(budget=BUDGET, quiet=True))
    a, b = mujoco.MjModel.from_xml_path(str(source)), mujoco.MjModel.from_xml_path(str(result.model))
    assert (b.nbody, b.njnt, b.nu, b.nsite) == (a.nbody, a.njnt, a.nu, a.nsite)
    assert b.nexclude >= a.nexclude
    assert fk_difference(source, result.model) < 1e-9
    assert not [c for c in start_contacts(result.model) if not c.filtered and c.adjacent]
    visual = (b.geom_contype == 0) & (b.geom_conaffinity == 0)
    assert visual.sum() == ((a.geom_contype == 0) & (a.geom_conaffinity == 0)).sum()  # visuals kept
    data = mujoco.MjData(b)
    mujoco.mj_forward(b, data)
    box = lambda g: (data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ b.geom_aabb[g, :3],
                     np.abs(data.geom_xmat[g].reshape(3, 3)) @ b.geom_aabb[g, 3:])
    for body in range(1, b.nbody):  # the parts sit inside the box of the body's visual mesh
        mine = np.flatnonzero((b.geom_bodyid == body) & ~visual)
        seen = np.flatnonzero((b.geom_bodyid == body) & visual)
        assert len(mine) >= 1
        (vc, vh), = [box(g) for g in seen]
        for g in mine:  # (each box is a world AABB of a rotated one, so only centres are compared)
            centre, _ = box(g)
            assert np.all(np.abs(centre - vc) <= vh * 1.1 + 1e-3)


@pytest.mark.slow
def test_robot_takes_the_decomposition_tolerance_and_budgets(tmp_path, capsys):
    model, pkgs = _two_link_robot(tmp_path)
    trimesh.creation.icosphere(subdivisions=3, radius=0.05).export(pkgs / "parts" / "box.obj")  # curved: decomposed
    out = tmp_path / "out"
    assert main(["robot", str(model), "-o", str(out), "--package-path", str(pkgs), "--quiet",
                 "--tolerance", "0.05", "--max-hull-vertices", "10", "--max-parts", "2"]) == 0
    parts = [trimesh.load(p, process=False) for p in sorted((out / "meshes").glob("*_part*.obj"))]
    assert 1 <= len(parts) <= 2 and all(len(p.vertices) <= 10 for p in parts)
    budget = dict(json.loads((out / "pair.links.json").read_text())["budget"]["mesh"])
    assert budget == {"tolerance": 0.05, "max_hull_vertices": 10, "max_parts": 2}
    assert main(["robot", str(model), "-o", str(tmp_path / "bad"), "--max-hull-vertices", "3"]) == 2
    assert "max_hull_vertices" in capsys.readouterr().err and not (tmp_path / "bad").exists()
