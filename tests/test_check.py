"""Physics checks: good parts pass, deliberately bad assets fail for the right reason."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from exporters import ExportOptions, export, read_parts
from polysim.checks import QUICK, CheckConfig, check_asset, check_parts, part_report, quick_check
from polysim.cli import main
from polysim.evaluation.shapes import SOLIDS, get_solid

FAST = CheckConfig(orientations=("flat",))


def _parts(name: str) -> list[trimesh.Trimesh]:
    return [p.mesh() for p in get_solid(name).parts]


def _box(lo, hi) -> trimesh.Trimesh:
    return trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))


def _kinds(failures) -> set[str]:
    keys = ("not closed", "wound inward", "not convex", "duplicate", "collinear", "degenerate",
            "vertices over", "faces over", "sliver", "MuJoCo re-hulls", "MuJoCo rejects")
    return {k for f in failures for k in keys if k in f}


@pytest.mark.parametrize("name", sorted(SOLIDS))
def test_ground_truth_parts_of_every_test_solid_pass(name):
    report = quick_check(_parts(name))
    assert report.passed, report.table()
    assert len(report.parts) == get_solid(name).part_count
    assert all(d.energy_gain <= QUICK.max_energy_gain for d in report.drops)


def test_box_rests_flat_at_its_half_height():
    lo, hi = np.array([0.1, -0.2, 0.3]), np.array([0.7, 0.2, 0.55])  # 0.6 x 0.4 x 0.25, moved
    config = CheckConfig(orientations=("flat", "edge", "corner"))
    report = check_parts([_box(lo, hi)], config)
    assert report.passed, report.table()
    flat = report.drops[0]
    half = (hi - lo) / 2
    assert flat.rest_com_height == pytest.approx(half[2], abs=1e-3 * report.diagonal)
    tilt = Rotation.from_quat(flat.rest_quat, scalar_first=True).magnitude()
    assert np.degrees(tilt) < 0.1
    for drop in report.drops[1:]:  # from an edge or a corner it topples onto some face
        assert np.min(np.abs(drop.rest_com_height - half)) < 1e-3 * report.diagonal


def test_non_convex_mesh_as_one_part_fails():
    union = get_solid("l_bracket").union_mesh()
    report = check_parts([union], FAST)
    kinds = _kinds(report.parts[0].failures)
    assert {"not convex", "MuJoCo re-hulls", "collinear"} <= kinds
    assert "wound inward" not in kinds and "not closed" not in kinds


def test_sliver_part_fails_as_a_sliver_only():
    report = check_parts([_box([0, 0, 0], [1.0, 0.3, 0.5]), _box([0, 0, 0.5], [1.0, 1.0, 0.504])], FAST)
    good, sliver = report.parts
    assert good.passed
    assert _kinds(sliver.failures) == {"sliver"} and sliver.thinness < 0.01
    assert not report.passed


def test_part_with_500_vertices_fails_the_budget():
    k = np.arange(500) + 0.5
    phi, theta = np.arccos(1 - 2 * k / 500), np.pi * (1 + 5**0.5) * k  # Fibonacci sphere
    pts = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)] * 0.2
    ball = trimesh.convex.convex_hull(pts)
    assert len(ball.vertices) == 500
    rep = part_report(ball, "ball", replace(FAST, max_vertices=64, max_faces=64))  # PhysX GPU limits
    assert {"vertices over", "faces over"} <= _kinds(rep.failures)
    assert part_report(ball, "ball").passed  # no budget by default, as the exporter has none
    assert rep.mujoco_hull_vertices == 500 and "not convex" not in _kinds(rep.failures)
    assert part_report(ball, "ball", replace(FAST, max_vertices=1000, max_faces=1000)).passed


def test_flipped_mesh_fails_for_its_winding():
    box = _box([0, 0, 0], [0.4, 0.3, 0.2])
    flipped = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    rep = part_report(flipped, "flipped")
    assert "wound inward" in _kinds(rep.failures) and "not convex" not in _kinds(rep.failures)
    assert part_report(box, "box").passed


def test_two_parts_sharing_one_mesh_asset_fail(tmp_path):
    box = _box([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1])
    box.export(tmp_path / "box.obj")
    (tmp_path / "shared.xml").write_text("""<mujoco><asset><mesh name="box" file="box.obj"/></asset>
