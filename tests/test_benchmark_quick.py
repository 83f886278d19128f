"""The benchmark suite cannot silently rot: a reduced ``--quick`` run end to end, asserted loosely.

One subprocess run of ``python -m benchmarks.run`` (box only: polysim EA and exact, CoACD on the exact
mesh, and the ground-truth "oracle" that proves the scoring), then checks on its files. Heavy
numbers belong to the full benchmark, not here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import cases, report, run

REPO = Path(__file__).resolve().parents[1]


METHODS = "polysim-ea,polysim-exact,coacd-exact,oracle"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run([sys.executable, "-m", "benchmarks.run", "--quick", "--out", str(out), "--methods", METHODS,
                           "--cases", "box"], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads((out / "results.json").read_text())


def _runs(doc, method, group="base"):
    return [r for r in doc["runs"] if r["method"] == method and r["group"] == group]


def test_report_files_exist(quick_run):
    out, _ = quick_run
    for name in ("report.md", "results.json"):
        assert (out / name).stat().st_size > 0
    for name in ("parts_vs_iou.png", "time_per_stage.png", "scaling.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (out / "report.md").read_text()
    assert "## Targets (issues 5 and 9)" in text and "## Every case" in text and "## Scaling" in text


def test_json_has_every_column(quick_run):
    _, doc = quick_run
    assert doc["columns"] == list(report.COLUMNS)
    assert set(run.base_record(cases.all_cases(quick=True)[0], "polysim-ea")) == set(report.COLUMNS)
    assert doc["runs"] and all(set(r) == set(report.COLUMNS) for r in doc["runs"])
    assert {r["method"] for r in doc["runs"]} == set(METHODS.split(",")) | {"polysim-exact@seed1"}


def test_scores_are_plausible(quick_run):
    _, doc = quick_run
    (oracle,) = _runs(doc, "oracle")  # the true parts score perfectly: the metrics are wired right
    assert oracle["status"] == "ok" and oracle["exact_count"] and oracle["iou"] > 0.999
    assert oracle["dist_mean"] < 1e-4
    (ea,) = _runs(doc, "polysim-ea")
    assert ea["status"] == "ok", ea["error"]
    assert ea["iou"] > 0.9 and ea["parts"] >= 1 and ea["dist_mean"] < 0.01
    assert ea["time_total"] > 0 and ea["rss_peak_mb"] >= ea["rss_base_mb"] > 0
    assert {"planes", "polytopes"} <= set(ea["stages"])
    assert ea["convex_ok"] is not None and ea["drop_ok"] is not None  # the MuJoCo checks ran
    (peer,) = _runs(doc, "coacd-exact")
    assert peer["status"] == "ok" and peer["iou"] > 0.8


def test_targets_and_scaling_are_evaluated(quick_run):
    _, doc = quick_run
    issues = {(t["issue"], t["method"]) for t in doc["targets"]}
    assert {(5, "polysim-ea"), (5, "polysim-exact"), (9, "polysim-exact")} <= issues
    assert all(isinstance(t["pass"], bool) for t in doc["targets"])
    rows = doc["scaling"]["polysim-ea"]["rows"]
    assert [r["n"] for r in rows] == sorted(cases.QUICK_SCALING_SIZES)


def test_plan_runs_peers_only_where_they_compare():
    full = cases.all_cases()
    pairs = run.plan(full, ["polysim-ea", "coacd-poisson"])
    peer_cases = {c.id for c, m in pairs if m == "coacd-poisson"}
    assert peer_cases == {c.id for c in full if c.judged or c.group == "real" or (c.group == "sampled" and c.normals)}
    assert len([c for c in full if c.judged]) == len(cases.SOLIDS)
    assert all(m != "coacd-poisson" for c, m in pairs if c.group == "scaling")
    assert len({c.id for c in full}) == len(full)  # ids (and so seeds) are unique


def test_cases_are_deterministic_and_unlabelled():
    case = cases.synthetic_case("ramp", 2000, 0.003, 0.01, "base")
    a, b = cases.build_case(case), cases.build_case(case)
    assert np.array_equal(a.cloud.points, b.cloud.points) and np.array_equal(a.cloud.normals, b.cloud.normals)
    assert a.cloud.plane_labels is None and a.cloud.plane_equations is None and not a.cloud.meta
    assert len(a.reference) == 2 and a.exact_mesh.is_volume


def test_sampled_mesh_cases_share_their_points_and_are_scored_against_the_mesh_solid(data_dir):
    import dataclasses

    with_normals, without = (dataclasses.replace(cases.sampled_case("fandisk.off", n), n_points=3000)
                             for n in (True, False))
    a, b = cases.build_case(with_normals), cases.build_case(without)
    assert np.array_equal(a.cloud.points, b.cloud.points) and b.cloud.normals is None
    assert a.cloud.normals.shape == a.cloud.points.shape and a.reference is None
    assert a.solid.info["watertight"] and a.solid.inside.any() and a.exact_mesh is not None
    inside = a.solid.contains(a.cloud.points).mean()  # on the surface, the noise puts about half inside
    assert 0.3 < inside < 0.7
    assert np.array_equal(cases.build_case(with_normals).cloud.points, a.cloud.points)


def test_pc93_reference_is_the_h_shape(data_dir):
    points = np.loadtxt(data_dir / "PC93.xyz")
    parts = cases.pc93_reference(data_dir / "PC93_implicit.txt", points)
    assert parts is not None and len(parts) == 3
    from polysim.geometry.polytope import union_mesh

    assert union_mesh(parts).volume == pytest.approx(2 * 25 * 25 * 99 + 25 * 25 * 27)
    assert cases.pc93_reference(data_dir / "PC93_implicit.txt", points + [0.0, 0.0, 5.0]) is None


def test_mesh_bars_count_each_judged_bar():
    """bench_meshes' bars: a watertight IoU miss, an open-mesh distance win and the parts share are counted."""
    from benchmarks.bench_meshes import bars

    def cell(parts, iou, surface, verts=20):
        return {"parts": parts, "iou": iou, "surface": surface, "max_vertices": verts, "max_faces": 36,
                "cpu_s": 2.0, "seconds": 3.0, "rss_mb": 100.0}

    rows = [
        {"name": "a", "watertight": True, "p": cell(2, 0.93, 0.01), "c": cell(3, 0.96, 0.01)},
        {"name": "b", "watertight": True, "p": cell(1, 0.96, 0.01), "c": cell(1, 0.96, 0.01)},
        {"name": "c", "watertight": False, "p": cell(9, 0.5, 0.002, verts=70), "c": cell(4, 0.9, 0.005)},
        {"name": "d", "watertight": False, "p": {"error": "timeout"}, "c": cell(4, 0.9, 0.005)},
    ]
    text = bars(rows, "p", "c")
    assert "on the 3 meshes both finished (polysim failed on d)" in text
    assert "IoU >= CoACD - 0.01 and >= 0.9: 1/2; miss a 0.930 vs 0.960" in text
    assert "surface distance <= CoACD's: 1/1" in text
    assert "parts <= CoACD's: 2/3 = 67% (bar 80%); more on c 9 vs 4" in text
    assert "within 64 vertices and 255 faces: 2/3" in text


