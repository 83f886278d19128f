"""Fidelity: the check fails wrong answers for their reason and passes the right ones."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from junk import cloud_of, gallery

import polysim
from polysim.checks import CheckConfig, check_asset, check_parts, load_against, time_scale
from polysim.checks.fidelity import FidelityThresholds, measure
from polysim.cli import main
from polysim.evaluation.shapes import SOLIDS, get_solid

FLAT = CheckConfig(orientations=("flat",))


@pytest.mark.parametrize("junk", gallery(), ids=lambda j: j.name)
def test_every_junk_case_fails_for_its_reason(junk):
    report = check_parts(junk.parts, FLAT, against=junk.cloud)
    assert not report.passed
    assert any(junk.reason in problem for problem in report.problems()), report.table()


def test_a_hollow_shell_fails_on_volume_alone():
    """Its plates lie on the box's faces: only the volume says it is not the box."""
    shell = next(j for j in gallery() if j.name == "hollow_shell")
    fid = measure(shell.parts, shell.cloud)
    assert fid.coverage > 0.95 and fid.input_to_parts.p95 < 0.01
    assert fid.volume_iou < 0.3 and len(fid.failures) == 1 and "volume" in fid.failures[0]


@pytest.mark.parametrize("name", sorted(SOLIDS))
def test_ground_truth_parts_of_every_test_solid_pass(name):
    solid = get_solid(name)
    report = check_parts([p.mesh() for p in solid.parts], FLAT, against=cloud_of(solid, seed=1))
    assert report.passed, report.table()
    assert report.fidelity.volume_iou > 0.9 and report.fidelity.coverage > 0.97


@pytest.mark.slow
@pytest.mark.parametrize("name", ["l_bracket", "house", "table"])
def test_polysims_own_outputs_pass(name):
    cloud = cloud_of(get_solid(name), 30_000, seed=2)
    rec = polysim.reconstruct(cloud, seed=0)
    assert rec.fidelity.passed, rec.fidelity.failures
    report = check_parts(rec.meshes(), against=rec.cloud)
    assert report.passed, report.table()


def test_measures_are_deterministic_and_scale_free():
    solid = get_solid("t_shape")
    cloud = cloud_of(solid)
    parts = [p.mesh() for p in solid.parts]
    a, b = measure(parts, cloud).to_dict(), measure(parts, cloud).to_dict()
    assert a == b
    scaled = [trimesh.Trimesh(p.vertices * 40.0 + 7.0, p.faces, process=False) for p in parts]
    big = polysim.PointCloud(cloud.points * 40.0 + 7.0, cloud.normals, name="big")
    c = measure(scaled, big).to_dict()
    for key in ("coverage", "volume_iou"):
        assert c[key] == pytest.approx(a[key], abs=0.02)
    assert c["input_to_parts"]["p95"] == pytest.approx(a["input_to_parts"]["p95"], rel=0.05)


def test_thresholds_are_overridable_and_validated():
    solid = get_solid("box")
    cloud = cloud_of(solid)
    parts = [p.mesh() for p in solid.parts]
    assert measure(parts, cloud).passed
    strict = measure(parts, cloud, FidelityThresholds(min_coverage=0.999))  # 1% are outliers
    assert not strict.passed and "coverage" in strict.failures[0]
    with pytest.raises(polysim.PolysimError):
        FidelityThresholds(min_volume_iou=float("nan"))


def _write_mesh(mesh: trimesh.Trimesh, path):
    mesh.export(path)
    return path


def test_a_mesh_input_is_compared_with_its_solid_even_when_open(tmp_path):
    solid = get_solid("l_bracket")
    union = solid.union_mesh()
    closed = load_against(_write_mesh(union, tmp_path / "l.obj"))
    good = measure([p.mesh() for p in solid.parts], closed)
    assert good.mesh_iou is not None and good.mesh_iou > 0.97 and good.passed
    lo, hi = solid.bounds
    box = measure([trimesh.creation.box(bounds=np.array([lo, hi]))], closed)
    assert box.mesh_iou < 0.8 and any("mesh's solid" in f for f in box.failures)
    # the same surface without its bottom faces (a visual mesh, not watertight): winding numbers
    down = union.face_normals[:, 2] < -0.99
    opened = trimesh.Trimesh(union.vertices, union.faces[~down], process=False)
    assert not opened.is_watertight
    open_cloud = load_against(_write_mesh(opened, tmp_path / "open.obj"))
    fid = measure([p.mesh() for p in solid.parts], open_cloud)
    assert fid.mesh_iou is not None and fid.mesh_iou > 0.9


