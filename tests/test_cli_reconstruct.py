"""`polysim reconstruct` and `polysim demo` as a user runs them."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from polysim.cli import main
from demo_scan import write_demo_scan

from polysim.commands.demo import demo_input


REPO = Path(__file__).resolve().parents[1]


def run(*args, cwd=None):
    # PYTHONPATH: the checkout's packages (polysim and exporters) whatever the editable install has
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "polysim", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env)


@pytest.mark.slow
def test_reconstruct_writes_json_preview_and_assets(tmp_path):
    out = tmp_path / "out"
    proc = run("reconstruct", demo_input(), "-o", out, "--seed", "3", "--formats", "mjcf,urdf")
    assert proc.returncode == 0, proc.stderr
    assert "2 convex part(s)" in proc.stdout and "time" in proc.stdout
    assert "[planes] done in" in proc.stderr and "\r" not in proc.stderr  # a pipe: one line per stage, no bar
    # the quality check: its table, then its verdict in the summary (it passes: exit code 0)
    assert "corner" in proc.stdout and re.search(r"^  check    (PASS|FAIL) .*2 part\(s\), 2 drop\(s\)", proc.stdout, re.M)
    doc = json.loads((out / "l_bracket_scan.polytopes.json").read_text())
    assert doc["schema"] == 1 and len(doc["polytopes"]) == 2
    fid = doc["fidelity"]  # the parts against the scan they came from
    assert fid["passed"] and fid["failures"] == [] and fid["volume_iou"] > 0.9 and fid["coverage"] > 0.9
    assert fid["input_to_parts"]["p95"] < 0.02 and re.search(r"^  fidelity input->parts mean", proc.stdout, re.M)
    png = (out / "l_bracket_scan.preview.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (out / "l_bracket_scan.xml").is_file() and (out / "l_bracket_scan.urdf").is_file()
    assert not (out / "l_bracket_scan.glb").exists()
    # a second run refuses to overwrite; with --overwrite the JSON is byte-identical
    again = run("reconstruct", demo_input(), "-o", out, "--seed", "3", "--formats", "none", "--quiet")
    assert again.returncode == 2 and "exists" in again.stderr
    before = (out / "l_bracket_scan.polytopes.json").read_bytes()
    again = run("reconstruct", demo_input(), "-o", out, "--seed", "3", "--formats", "none", "--quiet",
                "--overwrite", "--no-preview")
    assert again.returncode == 0 and again.stderr == ""
    assert (out / "l_bracket_scan.polytopes.json").read_bytes() == before


def test_invalid_input_fails_cleanly_without_output(tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 9\nproperty float x\nend_header\n1\n2\n")
    out = tmp_path / "out"
    for argv in (["reconstruct", str(bad), "-o", str(out), "--quiet"],
                 ["reconstruct", str(tmp_path / "missing.xyz"), "-o", str(out), "--quiet"],
                 ["reconstruct", str(bad), "-o", str(out), "--formats", "obj"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("polysim: error:") and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())



def test_an_existing_output_is_refused_before_the_reconstruction_runs(tmp_path, capsys, monkeypatch):
    import polysim.pipeline

    def never(*args, **kwargs):
        raise AssertionError("the reconstruction ran although an output exists")

    monkeypatch.setattr(polysim.pipeline, "reconstruct", never)
    scan = tmp_path / "my scan ü.ply"
    scan.write_bytes(Path(demo_input()).read_bytes())
    for bad in (["--visual", str(tmp_path / "missing.obj")], ["--package", "Not A Package"]):
        assert main(["reconstruct", str(demo_input()), "-o", str(tmp_path / "x"), "--quiet", *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("polysim: error:") and ("missing.obj" in err or "package" in err)
        assert not (tmp_path / "x").exists()
    for existing in ("my_scan_u.polytopes.json", "my_scan_u.preview.png", "my_scan_u.scene.xml", "assets/my_scan_u_part03.obj"):
        out = tmp_path / existing.replace("/", "_")
        (out / existing).parent.mkdir(parents=True)
        (out / existing).write_text("theirs")
        assert main(["reconstruct", str(scan), "-o", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "--overwrite" in err and existing.split("/")[-1] in err
        assert [p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()] == [existing]


@pytest.mark.slow
def test_a_failing_quality_check_exits_3_and_says_so_in_the_last_line(tmp_path, capsys, monkeypatch):
    import dataclasses

    import polysim.checks as check

    strict = dataclasses.replace(check.QUICK, max_vertices=4)  # every box part (8 corners) is over budget
    real = check.quick_check
    monkeypatch.setattr(check, "quick_check", lambda parts, config, **kw: real(parts, strict, **kw))
    args = [str(demo_input()), "-o", str(tmp_path / "a"), "--formats", "none", "--no-preview", "--quiet"]
    assert main(["reconstruct", *args]) == 3
    out = capsys.readouterr().out
    assert re.search(r"^  check    FAIL \(\d+ problem\(s\): part00: .*vertices", out, re.M)
    last = out.strip().splitlines()[-1]
    assert "quality check FAILED" in last and "exit status 3" in last and "vertices" in last
    assert "settle s" not in out  # --quiet: the verdict without the table
    assert (tmp_path / "a" / "l_bracket_scan.polytopes.json").is_file()  # the outputs are written
    assert main(["reconstruct", *args, "--no-check", "--overwrite"]) == 0
    out = capsys.readouterr().out
    assert "  check    " not in out and "  fidelity input->parts" in out  # measured, not judged


@pytest.mark.slow
def test_config_file_and_clustering_flags(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[evolve]\npopulation = 30\n")
    out = tmp_path / "o"
    proc = run("reconstruct", demo_input(), "-o", out, "--config", config, "--formats", "none", "--quiet",
               "--no-preview")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "l_bracket_scan.polytopes.json").read_text())
    assert doc["config"]["evolve"]["population"] == 30
    config.write_text("[evolve]\npopulaton = 30\n")
    proc = run("reconstruct", demo_input(), "-o", tmp_path / "p", "--config", config, "--quiet")
    assert proc.returncode == 2 and "populaton" in proc.stderr


@pytest.mark.slow
def test_demo_runs_without_arguments_and_says_where(tmp_path):
    proc = run("demo", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "polysim-demo"
    assert str(folder.resolve()) in proc.stdout
    assert (folder / "l_bracket.polytopes.json").is_file() and (folder / "l_bracket.preview.png").is_file()
    assert (folder / "l_bracket.xml").is_file() and (folder / "l_bracket.glb").is_file()


def test_bundled_scan_is_reproducible_from_our_generator(tmp_path):
    path = write_demo_scan(tmp_path / "scan.ply")
    assert path.read_bytes() == Path(demo_input()).read_bytes()
    header, _, body = path.read_bytes().partition(b"end_header\n")
    assert b"binary_little_endian" in header
    pts = np.frombuffer(body, dtype="<f4").reshape(-1, 6)
    assert len(pts) == 20_000 and np.all(np.isfinite(pts))


def test_clustering_and_solver_flags_select_the_papers_pipeline(tmp_path):
    from polysim.commands.reconstruct import ReconstructOptions, build_config

    config = build_config(ReconstructOptions(clustering="wcseg", solver="exact"))
    assert config.scope == "cluster" and not config.object_scope(3)
    assert config.clustering.method == "wcseg" and config.solver == "exact"
    default = build_config(ReconstructOptions())
    assert default.scope is None and default.solver == "auto" and default.object_scope(100)
