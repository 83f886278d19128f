"""Benchmark of weakly convex clustering (paper §3.3): a table like the paper's Table 2.

Per case and method (LoS with L_rw, LoS with L_sym, WCSEG, parts of the exact solver): clusters found vs. the true convex part
count, the adjusted Rand index against the true parts (on structured points that lie on exactly
one part; where parts overlap or touch any of them is right), and the stage times. Cases: every
test solid through the real pipeline (sample_surface → extract_planes → structure), every test
solid through a ground-truth structuring (exact planes, no noise; ``polysim.evaluation.structured``),
and the real files (no part labels: count only). Single-threaded BLAS/OpenMP throughout.

Speed: the LoS affinity of exactly 3000 resampled points (box: every pair passes the normal test,
the worst case), the eigen-solve and the k search, in seconds and as a ratio to a baseline measured
in the same run (a 3000 x 3000 float64 matrix product, single-threaded).

    /work/venv/bin/python -m benchmarks.bench_clustering
    /work/venv/bin/python -m benchmarks.bench_clustering --solids box l_bracket --sources pipeline

Writes ``benchmarks/results/clustering.md`` and ``clustering.json`` (atomically) and prints them.
"""

from __future__ import annotations

import argparse
import json
import os

import time
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score
from threadpoolctl import threadpool_limits

from exporters.files import atomic_write
from polysim.stages.clustering import ClusterConfig, cluster
from polysim.io import load
from polysim.stages.planes import extract_planes
from polysim.util.progress import Progress
from polysim.evaluation.shapes import SOLIDS, get_solid, sample_surface
from polysim.stages.structure import structure

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("POLYSIM_SHARED_DATA", ROOT.parent / "shared" / "data"))
RESULTS = ROOT / "benchmarks" / "results"
from polysim.evaluation.structured import solid_structured  # noqa: E402

NOISE = 0.003  # fraction of the diagonal (the project's judged configuration)
N_POINTS = 30_000
METHODS = {
    "los-rw": ClusterConfig(method="los", laplacian="rw"),
    "los-sym": ClusterConfig(method="los", laplacian="sym"),
    "wcseg": ClusterConfig(method="wcseg"),
    "parts": ClusterConfig(method="parts"),
}
#: Convex part counts of the real files (from data/SOURCES.md).
REAL = {"test_points.vg": 3, "toy_data.bvg": None, "PC93.xyz": 3, "two_intersecting_boxes.ply": 2}


def part_labels(solid, points: np.ndarray, tol: float) -> np.ndarray:
    """The true part of each point on exactly one part's boundary (within tol), else -1."""
    sd = np.stack([p.signed_distance(points) for p in solid.parts], axis=1)
    on = sd > -tol
    return np.where(on.sum(axis=1) == 1, np.argmax(on, axis=1), -1)


def baseline_seconds() -> float:
    a = np.random.default_rng(0).random((3000, 3000))
    t0 = time.perf_counter()
    a @ a
    return time.perf_counter() - t0


def run_methods(name: str, source: str, structured, planes, truth: np.ndarray | None,
                true_count: int | None) -> list[dict]:
    rows = []
    for method, config in METHODS.items():
        progress = Progress(quiet=True)
        t0 = time.perf_counter()
        clusters = cluster(structured, planes, config, 0, progress)
        total = time.perf_counter() - t0
        ari = None
        if truth is not None and (truth >= 0).any():
            ok = truth >= 0
            ari = float(adjusted_rand_score(truth[ok], clusters.labels[ok]))
        rows.append({"case": name, "source": source, "method": method, "points": len(structured),
                     "planes": len(planes), "true": true_count, "found": clusters.count, "ari": ari,
                     "seconds": total, "stages": {k.split(".", 1)[1]: v for k, v in progress.timings.items()}})
        print(f"{name:28s} {source:9s} {method:8s} found {clusters.count:2d} / {true_count}  "
              f"ARI {'-' if ari is None else f'{ari:.3f}'}  {total:.2f} s", flush=True)
    return rows


def solid_cases(names: list[str], sources: list[str]) -> list[dict]:
    rows = []
    for name in names:
        solid = get_solid(name)
        if "truth" in sources:
            st, planes, truth = solid_structured(solid)
            rows += run_methods(name, "truth", st, planes, truth, solid.part_count)
        if "pipeline" in sources:
            cloud = sample_surface(solid, N_POINTS, noise=NOISE, random_state=0)
            planes = extract_planes(cloud)
            st = structure(cloud, planes)
            truth = part_labels(solid, st.points, 0.5 * st.epsilon)
            rows += run_methods(name, "pipeline", st, planes.equations, truth, solid.part_count)
    return rows


