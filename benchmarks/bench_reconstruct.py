"""End-to-end reconstruction benchmark: every test solid (noise, outliers, rigid transform) and the
real files, for the default pipeline and the paper's variants; Markdown + JSON in benchmarks/results/.

    /work/venv/bin/python -m benchmarks.bench_reconstruct            # everything
    /work/venv/bin/python -m benchmarks.bench_reconstruct --quick    # default variant, one seed

Targets (issue 5): exact part count on >= 90% of synthetic cases, IoU >= 0.95 on every case (mean
>= 0.97), mean surface distance <= 0.3% of the diagonal, median time <= 10 s; real data:
test_points.vg -> 3 boxes (IoU >= 0.95 vs test_mesh.ply), PC93.xyz -> 3, two_intersecting_boxes -> 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
from polysim.errors import PolysimError  # noqa: E402
from polysim.solvers.ea import EvolveConfig  # noqa: E402
from polysim.evaluation.metrics import surface_distance, volume_iou  # noqa: E402
from polysim.pipeline import Config, reconstruct  # noqa: E402
from polysim.util.progress import Progress  # noqa: E402
from polysim.evaluation.shapes import SOLIDS, get_solid, random_rigid_transform, sample_surface  # noqa: E402
from polysim.stages.volume import VolumeConfig  # noqa: E402

DATA = Path(os.environ.get("POLYSIM_SHARED_DATA", REPO.parent / "shared" / "data"))
RESULTS = REPO / "benchmarks" / "results"

VARIANTS = {
    # name: (config, what it is)
    "default": (Config(), "whole object, EA, object volume from oriented points"),
    "object-poisson": (Config(volume=VolumeConfig(surface="poisson")), "as default, volume from a Poisson mesh of O_s"),
    "paper-los": (Config(scope="cluster", volume=VolumeConfig(source="cluster", surface="poisson")),
                  "paper: LoS clusters, per-cluster Poisson volume, EA per cluster"),
    "clusters-objvol": (Config(scope="cluster"), "LoS clusters, object volume, EA per cluster"),
    "exact": (Config(solver="exact"), "exact solver (polysim.solvers.exact), scope auto: whole object up to 24 planes"),
}
REAL = [
    # file, expected parts (None = report only), reference mesh for IoU
    ("test_points.vg", 3, "test_mesh.ply"),  # 3 boxes per SOURCES.md; the scan also has a thin rib
    ("PC93.xyz", 3, None),
    ("two_intersecting_boxes.ply", 2, None),
    ("toy_data.bvg", None, None),
    ("cube.pwn", None, None),
]


def synthetic_case(name: str, seed: int):
    solid = get_solid(name)
    solid = solid.transformed(random_rigid_transform(seed, size=solid.diagonal))
    cloud = sample_surface(solid, 30_000, noise=0.003, outliers=0.01, random_state=seed)
    # the benchmark feeds what a scanner gives: points and normals, no ground-truth plane groups
    cloud = dataclasses.replace(cloud, plane_labels=None, plane_equations=None, meta={})
    return solid, cloud


def run_case(cloud_or_path, config: Config, reference=None, expected=None) -> dict:
    t0 = time.perf_counter()
    progress = Progress(quiet=True)
    row: dict = {}
    try:
        result = reconstruct(cloud_or_path, config, seed=0, progress=progress)
    except PolysimError as exc:
        return {"error": str(exc), "time": time.perf_counter() - t0, "timings": dict(progress.timings)}
    except Exception as exc:  # a stage crashing is a result to report, not a reason to stop the run
        return {"error": f"CRASH {type(exc).__name__}: {exc}", "time": time.perf_counter() - t0,
                "timings": dict(progress.timings)}
    row["time"] = time.perf_counter() - t0
    row["timings"] = {k: round(v, 3) for k, v in result.timings.items()}
    row["parts"] = len(result.polytopes)
    row["clusters"] = result.clusters.count
    row["planes"] = len(result.planes)
    if expected is not None:
        row["expected"] = expected
    if reference is not None:
        meshes = result.meshes()
        row["iou"] = volume_iou(meshes, reference)
        row["dist_mean"], row["dist_p95"] = surface_distance(meshes, reference, n_samples=10000)
    return row


def deterministic(cloud, config: Config) -> bool:
    a = reconstruct(cloud, config, seed=3).to_json()
    b = reconstruct(cloud, config, seed=3).to_json()
    return a == b


def cli_invalid_input() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        bad = Path(tmp) / "broken.ply"
        bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n2\n")
        out = Path(tmp) / "out"
        proc = subprocess.run([sys.executable, "-m", "polysim", "reconstruct", str(bad), "-o", str(out), "--quiet"],
                              capture_output=True, text=True)
        return {"exit": proc.returncode, "stderr": proc.stderr.strip().splitlines()[-1:] or [""],
                "outputs": sorted(p.name for p in out.rglob("*")) if out.exists() else []}


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error" not in r]
    if not ok:
        return {"cases": len(rows), "errors": len(rows)}
    exact = [r["parts"] == r["expected"] for r in ok]
    ious = [r["iou"] for r in ok]
    return {
        "cases": len(rows), "errors": len(rows) - len(ok),
        "exact_count_rate": float(np.mean(exact)) * len(ok) / len(rows),
        "iou_min": float(min(ious)) if len(ok) == len(rows) else 0.0, "iou_mean": float(np.mean(ious)),
        "dist_mean": float(np.mean([r["dist_mean"] for r in ok])),
        "time_median": float(np.median([r["time"] for r in rows])),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="default variant only, one seed, no real data")
    ap.add_argument("--seeds", type=int, default=2, help="random transforms per solid")
    ap.add_argument("--cluster-seeds", type=int, default=1,
                    help="transforms per solid for the per-cluster variants (LoS clustering takes 20-60 s a case)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma list of " + ",".join(VARIANTS))
    ap.add_argument("--solids", default=",".join(SOLIDS))
    args = ap.parse_args()
    variants = ["default"] if args.quick else [v for v in args.variants.split(",") if v]
    seeds = 1 if args.quick else args.seeds
    solids = [s for s in args.solids.split(",") if s]
    report: dict = {"synthetic": {}, "real": {}, "summary": {}}
    for variant in variants:
        config = VARIANTS[variant][0]
        rows = []
        for name in solids:
            for seed in range(min(seeds, args.cluster_seeds) if config.scope == "cluster" else seeds):
                solid, cloud = synthetic_case(name, seed)
                row = run_case(cloud, config, reference=solid, expected=solid.part_count)
                row.update(solid=name, seed=seed)
                rows.append(row)
                print(variant, name, seed, {k: (round(v, 4) if isinstance(v, float) else v)
                                             for k, v in row.items() if k != "timings"}, flush=True)
        report["synthetic"][variant] = rows
        report["summary"][variant] = summarise(rows)
        print(variant, report["summary"][variant], flush=True)
        if not args.quick:
            real_rows = []
            for file, expected, ref in REAL:
                reference = None
                if ref:
                    import trimesh

                    # test_mesh.ply is two overlapping closed shells: compare against their union
                    reference = list(trimesh.load(DATA / ref, force="mesh").split(only_watertight=False))
                row = run_case(DATA / file, config, reference=reference, expected=expected)
                row.update(file=file)
                real_rows.append(row)
                print(variant, file, {k: (round(v, 4) if isinstance(v, float) else v)
                                      for k, v in row.items() if k != "timings"}, flush=True)
            report["real"][variant] = real_rows
    if not args.quick:
        _, cloud = synthetic_case("l_bracket", 0)
        report["deterministic_json"] = deterministic(cloud, Config())
        report["invalid_input"] = cli_invalid_input()
    write(report, variants)
    return 0


def write(report: dict, variants: list[str]) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "reconstruct.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    lines = ["# Reconstruction benchmark", "",
             "30k points, noise 0.3% / outliers 1% of the diagonal, random rigid transform per case.", "",
             "## Summary", "", "| variant | what | cases | exact count | IoU min | IoU mean | dist mean (diag) | median s |",
             "|---|---|---|---|---|---|---|---|"]
    for v in variants:
        s = report["summary"].get(v, {})
        if "iou_mean" not in s:
            lines.append(f"| {v} | {VARIANTS[v][1]} | {s.get('cases', 0)} | errors: {s.get('errors', 0)} | | | | |")
            continue
        lines.append(f"| {v} | {VARIANTS[v][1]} | {s['cases']} | {s['exact_count_rate']:.0%} | {s['iou_min']:.3f} | "
                     f"{s['iou_mean']:.3f} | {s['dist_mean']:.4f} | {s['time_median']:.2f} |")
    for v in variants:
        lines += ["", f"## {v}: synthetic cases", "", "| solid | seed | parts / true | IoU | dist mean | time s | stages |",
                  "|---|---|---|---|---|---|---|"]
        for r in report["synthetic"][v]:
            if "error" in r:
                lines.append(f"| {r['solid']} | {r['seed']} | error: {r['error']} | | | {r['time']:.2f} | |")
                continue
            stages = ", ".join(f"{k} {t:.2f}" for k, t in r["timings"].items() if "." not in k)
            lines.append(f"| {r['solid']} | {r['seed']} | {r['parts']} / {r['expected']} | {r['iou']:.4f} | "
                         f"{r['dist_mean']:.4f} | {r['time']:.2f} | {stages} |")
        if v in report["real"]:
            lines += ["", f"## {v}: real data", "", "| file | parts (expected) | IoU | time s |", "|---|---|---|---|"]
            for r in report["real"][v]:
                if "error" in r:
                    lines.append(f"| {r['file']} | error: {r['error']} | | {r['time']:.2f} |")
                    continue
                iou = f"{r['iou']:.4f}" if "iou" in r else "-"
                lines.append(f"| {r['file']} | {r['parts']} ({r.get('expected', '-')}) | {iou} | {r['time']:.2f} |")
    if "deterministic_json" in report:
        lines += ["", f"Same seed, byte-identical JSON: {report['deterministic_json']}",
                  f"Invalid input via CLI: {report['invalid_input']}"]
    (RESULTS / "reconstruct.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {RESULTS / 'reconstruct.md'}")


if __name__ == "__main__":
    sys.exit(main())