def test_planes_section_fits_time_against_plane_count():
    """The report's time-against-planes table: the exponent of a search that grows as planes² is 2."""
    from benchmarks.report import planes_section

    def run(planes, case):
        return {"method": "polysim-ea", "status": "ok", "solid": "s", "n_points": 30_000, "case": case,
                "extra": {"planes": planes}, "stages": {"polytopes": 0.01 * planes**2}, "parts": 2, "true_parts": 2,
                "time_total": 0.01 * planes**2 + 1.0, "iou": 0.99}

    text = "\n".join(planes_section([run(10, "a"), run(20, "b"), run(40, "c")]))
    assert "## Time against plane count" in text
    assert "| polysim-ea | search | 3 | 10-40 | 2.00 | 16.0 |" in text
    assert "| polysim-ea | outside the search | 3 | 10-40 | 0.00 | 1.0 |" in text
    assert planes_section([]) == []


def test_select_takes_exact_ids():
    """``=id`` picks that case alone; a plain pattern also matches the noise replicas that contain it."""
    from benchmarks.cases import all_cases, select

    cases = all_cases()
    assert [c.id for c in select(cases, ["=box/n0.003/o0.01/30k"])] == ["box/n0.003/o0.01/30k"]
    assert len(select(cases, ["box/n0.003/o0.01/30k"])) > 1


def test_bench_meshes_refuses_a_name_outside_the_corpus(capsys):
    """A misspelt ``--only`` name is an error naming it, not a silently shorter run."""
    from benchmarks.bench_meshes import main

    with pytest.raises(SystemExit) as err:
        main(["--only", "duck_vhacd.obj", "--threshold"])
    assert err.value.code == 2
    assert "duck_vhacd.obj" in capsys.readouterr().err