def real_cases() -> list[dict]:
    rows = []
    for fname, count in REAL.items():
        cloud = load(DATA / fname)
        planes = extract_planes(cloud)
        st = structure(cloud, planes)
        rows += run_methods(fname, "real", st, planes.equations, None, count)
    return rows


def speed() -> dict:
    """LoS stage times on exactly 3000 resampled points of a box (every pair needs a ray)."""
    solid = get_solid("box")
    st, planes, _ = solid_structured(solid, spacing_fraction=0.012)
    base = min(baseline_seconds() for _ in range(3))
    runs = []
    for _ in range(3):
        progress = Progress(quiet=True)
        t0 = time.perf_counter()
        cluster(st, planes, ClusterConfig(method="los", laplacian="rw", n_samples=3000), 0, progress)
        runs.append({"total": time.perf_counter() - t0,
                     **{k.split(".", 1)[1]: v for k, v in progress.timings.items()}})
    best = {k: min(r[k] for r in runs) for k in runs[0]}
    return {"structured_points": len(st), "samples": 3000, "baseline_matmul_s": base,
            **{f"{k}_s": v for k, v in best.items()}, **{f"{k}_ratio": v / base for k, v in best.items()}}


def markdown(rows: list[dict], sp: dict | None) -> str:
    lines = ["# Weakly convex clustering benchmark", "",
             f"Synthetic solids: {N_POINTS} points, noise {NOISE:.1%} of the diagonal, seed 0. "
             "ARI on structured points that lie on exactly one true part. Single-threaded.", "",
             "| case | source | points | planes | true | " + " | ".join(f"{m} found (ARI)" for m in METHODS)
             + " | " + " | ".join(f"{m} s" for m in METHODS) + " |",
             "|" + "---|" * (5 + 2 * len(METHODS))]
    keyed = {}
    for r in rows:
        keyed.setdefault((r["case"], r["source"]), {})[r["method"]] = r
    for (case, source), by in keyed.items():
        first = next(iter(by.values()))
        cells = []
        for m in METHODS:
            r = by[m]
            good = r["true"] is not None and r["found"] == r["true"] and (r["ari"] is None or r["ari"] >= 0.9)
            ari = "" if r["ari"] is None else f" ({r['ari']:.2f})"
            cells.append(f"{'**' if good else ''}{r['found']}{ari}{'**' if good else ''}")
        times = [f"{by[m]['seconds']:.2f}" for m in METHODS]
        lines.append(f"| {case} | {source} | {first['points']} | {first['planes']} | "
                     f"{'?' if first['true'] is None else first['true']} | " + " | ".join(cells + times) + " |")
    lines += ["", "Bold: the true count and ARI ≥ 0.9 (or no labels).", "", "## Wins (true count and ARI ≥ 0.9)", ""]
    for source in sorted({r["source"] for r in rows}):
        for m in METHODS:
            sel = [r for r in rows if r["source"] == source and r["method"] == m and r["true"] is not None]
            wins = sum(r["found"] == r["true"] and (r["ari"] is None or r["ari"] >= 0.9) for r in sel)
            lines.append(f"- {source}, {m}: {wins} of {len(sel)}")
    if sp:
        lines += ["", "## Speed (LoS, 3000 samples of a box: every pair needs a ray)", "",
                  f"Baseline: 3000x3000 float64 matrix product, {sp['baseline_matmul_s']:.3f} s.", "",
                  "| stage | seconds | ratio to baseline |", "|---|---|---|"]
        for k in ("affinity", "eigen", "k_search", "total"):
            lines.append(f"| {k} | {sp[f'{k}_s']:.3f} | {sp[f'{k}_ratio']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solids", nargs="*", default=list(SOLIDS))
    ap.add_argument("--sources", nargs="*", default=["pipeline", "truth", "real"],
                    choices=["pipeline", "truth", "real"])
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    with threadpool_limits(1):
        rows = solid_cases(args.solids, args.sources)
        if "real" in args.sources:
            rows += real_cases()
        sp = None if args.no_speed else speed()
    text = markdown(rows, sp)
    print(text)
    atomic_write(args.out / "clustering.md", text)
    atomic_write(args.out / "clustering.json", json.dumps({"rows": rows, "speed": sp}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
