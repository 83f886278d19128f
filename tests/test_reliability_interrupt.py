"""Interrupted runs: a killed ``polysim reconstruct`` leaves no partial output, the next run succeeds,
Ctrl-C exits cleanly; a write killed between its temp file and the rename keeps the old file.

Each run is a real subprocess (``python -m polysim``); the signal is sent once the run reports its
``[structure]`` stage on stderr (mid-way: the input is read, nothing is written yet).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from polysim.io import save_ply
from polysim.evaluation.shapes import get_solid, sample_surface

ENV = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
TIMEOUT = 120


def _foreground_signals() -> None:
    """Children get SIGINT's default action, as a terminal's foreground job has: a suite started in
    the background (``pytest &`` in a script) hands its children SIGINT ignored, and Python then
    installs no KeyboardInterrupt handler, so a Ctrl-C test would test nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> Path:
    """60k points of an L-bracket: a few seconds of work, so there is a 'mid-way' to stop at."""
    cloud = sample_surface(get_solid("l_bracket"), 60_000, noise=0.003, outliers=0.01, random_state=0)
    return save_ply(tmp_path_factory.mktemp("scan") / "bracket.ply", cloud.points, cloud.normals)


def _polysim(*args) -> list[str]:
    return [sys.executable, "-m", "polysim", *map(str, args)]


def _interrupt(command: list[str], sig: int, marker: str = "[structure]") -> tuple[int, str]:
    """Run ``command``, send ``sig`` when ``marker`` appears on its stderr; (exit code, stderr)."""
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=_foreground_signals)
    seen = []
    deadline = time.monotonic() + TIMEOUT
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            proc.send_signal(sig)
            break
        assert time.monotonic() < deadline, "the run never reached the marker"
    else:
        proc.wait(TIMEOUT)
        pytest.fail(f"the run ended before {marker!r}: {''.join(seen)}")
    _, rest = proc.communicate(timeout=TIMEOUT)
    return proc.returncode, "".join(seen) + rest


def _visible_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".")] if folder.exists() else []


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killed_run_leaves_no_output_and_the_next_run_succeeds(scan, tmp_path, sig):
    out = tmp_path / "out"
    code, err = _interrupt(_polysim("reconstruct", scan, "-o", out, "--no-preview"), sig)
    if sig == signal.SIGTERM:  # caught: temp files are removed, one line, no traceback
        assert code == 143 and "Traceback" not in err
        assert err.rstrip("\n").splitlines()[-1] == "polysim: terminated"
    else:
        assert code == -sig
    assert _visible_files(out) == []
    assert not out.exists() or all(p.name.endswith(".tmp") for p in out.rglob("*") if p.is_file())
    run = subprocess.run(_polysim("reconstruct", scan, "-o", out, "--quiet", "--no-preview"),
                         capture_output=True, text=True, env=ENV, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr  # no --overwrite needed: nothing was left behind
    doc = json.loads((out / "bracket.polytopes.json").read_text())
    assert doc["schema"] == 1 and len(doc["polytopes"]) >= 1
    assert {p.suffix for p in _visible_files(out)} >= {".json", ".xml", ".urdf", ".glb", ".obj"}


@pytest.mark.slow
def test_ctrl_c_exits_130_with_one_line_and_no_traceback(scan, tmp_path):
    out = tmp_path / "out"
    code, err = _interrupt(_polysim("reconstruct", scan, "-o", out, "--no-preview"), signal.SIGINT)
    assert code == 130
    assert "Traceback" not in err
    assert err.rstrip("\n").splitlines()[-1] == "polysim: interrupted"
    assert _visible_files(out) == []


WRITER = """
import os, sys, time
from {module} import atomic_write
real = os.replace
def stalled(src, dst):  # killed after the temp file is complete, before the rename
    print("written", flush=True)
    time.sleep(60)
    real(src, dst)
os.replace = stalled
atomic_write(sys.argv[1], b"new" * 4_000_000)
"""


@pytest.mark.slow
@pytest.mark.parametrize("module", ["polysim.io", "exporters.files"])
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=["KILL", "TERM", "INT"])
def test_a_write_killed_before_its_rename_keeps_the_old_file(tmp_path, module, sig):
    target = tmp_path / "model.xml"
    target.write_text("old")
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(module=module), str(target)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            preexec_fn=_foreground_signals)
    assert proc.stdout.readline().strip() == "written"
    proc.send_signal(sig)
    proc.communicate(timeout=TIMEOUT)
    assert target.read_text() == "old"
    litter = [p.name for p in tmp_path.iterdir() if p != target]
    assert all(n.startswith(".model.xml.") and n.endswith(".tmp") for n in litter), litter
    if sig == signal.SIGINT:  # Python unwinds: the temp file is removed
        assert litter == []


@pytest.mark.slow
def test_time_limit_returns_the_best_so_far_with_a_warning(scan, tmp_path):
    out = tmp_path / "out"
    run = subprocess.run(_polysim("reconstruct", scan, "-o", out, "--no-preview", "--formats", "none",
                                  "--time-limit", "0.01"), capture_output=True, text=True, env=ENV, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr
    assert "time limit" in run.stderr.lower()
    assert "time limit reached" in run.stdout  # and in the summary
    assert len(json.loads((out / "bracket.polytopes.json").read_text())["polytopes"]) >= 1
