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
    model, _ = _load(paths["mjcf_scene"])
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
    body = model.body(solid).id
    assert model.body_mass[body] == pytest.approx(props.mass, rel=1e-6)
    np.testing.assert_allclose(sorted(model.body_inertia[body]), props.principal()[0], rtol=1e-5)
    mujoco.mj_step(model, data, int(round(1.0 / model.opt.timestep)))
    assert np.isfinite(data.qpos).all()
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    lowest = min(data.geom_xpos[g][2] for g in range(model.ngeom) if model.geom_group[g] == 3)
    assert lowest > -0.05 * get_solid(solid).diagonal  # it landed on the floor, not through it


def test_menagerie_layout_and_options(tmp_path):
    parts = _solid_parts("u_channel")
    options = ExportOptions(friction=(0.7, 0.01, 0.001), condim=4, margin=0.002, maxhullvert=6)
    paths = write_mjcf(parts, tmp_path, "channel", options)
    root = etree.parse(str(paths["mjcf"])).getroot()
    assert root.find("compiler").get("meshdir") == "assets"
    visual = root.find(".//default[@class='visual']/geom")
    assert (visual.get("group"), visual.get("contype"), visual.get("conaffinity")) == ("2", "0", "0")
    assert root.find(".//default[@class='collision']/geom").get("group") == "3"
    files = [m.get("file") for m in root.iter("mesh")]
    assert len(files) == len(set(files)) == len(parts)  # one asset per part, never shared
    assert all((tmp_path / "assets" / f).is_file() for f in files)
    assert root.find(".//freejoint") is not None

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
    assert model.body_mass[model.body("cubes").id] == pytest.approx(2.5)
    assert model.njnt == 0
    assert sorted(p.name for p in (tmp_path / "assets").iterdir()) == ["cubes_part00.stl", "cubes_part01.stl"]
    mujoco.mj_step(model, data, 10)
    np.testing.assert_allclose(data.xpos[model.body("cubes").id], 0.0)  # welded: does not fall


def test_free_body_starts_above_the_floor(tmp_path):
    parts = _solid_parts("house")
    paths = write_mjcf(parts, tmp_path, "house", ExportOptions(drop_height=0.1))
    model, data = _load(paths["mjcf_scene"])
    mujoco.mj_forward(model, data)
    assert data.ncon == 0
    low = min(v[2] for p in parts for v in p.vertices) + data.xpos[model.body("house").id][2]
    assert low == pytest.approx(0.1 * get_solid("house").diagonal, rel=1e-6)
