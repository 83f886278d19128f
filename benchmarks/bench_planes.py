"""Benchmark of plane extraction + structuring (paper §3.1-3.2) on test solids and real scans.

Per case: planes found vs. true, max normal angle error (degrees), max offset error (fraction of the
diagonal, at the true face's centroid), fraction of true inliers assigned to their plane, time per
stage, peak traced memory, and the time of both stages as a ratio to a baseline measured in the same
run on the same points (a cKDTree build + 10-NN query). The growth check reports
time / (n log n) relative to the smallest size of each solid.

    /work/venv/bin/python -m benchmarks.bench_planes                 # default suite
    /work/venv/bin/python -m benchmarks.bench_planes --sizes 10000 50000 --solids box l_bracket

Writes ``benchmarks/results/planes.md`` and ``planes.json`` (atomically) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from polysim.util.atomic import atomic_write
from polysim.geometry.cloud import PointCloud
from polysim.io import load
from polysim.evaluation.planes import match_planes  # noqa: E402
from polysim.stages.planes import PlaneConfig, extract_planes
from polysim.evaluation.shapes import SOLIDS, get_solid, sample_surface
from polysim.stages.structure import structure

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("POLYSIM_SHARED_DATA", ROOT.parent / "shared" / "data"))
RESULTS = ROOT / "benchmarks" / "results"
NOISE, OUTLIERS = 0.003, 0.01


def baseline_seconds(points: np.ndarray) -> float:
    """Time of a cKDTree build + 10-NN query of every point: the unit the stage times are given in."""
    t0 = time.perf_counter()
    cKDTree(points).query(points, 11)
    return time.perf_counter() - t0


def run_stages(cloud: PointCloud, config: PlaneConfig) -> tuple[object, object, float, float]:
    t0 = time.perf_counter()
    planes = extract_planes(cloud, config)
    t1 = time.perf_counter()
    structured = structure(cloud, planes)
    t2 = time.perf_counter()
    return planes, structured, t1 - t0, t2 - t1


def peak_memory_mb(cloud: PointCloud, config: PlaneConfig) -> float:
    """Peak traced allocation of both stages (a second, traced run; tracing slows it down)."""
    tracemalloc.start()
    try:
        planes = extract_planes(cloud, config)
        structure(cloud, planes)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def evaluate(case: str, n: int, cloud: PointCloud, truth_eqs: np.ndarray | None, truth_labels: np.ndarray | None,
             config: PlaneConfig = PlaneConfig(use_file_groups=False), memory: bool = True) -> dict:
    base = baseline_seconds(cloud.points)
    planes, structured, t_planes, t_struct = run_stages(cloud, config)
    row = {
        "case": case, "n": n, "planes_found": len(planes), "planes_true": None,
        "max_angle_deg": None, "max_offset": None, "assigned": None,
        "t_planes": t_planes, "t_structure": t_struct, "t_baseline": base,
        "ratio": (t_planes + t_struct) / base, "structured_points": len(structured),
        "adjacent_pairs": int(structured.adjacency.sum() // 2),
        "peak_mb": peak_memory_mb(cloud, config) if memory else None,
    }
    if truth_eqs is not None:
        cen = np.stack([cloud.points[truth_labels == i].mean(axis=0) for i in range(len(truth_eqs))])
        best, ang, off = match_planes(truth_eqs, cen, planes.equations, cloud.diagonal)
        inl = truth_labels >= 0
        row.update(planes_true=len(truth_eqs), max_angle_deg=float(ang.max()), max_offset=float(off.max()),
                   assigned=float(np.mean(best[truth_labels[inl]] == planes.labels[inl])),
                   distinct_matches=len(set(best.tolist())))
    return row


def solid_rows(solids: list[str], sizes: list[int], memory_max: int) -> list[dict]:
    rows = []
    for n in sizes:
        for name in solids:
            truth = sample_surface(get_solid(name), n, NOISE, OUTLIERS, random_state=0)
            cloud = PointCloud(truth.points, truth.normals, name=name)  # drop the true labels
            rows.append(evaluate(name, n, cloud, truth.plane_equations, truth.plane_labels, memory=n <= memory_max))
            print(fmt_row(rows[-1]), flush=True)
    return rows


def implicit_planes(path: Path) -> np.ndarray:
    """PC93_implicit.txt rows ``[a b c d]`` (a·x+b·y+c·z+d = 0) as unit ``n·x = d`` rows, deduplicated
    up to orientation (the 14 primitives are 10 distinct planes)."""
    rows = []
    for line in path.read_text().splitlines():
        m = re.search(r"Plane,\s*\[([^\]]*)\]", line)
        if m:
            a, b, c, d = (float(v) for v in m.group(1).split())
            n = np.array([a, b, c])
            rows.append(np.r_[n, -d] / np.linalg.norm(n))
    return np.array(rows)


def real_rows() -> list[dict]:
    rows = []
    # PC93: truth = the implicit planes; labels: nearest true plane within 1e-6 of the diagonal
    cloud = load(DATA / "PC93.xyz")
    truth = implicit_planes(DATA / "PC93_implicit.txt")
    # orient each true plane by the point normals on it, then dedupe
    dist = np.abs(cloud.points @ truth[:, :3].T - truth[:, 3])
    lab = np.where(dist.min(axis=1) < 1e-6 * cloud.diagonal, dist.argmin(axis=1), -1)
    uniq = []
    for i, eq in enumerate(truth):
        sign = np.sign(np.mean(cloud.normals[dist[:, i] < 1e-6 * cloud.diagonal] @ eq[:3]))
        eq = eq * sign
        if not any(np.allclose(eq, u, atol=1e-6 * cloud.diagonal) for u in uniq):
            uniq.append(eq)
    uniq = np.array(uniq)
    dist = np.abs(cloud.points @ uniq[:, :3].T - uniq[:, 3])
    lab = np.where(dist.min(axis=1) < 1e-6 * cloud.diagonal, dist.argmin(axis=1), -1)
    rows.append(evaluate("PC93.xyz (10 distinct of 14)", len(cloud), cloud, uniq, lab, PlaneConfig()))
    # vg / bvg: truth = the file's groups (refitted, coplanar splits merged)
    for name in ("test_points.vg", "toy_data.bvg"):
        cloud = load(DATA / name)
        groups = extract_planes(cloud)
        bare = PointCloud(cloud.points, cloud.normals, name=cloud.name)
        rows.append(evaluate(f"{name} (vs file groups)", len(cloud), bare, groups.equations, groups.labels))
    # two boxes: two 50-cubes [-30,20]x[-40,10]x[0,40] and [0,50]x[-30,20]x[20,60]; the 12 outward planes
    cloud = load(DATA / "two_intersecting_boxes.ply")
    truth = []
    for axis, faces in enumerate([[(-30, -1), (20, 1), (0, -1), (50, 1)], [(-40, -1), (10, 1), (-30, -1), (20, 1)],
                                  [(0, -1), (40, 1), (20, -1), (60, 1)]]):
        for value, sign in faces:
            n = np.zeros(3)
            n[axis] = sign
            truth.append([*n, sign * value])
    truth = np.array(truth, dtype=float)
    dist = np.abs(cloud.points @ truth[:, :3].T - truth[:, 3])
    lab = np.where(dist.min(axis=1) < 1e-6 * cloud.diagonal, dist.argmin(axis=1), -1)
    rows.append(evaluate("two_intersecting_boxes.ply", len(cloud), cloud, truth, lab, PlaneConfig()))
    cloud = load(DATA / "cube.pwn")
    rows.append(evaluate("cube.pwn (no truth)", len(cloud), cloud, None, None, PlaneConfig()))
    for r in rows:
        print(fmt_row(r), flush=True)
    return rows


def fmt(v, spec: str) -> str:
    return "–" if v is None else format(v, spec)


HEADER = ("| case | n | planes found / true | max angle ° | max offset (×D) | assigned | t planes s | "
          "t structure s | baseline s | ratio | peak MB |\n|---|---|---|---|---|---|---|---|---|---|---|")


def fmt_row(r: dict) -> str:
    return (f"| {r['case']} | {r['n']} | {r['planes_found']} / {fmt(r['planes_true'], 'd')} | "
            f"{fmt(r['max_angle_deg'], '.3f')} | {fmt(r['max_offset'], '.5f')} | {fmt(r['assigned'], '.3f')} | "
            f"{r['t_planes']:.3f} | {r['t_structure']:.3f} | {r['t_baseline']:.3f} | {r['ratio']:.1f} | "
            f"{fmt(r['peak_mb'], '.0f')} |")


def growth(rows: list[dict]) -> list[dict]:
    """time / (n log n) of both stages per solid, relative to its smallest size."""
    out = []
    for case in sorted({r["case"] for r in rows}):
        rs = sorted((r for r in rows if r["case"] == case), key=lambda r: r["n"])
        if len(rs) < 2:
            continue
        unit = [(r["t_planes"] + r["t_structure"]) / (r["n"] * np.log(r["n"])) for r in rs]
        base = [r["t_baseline"] / (r["n"] * np.log(r["n"])) for r in rs]
        out.append({"case": case, "n": [r["n"] for r in rs], "relative": [u / unit[0] for u in unit],
                    "baseline_relative": [b / base[0] for b in base]})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solids", nargs="*", default=list(SOLIDS))
    ap.add_argument("--sizes", nargs="*", type=int, default=[10_000, 30_000, 50_000])
    ap.add_argument("--growth-solids", nargs="*", default=["box", "l_bracket", "stairs"])
    ap.add_argument("--growth-sizes", nargs="*", type=int, default=[10_000, 50_000, 200_000, 1_000_000])
    ap.add_argument("--memory-max", type=int, default=200_000, help="trace memory only up to this size")
    ap.add_argument("--no-real", action="store_true")
    args = ap.parse_args()
    print(HEADER)
    rows = solid_rows(args.solids, args.sizes, args.memory_max)
    extra = [n for n in args.growth_sizes if n not in args.sizes]
    rows += solid_rows([s for s in args.growth_solids], extra, args.memory_max)
    real = [] if args.no_real else real_rows()
    grow = growth(rows)
    solved = [r for r in rows if r["planes_found"] == r["planes_true"] == r.get("distinct_matches")
              and r["max_angle_deg"] < 1 and r["max_offset"] < 0.001 and r["assigned"] >= 0.95]
    lines = ["# Plane extraction + structuring benchmark", "",
             f"Test solids at {NOISE:.1%} noise and {OUTLIERS:.0%} outliers; baseline = cKDTree build + 10-NN "
             "query of the same points; ratio = (planes + structure) / baseline.", "", HEADER]
    lines += [fmt_row(r) for r in rows + real]
    lines += ["", f"Solid cases meeting every target (exact count, < 1°, < 0.1 % D, ≥ 95 % assigned): "
              f"{len(solved)} of {len(rows)}", "", "## Growth: time / (n log n), relative to the smallest size", "",
              "| solid | n | both stages | baseline |", "|---|---|---|---|"]
    for g in grow:
        lines += [f"| {g['case']} | {n} | {r:.2f} | {b:.2f} |" for n, r, b in zip(g["n"], g["relative"], g["baseline_relative"])]
    text = "\n".join(lines) + "\n"
    atomic_write(RESULTS / "planes.md", text)
    atomic_write(RESULTS / "planes.json", json.dumps({"rows": rows + real, "growth": grow}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