def test_a_large_object_settles_on_its_own_time_scale():
    small = [trimesh.creation.box(bounds=[[0, 0, 0], [0.6, 0.4, 0.25]])]
    large = [trimesh.Trimesh(small[0].vertices * 200.0, small[0].faces, process=False)]
    config = CheckConfig(orientations=("corner",))
    a, b = check_parts(small, config), check_parts(large, config)
    assert a.passed and b.passed, b.table()
    # the 150 m box takes seconds of simulated time to topple, the same number of time scales
    assert b.drops[0].settle_time > 3.5
    ratio = [r.drops[0].settle_time / time_scale(r.diagonal, config) for r in (a, b)]
    assert ratio[1] == pytest.approx(ratio[0], rel=0.5)


def test_an_object_that_never_rests_fails_for_it():
    config = CheckConfig(orientations=("flat",), max_scales=2.0)  # too short to land and rest
    report = check_parts([trimesh.creation.box(bounds=[[0, 0, 0], [0.6, 0.4, 0.25]])], config)
    assert not report.passed and "does not come to rest" in report.drops[0].failures[0]


def test_far_from_the_origin_its_own_float32_files_pass(tmp_path):
    """Rounding to float32 tilts a small face's plane; the tolerance follows the stored precision."""
    from exporters import export

    solid = get_solid("hex_prism")
    offset = np.array([1500.0, -800.0, 20.0])
    parts = [trimesh.Trimesh(p.mesh().vertices + offset, p.mesh().faces, process=False) for p in solid.parts]
    written = export(parts, tmp_path, "far", formats=("mjcf", "gltf"))
    for key in ("mjcf", "gltf"):
        report = check_asset(written[key], config=FLAT)
        assert all("not convex" not in f for p in report.parts for f in p.failures), report.table()


def _cli(capsys, *argv):
    code = main(list(map(str, argv)))
    return code, capsys.readouterr()


def test_check_against_exit_codes(tmp_path, capsys, monkeypatch):
    from exporters import export

    solid = get_solid("l_bracket")
    cloud = cloud_of(solid)
    scan = tmp_path / "scan.ply"
    polysim.io.save_ply(scan, cloud.points, cloud.normals)
    good = export([p.mesh() for p in solid.parts], tmp_path / "good", "good", formats=("mjcf",))["mjcf"]
    junk = next(j for j in gallery() if j.name == "bounding_box_of_l")
    bad = export(junk.parts, tmp_path / "bad", "bad", formats=("mjcf",))["mjcf"]
    code, out = _cli(capsys, "check", good, "--against", scan, "--quick")
    assert code == 0 and "fidelity vs scan" in out.out, out.out
    code, out = _cli(capsys, "check", bad, "--against", scan, "--quick")
    assert code == 1 and "parts in empty space" in out.out
    code, out = _cli(capsys, "check", bad, "--against", scan, "--quick", "--max-empty-p95", "0.5",
                     "--max-mean-distance", "0.5", "--max-p95-distance", "0.5", "--min-coverage", "0",
                     "--min-volume-iou", "0")
    assert code == 0, out.out  # every fidelity threshold can be loosened from the command line
    code, out = _cli(capsys, "check", good, "--quick", "--max-vertices", "4")
    assert code == 1 and "over the budget of 4" in out.out
    code, out = _cli(capsys, "check", good, "--against", tmp_path / "missing.ply")
    assert code == 2 and out.err.startswith("polysim: error:") and "missing.ply" in out.err
    with pytest.raises(SystemExit) as usage:  # argparse's usage error
        main(["check", str(good), "--min-coverage", "lots"])
    assert usage.value.code == 2 and "--min-coverage" in capsys.readouterr().err

    def crash(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr("polysim.checks.report.check_asset", crash)
    code, out = _cli(capsys, "check", good, "--against", scan)
    assert code == 70 and "internal error" in out.err and "boom" in out.err
    assert len(out.err.strip().splitlines()) == 1


def test_points_exactly_on_touching_parts_are_at_distance_zero():
    """Noise-free samples lie on the parts' faces, inside one part by rounding and outside the other."""
    from polysim.evaluation.shapes import sample_surface
    from polysim.io import prepare_cloud

    for name in ("two_boxes", "stairs"):
        solid = get_solid(name)
        cloud = prepare_cloud(sample_surface(solid, 5000, 0.0, 0.0, 3))
        fid = measure([p.mesh() for p in solid.parts], cloud)
        assert fid.input_to_parts.max < 1e-9 and fid.coverage == 1.0 and fid.passed, fid.failures