<worldbody><body name="obj"><freejoint/>
  <geom type="mesh" mesh="box" pos="0 0 0"/><geom type="mesh" mesh="box" pos="0.15 0 0"/>
</body></worldbody></mujoco>""")
    report = check_asset(tmp_path / "shared.xml", config=FAST)
    assert any("shared by collision geoms" in i for i in report.issues)
    assert all(p.passed for p in report.parts) and not report.passed


def test_exported_formats_all_check_out(tmp_path):
    parts = _parts("l_bracket")
    written = export(parts, tmp_path, "bracket", options=ExportOptions(density=1000.0))
    export_json = tmp_path / "bracket.polytopes.json"
    export_json.write_text(json.dumps({"schema": 1, "polytopes": [
        {"planes": p.planes.tolist()} for p in get_solid("l_bracket").parts]}))
    masses = []
    for path in (written["mjcf"], written["mjcf_scene"], written["urdf"], written["gltf"], export_json):
        report = check_asset(path, config=FAST)
        assert report.passed, (path, report.table())
        assert len(report.parts) == len(parts)
        masses.append(report.mass)
    np.testing.assert_allclose(masses, masses[0], rtol=1e-5)


def test_tray_export_rests_like_the_hand_made_traybox(data_dir, tmp_path):
    """The 5 tray boxes at traybox.urdf's visual scale (0.5) rest where its collision boxes rest."""
    parts = [p.copy().apply_scale(0.5) for p in read_parts(data_dir / "tray_textured.obj")]
    written = export(parts, tmp_path, "tray", formats=("mjcf",))
    config = CheckConfig(orientations=("flat", "edge"), compare_orientations=("flat", "edge"))
    report = check_asset(written["mjcf"], data_dir / "traybox.urdf", config)
    for comp in report.comparisons:
        assert comp.judged and not comp.failures, report.table()
        assert comp.height_diff < 0.01 and comp.angle_diff < 1.0
    assert all(not d.failures for d in report.drops)
    # its walls are thin plates (in-sphere / extent just under 1/100): flagged, not failed
    assert report.passed, report.table()
    assert all(p.warnings and "thin" in p.warnings[0] for p in report.parts)
    assert "warning:" in report.table()
    # the reference itself rests flat: its walls dip 4.5 mm below the base, ours do not
    ref = check_asset(data_dir / "traybox.urdf", config=replace(config, orientations=("flat",)))
    assert np.degrees(Rotation.from_quat(ref.drops[0].rest_quat, scalar_first=True).magnitude()) < 0.5


def test_thresholds_are_configurable_and_bite():
    parts = _parts("box")
    strict = replace(FAST, max_rest_penetration=1e-9, max_peak_penetration=1e-9)
    report = check_parts(parts, strict)
    fails = report.drops[0].failures
    assert any("resting penetration" in f for f in fails) and any("peak penetration" in f for f in fails)
    assert check_parts(parts, FAST).passed


def test_scaling_and_moving_keep_the_verdict():
    parts = _parts("t_shape")
    moved = []
    for p in parts:
        q = p.copy()
        q.apply_scale(7.0)
        q.apply_translation((3.0, -2.0, 5.0))
        moved.append(q)
    a, b = check_parts(parts, FAST), check_parts(moved, FAST)
    assert a.passed and b.passed
    assert b.drops[0].rest_com_height == pytest.approx(7.0 * a.drops[0].rest_com_height, rel=1e-2)


def test_cli_table_json_and_exit_codes(tmp_path, capsys):
    written = export(_parts("house"), tmp_path / "good", "house")
    assert main(["check", str(written["mjcf"]), "--quick"]) == 0
    assert capsys.readouterr().out.strip().endswith("PASS")
    assert main(["check", str(written["gltf"]), "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["passed"] is True and len(doc["parts"]) == 2 and len(doc["drops"]) == 2
    bad = tmp_path / "bad"
    bad.mkdir()
    get_solid("l_bracket").union_mesh().export(bad / "whole.stl")
    assert main(["check", str(bad), "--quick"]) == 1
    assert "not convex" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "missing.xml")]) == 2
    assert "no such file" in capsys.readouterr().err
