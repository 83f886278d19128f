"""Exact solver benchmark (issue 9): cells, candidates, parts, IoU and time per test solid, and the
EA beside the exact solver through ``polysim.reconstruct``; Markdown + JSON in benchmarks/results/.

    /work/venv/bin/python -m benchmarks.bench_exact            # everything
    /work/venv/bin/python -m benchmarks.bench_exact --quick    # true planes + stages, no pipeline runs

Sections:
  true      TRUE surface planes, exact target volume (signed distance to the ground-truth union),
            6000 exact surface samples; whole-object solve. Expected: the true part count, IoU ~1.
  stages    planes / structure / target volume from the real stages (polysim.stages.planes, .structure,
            .volume) on 30k points at 0.3 % noise, 1 % outliers, random rigid transform; exact solve.
  pipeline  polysim.reconstruct with solver="ea" and solver="exact" on the same clouds (the
            issue-5 benchmark cases): parts, IoU, surface distance, time, exact/EA time ratio; and
            whether two different seeds give byte-identical JSON with the exact solver.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
from benchmarks.bench_reconstruct import run_case, synthetic_case  # noqa: E402
from polysim.solvers.problem import ClusterProblem  # noqa: E402
from polysim.solvers.exact import ExactConfig, solve_cluster, solve_detailed  # noqa: E402
from polysim.evaluation.metrics import volume_iou  # noqa: E402
from polysim.pipeline import Config, reconstruct  # noqa: E402
from polysim.stages.planes import extract_planes  # noqa: E402
from polysim.evaluation.shapes import SOLIDS, get_solid  # noqa: E402
from polysim.stages.structure import structure  # noqa: E402
from polysim.stages.volume import build_target_volume  # noqa: E402
from polysim.evaluation.structured import exact_target_volume, true_problem  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"
PIPELINE_VARIANTS = {
    "ea": Config(solver="ea"),
    "exact": Config(solver="exact"),
    "exact_minoverlap": Config(solver="exact", exact=ExactConfig(tie_break="min_overlap")),
}


def solve_row(problem: ClusterProblem, solid, prep: float) -> dict:
    t0 = time.perf_counter()
    result = solve_detailed(problem, ExactConfig())
    elapsed = time.perf_counter() - t0
    row = dict(result.counts)
    row.update(expected=solid.part_count, planes=int(len(problem.plane_ids)),
               iou=volume_iou([p.polytope for p in result.parts], solid), time=elapsed, prep=prep,
               method=result.selection.method if result.selection else "none",
               steps={k: round(v, 3) for k, v in result.timings.items()})
    return row


def true_case(name: str) -> dict:
    solid = get_solid(name)
    t0 = time.perf_counter()
    problem = true_problem(solid, volume=exact_target_volume(solid, cells_per_diagonal=60))
    return solve_row(problem, solid, time.perf_counter() - t0)


def stages_problem(name: str, seed: int):
    """(solid, ClusterProblem, seconds) of the real planes/structure/volume stages on a benchmark cloud."""
    solid, cloud = synthetic_case(name, seed)
    t0 = time.perf_counter()
    planes = extract_planes(cloud, random_state=seed)
    structured = structure(cloud, planes)
    volume = build_target_volume(structured.points, structured.normals, scale=cloud.diagonal)
    lo, hi = structured.points.min(axis=0), structured.points.max(axis=0)
    margin = 0.05 * cloud.diagonal
    problem = ClusterProblem(
        index=-1, points=structured.points, normals=structured.normals,
        plane_ids=np.arange(len(planes)), planes=planes.equations, adjacency=structured.adjacency,
        volume=volume, epsilon=float(structured.epsilon), bounds=np.stack([lo - margin, hi + margin]))
    return solid, problem, time.perf_counter() - t0


def stages_case(name: str, seed: int) -> dict:
    solid, problem, prep = stages_problem(name, seed)
    return solve_row(problem, solid, prep)


def seed_independent(name: str) -> bool:
    """Same problem, three different rng seeds: byte-identical parts."""
    _, problem, _ = stages_problem(name, 0)
    runs = [solve_cluster(problem, ExactConfig(), np.random.default_rng(s)) for s in (0, 1, 12345)]
    keys = [b"".join(p.polytope.planes.tobytes() + repr((p.plane_ids, p.signs, p.score)).encode() for p in r)
            for r in runs]
    return len(set(keys)) == 1


def pipeline_cases(names: list[str], seeds: int) -> tuple[list[dict], bool]:
    rows = []
    for name in names:
        for seed in range(seeds):
            solid, cloud = synthetic_case(name, seed)
            row = {"solid": name, "seed": seed, "expected": solid.part_count}
            for key, config in PIPELINE_VARIANTS.items():
                row[key] = run_case(cloud, config, reference=solid, expected=solid.part_count)
            rows.append(row)
            print(f"pipeline {name:18s} seed {seed}  " + "  ".join(f"{k} {_brief(row[k])}" for k in PIPELINE_VARIANTS),
                  flush=True)
    _, cloud = synthetic_case(names[0], 0)
    same = (reconstruct(cloud, Config(solver="exact"), seed=0).to_json()
            == reconstruct(cloud, Config(solver="exact"), seed=0).to_json())
    return rows, same


def _brief(r: dict) -> str:
    if "error" in r:
        return f"ERROR {r['error'][:60]}"
    return f"{r['parts']} parts IoU {r['iou']:.4f} dist {r['dist_mean']:.5f} {r['time']:.2f}s"


def _write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def markdown(report: dict) -> str:
    out = ["# Exact solver benchmark (issue 9)", "",
           "Reproduce: `/work/venv/bin/python -m benchmarks.bench_exact`. Times are seconds on the shared",
           "2-core machine (indicative only; ratios are measured in the same run).", ""]
    for section, title in (("true", "True planes, exact target volume"),
                           ("stages", "Real stages (planes/structure/volume), 0.3 % noise, 1 % outliers, rigid transform")):
        rows = report.get(section, [])
        if not rows:
            continue
        out += [f"## {title}", "",
                "| solid | planes | BSP cells | cells | inside | candidates | parts (true) | IoU | solve s | cover |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            out.append(f"| {r['solid']} | {r['planes']} | {r['bsp_cells']} | {r['cells']} | {r['inside_cells']} | "
                       f"{r['candidates']} | {r['parts']} ({r['expected']}) | {r['iou']:.4f} | {r['time']:.2f} | {r['method']} |")
        ok = sum(r["parts"] == r["expected"] for r in rows)
        out += ["", f"True part count on {ok}/{len(rows)}; IoU min {min(r['iou'] for r in rows):.4f}, "
                    f"mean {np.mean([r['iou'] for r in rows]):.4f}; solve time median "
                    f"{np.median([r['time'] for r in rows]):.2f} s, max {max(r['time'] for r in rows):.2f} s.", ""]
    rows = report.get("pipeline", [])
    if rows:
        out += ["## EA vs exact through `polysim.reconstruct` (30k points, 0.3 % noise, 1 % outliers, rigid transform)", "",
                "`exact` is the default (fewest parts, then the largest ones); `exact_minoverlap` is "
                "`ExactConfig(tie_break=\"min_overlap\")` (fewest parts, then least overlap).", "",
                "| solid | seed | true | " + " | ".join(f"{k} parts | {k} IoU | {k} dist | {k} s" for k in PIPELINE_VARIANTS)
                + " | exact/EA time |",
                "|---|---|---|" + "---|" * (4 * len(PIPELINE_VARIANTS) + 1)]
        for r in rows:
            cells = []
            for k in PIPELINE_VARIANTS:
                v = r[k]
                cells += ([v["error"][:40], "", "", ""] if "error" in v else
                          [str(v["parts"]), f"{v['iou']:.4f}", f"{v['dist_mean']:.5f}", f"{v['time']:.2f}"])
            ratio = (f"{r['exact']['time'] / r['ea']['time']:.2f}"
                     if "error" not in r["ea"] and "error" not in r["exact"] else "")
            out.append(f"| {r['solid']} | {r['seed']} | {r['expected']} | " + " | ".join(cells) + f" | {ratio} |")
        s = report["pipeline_summary"]
        out += ["", f"True part count: EA {s['ea_exact_count']}/{s['cases']}, exact {s['exact_exact_count']}/{s['cases']}. "
                    f"IoU min/mean: EA {s['ea_iou_min']:.4f}/{s['ea_iou_mean']:.4f}, exact {s['exact_iou_min']:.4f}/"
                    f"{s['exact_iou_mean']:.4f}. Exact IoU >= EA IoU on {s['exact_iou_ge_ea']}/{s['cases']}. "
                    f"Whole-pipeline time median EA {s['ea_time_median']:.2f} s, exact {s['exact_time_median']:.2f} s; "
                    f"exact/EA time ratio max {s['time_ratio_max']:.2f}, median {s['time_ratio_median']:.2f} (whole "
                f"pipeline; the planes stage dominates and varies with the machine's load). Solver stage "
                f"(`polytopes` timing) exact/EA ratio max {s['solver_ratio_max']:.2f}, median "
                f"{s['solver_ratio_median']:.2f}; exact faster on {s['exact_solver_faster']}/{s['cases']}. "
                f"exact_minoverlap: true part count {s['minoverlap_exact_count']}/{s['cases']}, IoU mean "
                f"{s['minoverlap_iou_mean']:.4f}. Mean surface distance: "
                + ", ".join(f"{k} {v:.5f}" for k, v in s["dist_mean"].items()) + ".",
                f"Exact solver, same problem with rng seeds 0, 1, 12345: byte-identical parts = "
                f"{report['seed_independent']}; reconstruct twice with the same seed: byte-identical JSON = "
                f"{report['pipeline_deterministic']}.", ""]
    return "\n".join(out) + "\n"


def summarise_pipeline(rows: list[dict]) -> dict:
    good = [r for r in rows if "error" not in r["ea"] and "error" not in r["exact"]]
    if not good:
        return {"cases": len(rows)}
    ratio = [r["exact"]["time"] / r["ea"]["time"] for r in good]
    stage = [r["exact"]["timings"]["polytopes"] / max(r["ea"]["timings"]["polytopes"], 1e-9) for r in good]
    return {
        "cases": len(rows), "errors": len(rows) - len(good),
        "ea_exact_count": sum(r["ea"]["parts"] == r["expected"] for r in good),
        "exact_exact_count": sum(r["exact"]["parts"] == r["expected"] for r in good),
        "ea_iou_min": min(r["ea"]["iou"] for r in good), "ea_iou_mean": float(np.mean([r["ea"]["iou"] for r in good])),
        "exact_iou_min": min(r["exact"]["iou"] for r in good),
        "exact_iou_mean": float(np.mean([r["exact"]["iou"] for r in good])),
        "exact_iou_ge_ea": sum(r["exact"]["iou"] >= r["ea"]["iou"] - 1e-9 for r in good),
        "ea_time_median": float(np.median([r["ea"]["time"] for r in good])),
        "exact_time_median": float(np.median([r["exact"]["time"] for r in good])),
        "time_ratio_max": float(max(ratio)), "time_ratio_median": float(np.median(ratio)),
        "solver_ratio_max": float(max(stage)), "solver_ratio_median": float(np.median(stage)),
        "exact_solver_faster": sum(x < 1.0 for x in stage),
        "dist_mean": {k: float(np.mean([r[k]["dist_mean"] for r in good if "error" not in r[k]]))
                      for k in PIPELINE_VARIANTS},
        "minoverlap_exact_count": sum(r["exact_minoverlap"].get("parts") == r["expected"] for r in good),
        "minoverlap_iou_mean": float(np.mean([r["exact_minoverlap"]["iou"] for r in good if "error" not in r["exact_minoverlap"]])),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="true planes and stages only (no pipeline runs)")
    ap.add_argument("--seeds", type=int, default=1, help="random transforms per solid (stages, pipeline)")
    ap.add_argument("--solids", default=",".join(SOLIDS))
    ap.add_argument("--from-json", action="store_true", help="rewrite exact.md from results/exact.json only")
    args = ap.parse_args()
    if args.from_json:
        report = json.loads((RESULTS / "exact.json").read_text())
        if report.get("pipeline"):
            report["pipeline_summary"] = summarise_pipeline(report["pipeline"])
        _write(RESULTS / "exact.json", json.dumps(report, indent=1, default=float))
        _write(RESULTS / "exact.md", markdown(report))
        print(markdown(report))
        return 0
    names = [s for s in args.solids.split(",") if s]
    report: dict = {"true": [], "stages": []}
    for name in names:
        row = true_case(name)
        row["solid"] = name
        report["true"].append(row)
        print(f"true     {name:18s} {row['parts']}/{row['expected']} parts IoU {row['iou']:.4f} "
              f"cells {row['bsp_cells']}/{row['cells']} cand {row['candidates']} {row['time']:.2f}s", flush=True)
    for name in names:
        for seed in range(args.seeds):
            row = stages_case(name, seed)
            row.update(solid=name, seed=seed)
            report["stages"].append(row)
            print(f"stages   {name:18s} {row['parts']}/{row['expected']} parts IoU {row['iou']:.4f} "
                  f"cells {row['bsp_cells']}/{row['cells']} cand {row['candidates']} {row['time']:.2f}s", flush=True)
    if not args.quick:
        report["pipeline"], report["pipeline_deterministic"] = pipeline_cases(names, args.seeds)
        report["seed_independent"] = seed_independent(names[0])
        report["pipeline_summary"] = summarise_pipeline(report["pipeline"])
    RESULTS.mkdir(parents=True, exist_ok=True)
    _write(RESULTS / "exact.json", json.dumps(report, indent=1, default=float))
    _write(RESULTS / "exact.md", markdown(report))
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
