"""Batch benchmark: throughput with 1 and 2 local workers (items/min), a rerun that is all cache hits
against the first run, and the per-item cost of a whole run (assets, preview, check) against the
reconstruction alone in a warm worker.

    python -m benchmarks.bench_batch            # small set, ~3-5 min on 2 busy cores
    python -m benchmarks.bench_batch --quick    # 3 items, per-item cost on one solid

(from the repository root with ``PYTHONPATH=$PWD``). Wall-clock and CPU ratios are both recorded:
other users of a shared machine stretch the wall clock, the CPU time of this process (renderer
threads included) much less.

Writes benchmarks/results/batch.md and batch.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import pybullet_data

from polysim.batch import BatchOptions, run_batch
from polysim.commands.reconstruct import ReconstructOptions

REPO = Path(__file__).resolve().parents[1]

DATA = Path(os.environ.get("POLYSIM_SHARED_DATA", REPO.parent / "shared" / "data"))
RESULTS = REPO / "benchmarks" / "results"
OBJECTS = Path(pybullet_data.getDataPath())
#: The small set: pybullet_data object meshes and real files of ../shared/data.
SET = [OBJECTS / "cube.obj", OBJECTS / "jenga" / "jenga.obj", OBJECTS / "domino" / "domino.obj",
       OBJECTS / "lego" / "lego.obj", DATA / "two_intersecting_boxes.ply", DATA / "PC93.xyz",
       DATA / "test_points.vg", DATA / "cube.pwn"]
#: Per-item limit (seconds): a stuck item is recorded as timed out instead of holding the run; generous,
#: since a shared machine stretches every item (lego took over 180 s at load 20 on 2 cores).
TIMEOUT = 900.0
SOLIDS = ("l_bracket", "u_channel", "stairs")


def per_item_cost(solids, repeats: int = 3) -> list[dict]:
    """A whole batch item (reconstruction, assets, preview, check, fidelity, cache commit) vs the
    reconstruction alone, both in this warmed-up process, on 30k-point solids."""
    from polysim.batch.work import run_item, warm_up
    from polysim.commands.reconstruct import build_config
    from polysim.evaluation.shapes import get_solid, sample_surface
    from polysim.io import save_ply
    from polysim.pipeline import reconstruct

    warm_up()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in solids:
            cloud = sample_surface(get_solid(name), 30_000, noise=0.003, outliers=0.01, random_state=0)
            path = save_ply(Path(tmp) / f"{name}.ply", cloud.points, cloud.normals)
            options = ReconstructOptions(quiet=True, overwrite=True)
            run_item(path, name, options, Path(tmp), f"warm-{name}")  # first call: lazy imports, caches
            alone, whole = [], []
            for i in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                reconstruct(path, build_config(options), seed=0)
                alone.append((time.perf_counter() - t0, time.process_time() - c0))
                t0, c0 = time.perf_counter(), time.process_time()
                run_item(path, name, options, Path(tmp), f"{name}-{i}")
                whole.append((time.perf_counter() - t0, time.process_time() - c0))
            (wall_a, cpu_a), (wall_w, cpu_w) = ([statistics.median(t) for t in zip(*runs)] for runs in (alone, whole))
            rows.append({"solid": name, "reconstruct_s": wall_a, "whole_s": wall_w, "ratio": wall_w / wall_a,
                         "reconstruct_cpu_s": cpu_a, "whole_cpu_s": cpu_w, "cpu_ratio": cpu_w / cpu_a,
                         "load": os.getloadavg()[0]})
    return rows


def throughput(inputs, jobs: int, out: Path) -> dict:
    options = BatchOptions(reconstruct=ReconstructOptions(quiet=True), jobs=jobs, timeout=TIMEOUT, quiet=True)
    first = run_batch(inputs, out, options)
    second = run_batch(inputs, out, options)
    done = [r for r in first.records if not r["error"]]
    return {"jobs": jobs, "items": len(first.records), "done": len(done), "first_s": first.seconds,
            "items_per_min": 60 * len(first.records) / first.seconds, "rerun_s": second.seconds,
            "rerun_ratio": second.seconds / first.seconds,
            "all_hits": all(r["cache_hit"] for r in second.records),
            "errors": {r["name"]: r["error"] for r in first.records if r["error"]}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 items, one solid")
    args = parser.parse_args()
    inputs = [p for p in SET if p.is_file()][: 3 if args.quick else None]
    load = [os.getloadavg()[0]]
    RESULTS.mkdir(parents=True, exist_ok=True)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in (1, 2):
            runs.append(throughput(inputs, jobs, Path(tmp) / f"jobs{jobs}"))
            print(json.dumps(runs[-1]), flush=True)
        shutil.rmtree(tmp, ignore_errors=True)
    load.append(os.getloadavg()[0])
    cost = per_item_cost(SOLIDS[:1] if args.quick else SOLIDS)
    load.append(os.getloadavg()[0])
    for row in cost:
        print(json.dumps(row), flush=True)
    lines = ["# batch benchmark", "", f"inputs: {', '.join(p.name for p in inputs)}", "",
             "load average (1 min) at the start, after the throughput runs, at the end: "
             + ", ".join(f"{x:.1f}" for x in load) + f" ({os.cpu_count()} cores)", "",
             "| workers | items | done | first run s | items/min | rerun s | rerun / first | all hits |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['jobs']} | {r['items']} | {r['done']} | {r['first_s']:.1f} | {r['items_per_min']:.1f} | "
              f"{r['rerun_s']:.2f} | {r['rerun_ratio']:.3f} | {r['all_hits']} |" for r in runs]
    lines += ["", "per-item cost in a warm worker (30k points, 0.3% noise, 1% outliers; medians of 3):", "",
              "| solid | reconstruct s | whole run s | ratio | reconstruct CPU s | whole run CPU s | CPU ratio | load |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['solid']} | {r['reconstruct_s']:.2f} | {r['whole_s']:.2f} | {r['ratio']:.2f} | "
              f"{r['reconstruct_cpu_s']:.2f} | {r['whole_cpu_s']:.2f} | {r['cpu_ratio']:.2f} | {r['load']:.1f} |"
              for r in cost]
    (RESULTS / "batch.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "batch.json").write_text(json.dumps({"load": load, "throughput": runs, "per_item": cost}, indent=1) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
