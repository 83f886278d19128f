"""MJCF export judged by MuJoCo itself: compiles, steps 1 s cleanly, mass/inertia of the union."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh
from lxml import etree

from exporters import ExportOptions, union_mass_properties, write_mjcf
from polysim.evaluation.shapes import get_solid


def _cubes() -> list[trimesh.Trimesh]:
    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    b = a.copy()
    b.apply_translation((0.5, 0.0, 0.0))
    return [a, b]


def _solid_parts(name: str) -> list[trimesh.Trimesh]:
    return [p.mesh() for p in get_solid(name).parts]


def _load(path) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(path))
    return model, mujoco.MjData(model)


def test_mass_of_overlapping_cubes_is_the_union(tmp_path):
    paths = write_mjcf(_cubes(), tmp_path, "cubes", ExportOptions(density=2.0))
    model, _ = _load(paths["mjcf"])
    body = model.body("cubes").id
    assert model.body_mass[body] == pytest.approx(1.5 * 2.0, rel=1e-6)  # not 2 x 2
    np.testing.assert_allclose(model.body_ipos[body], [0.25, 0.0, 0.0], atol=1e-7)
    # box 1.5 x 1 x 1 of mass 3: principal moments m(b²+c²)/12
    expected = sorted([3 * (1 + 1) / 12, 3 * (1.5**2 + 1) / 12, 3 * (1.5**2 + 1) / 12])
    np.testing.assert_allclose(sorted(model.body_inertia[body]), expected, rtol=1e-6)


@pytest.mark.parametrize("solid", ["l_bracket", "table"])
def test_scene_compiles_and_steps_one_second_cleanly(tmp_path, solid):
    parts = _solid_parts(solid)
    paths = write_mjcf(parts, tmp_path, solid, ExportOptions(density=800.0))
    model, data = _load(paths["mjcf_scene"])
    props = union_mass_properties(parts, density=800.0)
    body = model.body(f"scene/{solid}").id
    assert model.body_mass[body] == pytest.approx(props.mass, rel=1e-6)
    np.testing.assert_allclose(sorted(model.body_inertia[body]), props.principal()[0], rtol=1e-5)
    mujoco.mj_step(model, data, int(round(1.0 / model.opt.timestep)))
    assert np.isfinite(data.qpos).all()
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    lowest = min(data.geom_xpos[g][2] for g in range(model.ngeom) if model.geom_group[g] == 3)
    assert lowest > -0.05 * get_solid(solid).diagonal  # it landed on the floor, not through it


def test_menagerie_layout_and_options(tmp_path):
    parts = _solid_parts("u_channel")
    options = ExportOptions(friction=(0.7, 0.01, 0.001), condim=4, margin=0.002, max_hull_vertices=6)
    paths = write_mjcf(parts, tmp_path, "channel", options)
    root = etree.parse(str(paths["mjcf"])).getroot()
    assert root.find("compiler").get("meshdir") is None  # paths relative to the object file
    visual = root.find(".//default[@class='channel/visual']/geom")
    assert (visual.get("group"), visual.get("contype"), visual.get("conaffinity")) == ("2", "0", "0")
    assert root.find(".//default[@class='channel/collision']/geom").get("group") == "3"
    files = [m.get("file") for m in root.iter("mesh") if "_part" in m.get("name")]
    assert len(files) == len(set(files)) == len(parts)  # one asset per part, never shared
    assert all((tmp_path / f).is_file() for f in files)
    assert root.find(".//joint[@type='free']") is not None

    model, _ = _load(paths["mjcf_scene"])
    coll = [g for g in range(model.ngeom) if model.geom_group[g] == 3]
    assert len(coll) == len(parts)
    assert len({model.geom_dataid[g] for g in coll}) == len(parts)
    np.testing.assert_allclose(model.geom_friction[coll], [[0.7, 0.01, 0.001]] * len(coll))
    assert set(model.geom_condim[coll]) == {4}
    np.testing.assert_allclose(model.geom_margin[coll], 0.002)
    assert all(model.mesh_graph[model.mesh_graphadr[m]] <= 6 for m in range(model.nmesh))
    visual_geoms = [g for g in range(model.ngeom) if model.geom_group[g] == 2]
    assert all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 for g in visual_geoms)


def test_total_mass_option_fixed_body_and_stl(tmp_path):
    paths = write_mjcf(_cubes(), tmp_path, "cubes",
                       ExportOptions(mass=2.5, freejoint=False, mesh_format="stl"))
    model, data = _load(paths["mjcf_scene"])
    assert model.body_mass[model.body("scene/cubes").id] == pytest.approx(2.5)
    assert model.njnt == 0
    assert sorted(p.name for p in (tmp_path / "assets").iterdir() if "_part" in p.name) == [
        "cubes_part00.stl", "cubes_part01.stl"]
    mujoco.mj_step(model, data, 10)
    np.testing.assert_allclose(data.xpos[model.body("scene/cubes").id], 0.0)  # welded: does not fall


def test_free_body_starts_above_the_floor(tmp_path):
    parts = _solid_parts("house")
    paths = write_mjcf(parts, tmp_path, "house", ExportOptions(drop_height=0.1))
    model, data = _load(paths["mjcf_scene"])
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    low = min(v[2] for p in parts for v in p.vertices) + data.xpos[model.body("scene/house").id][2]
    assert low == pytest.approx(0.1 * get_solid("house").diagonal, rel=1e-6)


def test_object_file_keeps_its_body_at_its_own_origin(tmp_path):
    paths = write_mjcf(_solid_parts("house"), tmp_path, "house")
    model, data = _load(paths["mjcf"])
    np.testing.assert_allclose(model.body_pos[model.body("house").id], 0.0)
    np.testing.assert_allclose(model.qpos0, [0, 0, 0, 1, 0, 0, 0])  # the scene places it, not the object


def _composed_scene(folder, includes, placements) -> str:
    """A scene in its own folder including objects from elsewhere, placed by a keyframe."""
    qpos = " ".join(f"{x:g} {y:g} {z:g} 1 0 0 0" for x, y, z in placements)
    return (f"<mujoco>{''.join(f'<include file={str(i)!r}/>' for i in includes)}"
            "<worldbody><geom name='floor' type='plane' size='0 0 0.1'/></worldbody>"
            f"<keyframe><key name='apart' qpos='{qpos}'/></keyframe></mujoco>")


def test_several_objects_in_one_folder_included_from_another_compile_and_simulate(tmp_path):
    objects = tmp_path / "objects"
    names = ["scene", "table", "l_bracket"]  # an input named "scene" too
    for name in names:  # any number of objects per output folder: none refuses the next
        write_mjcf(_solid_parts(name if name != "scene" else "house"), objects, name)
    assert (objects / "scene.xml").is_file() and (objects / "scene.scene.xml").is_file()
    assert b"<include" not in (objects / "scene.xml").read_bytes()  # the object never includes itself
    scenes = tmp_path / "elsewhere" / "scenes"
    scenes.mkdir(parents=True)
    scene = scenes / "all.xml"
    scene.write_text(_composed_scene(scenes, [f"../../objects/{n}.xml" for n in names],
                                     [(3.0 * i, 0.0, 1.0) for i in range(len(names))]))
    model = mujoco.MjModel.from_xml_path(str(scene))
    data = mujoco.MjData(model)
    assert {model.body(b).name for b in range(1, model.nbody)} == set(names)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_step(model, data, int(round(2.0 / model.opt.timestep)))
    assert np.isfinite(data.qpos).all() and [w.number for w in data.warning] == [0] * len(data.warning)
    for name in names:  # each fell and rests on the floor, none through it
        body = model.body(name).id
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body and model.geom_group[g] == 3]
        low = min((data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ v)[2] for g in geoms
                  for v in model.mesh_vert[model.mesh_vertadr[model.geom_dataid[g]]:][:model.mesh_vertnum[model.geom_dataid[g]]])
        assert -0.02 < low < 0.05, (name, low)
        assert abs(data.qvel[model.jnt_dofadr[model.body_jntadr[body]]:][:3]).max() < 0.05


def test_attached_to_a_menagerie_style_robot_scene_with_mjspec(tmp_path):
    robot_dir = tmp_path / "robot"
    (robot_dir / "assets").mkdir(parents=True)  # Menagerie layout: meshdir="assets" in the robot file
    trimesh.creation.box(extents=(0.2, 0.2, 0.4)).export(robot_dir / "assets" / "base.obj")
    (robot_dir / "robot.xml").write_text(
        "<mujoco model='robot'><compiler meshdir='assets'/><asset><mesh name='base' file='base.obj'/></asset>"
        "<worldbody><body name='base' pos='0 0 0.2'><geom type='mesh' mesh='base'/></body></worldbody></mujoco>")
    (robot_dir / "scene.xml").write_text(
        "<mujoco model='robot scene'><include file='robot.xml'/>"
        "<worldbody><geom name='floor' type='plane' size='0 0 0.1'/></worldbody></mujoco>")
    paths = write_mjcf(_solid_parts("l_bracket"), tmp_path / "objects", "bracket")
    robot = mujoco.MjSpec.from_file(str(robot_dir / "scene.xml"))
    for i in range(2):  # the same object twice, told apart by the prefix
        frame = robot.worldbody.add_frame(pos=[0.5 + 1.5 * i, 0.0, 0.3])
        robot.attach(mujoco.MjSpec.from_file(str(paths["mjcf"])), frame=frame, prefix=f"b{i}/")
    model = robot.compile()
    data = mujoco.MjData(model)
    assert {"base", "b0/bracket", "b1/bracket"} <= {model.body(b).name for b in range(model.nbody)}
    assert model.nmesh == 1 + 2 * (len(_solid_parts("l_bracket")) + 1)  # the robot's, then parts + visual
    mujoco.mj_step(model, data, int(round(1.5 / model.opt.timestep)))
    assert np.isfinite(data.qpos).all()
    for i in range(2):
        assert -0.01 < data.xpos[model.body(f"b{i}/bracket").id][2] < 0.1  # fell onto the floor (origin at its base)
