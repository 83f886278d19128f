"""Big clouds through ``polysim.reconstruct``: 1M and 5M points complete, with peak memory.

Per size, one child process generates the scan (a test solid under a random rigid motion, 0.3%
noise, 1% outliers) into a temporary ``.npy``; a second, fresh child loads it and runs
``polysim.reconstruct`` on it, and reports its own peak RSS (``ru_maxrss``: the cloud in memory plus
everything reconstruct allocated), the time per stage, the part count, the volume IoU against the
true solid and what downsampling did (``cloud.meta["downsample"]`` of the result, when the pipeline
downsamples). A 30k-point scan of the same solid, run the same way, is the baseline: times are
reported as ratios to it. Issue 10's target: 1M points complete with peak memory <= 4 GB.

    /work/venv/bin/python -m benchmarks.bench_reliability                       # 1M and 5M
    /work/venv/bin/python -m benchmarks.bench_reliability --sizes 1000000 --solid house
    /work/venv/bin/python -m benchmarks.bench_reliability --downsample 100000   # downsample first
                                                       # (polysim.io.downsample), for a pipeline that does not

Writes ``benchmarks/results/reliability.md`` and ``reliability.json`` (atomically), prints the table.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
NOISE, OUTLIERS, BASELINE_POINTS, MEMORY_LIMIT_GB = 0.003, 0.01, 30_000, 4.0


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def _solid(name: str, seed: int):
    from polysim.evaluation.shapes import get_solid, random_rigid_transform

    solid = get_solid(name)
    return solid.transformed(random_rigid_transform(seed, size=solid.diagonal))


def child_generate(solid: str, n: int, seed: int, path: str) -> None:
    """Write the scan as an (n, 6) float64 ``.npy`` (points, outward normals)."""
    from polysim.evaluation.shapes import sample_surface

    cloud = sample_surface(_solid(solid, seed), n, noise=NOISE, outliers=OUTLIERS, random_state=seed)
    np.save(path, np.hstack([cloud.points, cloud.normals]))


def child_run(solid: str, seed: int, path: str, downsample_to: int | None) -> dict:
    """Load the scan, reconstruct, judge; everything this process allocated counts in its peak."""
    import polysim
    from polysim.geometry.cloud import PointCloud
    from polysim.evaluation.metrics import volume_iou

    table = np.load(path)
    cloud = PointCloud(table[:, :3], table[:, 3:], name=f"{solid}_{len(table)}")
    del table
    rss_loaded = _peak_gb()
    info = None
    t0 = time.perf_counter()
    if downsample_to:
        from polysim.io.downsample import downsample

        cloud, info = downsample(cloud, downsample_to, random_state=seed)
    t_down = time.perf_counter() - t0
    result = polysim.reconstruct(cloud, seed=seed)
    total = time.perf_counter() - t0
    info = info or (result.cloud.meta.get("downsample") if result.cloud is not None else None)
    stages = {k: round(v, 3) for k, v in result.timings.items() if "." not in k}
    if downsample_to:
        stages = {"downsample": round(t_down, 3), **stages}
    return {
        "parts": len(result.polytopes), "true_parts": _solid(solid, seed).part_count,
        "iou": volume_iou(result.meshes(), _solid(solid, seed)), "time_total": total, "stages": stages,
        "downsample": info, "rss_loaded_gb": rss_loaded, "rss_peak_gb": _peak_gb(),
    }


def measure(solid: str, n: int, seed: int, downsample_to: int | None, folder: Path) -> dict:
    """Generate and run one size in two fresh processes; a failure is recorded, not raised."""
    path = folder / f"{solid}_{n}.npy"
    me = [sys.executable, str(Path(__file__).resolve())]
    gen = subprocess.run([*me, "--child-generate", solid, str(n), str(seed), str(path)], capture_output=True, text=True)
    record = {"solid": solid, "n_points": n, "seed": seed, "pre_downsample": downsample_to}
    if gen.returncode != 0:
        return {**record, "status": "error", "error": gen.stderr.strip().splitlines()[-1:]}
    args = [*me, "--child-run", solid, str(seed), str(path), str(downsample_to or 0)]
    t0 = time.perf_counter()
    run = subprocess.run(args, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    path.unlink(missing_ok=True)
    if run.returncode != 0:
        lines = (run.stderr or run.stdout).strip().splitlines()
        return {**record, "status": "error", "error": lines[-1] if lines else f"exit {run.returncode}", "wall": wall}
    return {**record, "status": "ok", "wall": wall, **json.loads(run.stdout.strip().splitlines()[-1])}


def report(records: list[dict], baseline: dict) -> str:
    base = baseline.get("time_total")
    lines = [
        "# Big clouds through polysim.reconstruct",
        "",
        f"Solid `{baseline['solid']}` under a random rigid motion, noise {NOISE:.1%} of the diagonal, "
        f"{OUTLIERS:.0%} outliers. Each size runs in a fresh process; peak = that process's `ru_maxrss` "
        f"(cloud loaded + reconstruct). Time ratio = time / time of the {BASELINE_POINTS}-point baseline "
        f"run the same way ({base:.2f} s here)." if base else "Baseline failed.",
        "",
        "| points | status | parts (true) | IoU | time s | × baseline | peak GB | ≤ 4 GB | downsampled to | stages (s) |",
        "|---:|---|---|---:|---:|---:|---:|---|---:|---|",
    ]
    for r in [baseline, *records]:
        if r["status"] != "ok":
            lines.append(f"| {r['n_points']:,} | error: {r['error']} | | | | | | | | |")
            continue
        down = r.get("downsample") or {}
        ratio = r["time_total"] / base if base else float("nan")
        within = "yes" if r["rss_peak_gb"] <= MEMORY_LIMIT_GB else "**no**"
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r["stages"].items())
        lines.append(
            f"| {r['n_points']:,} | ok | {r['parts']} ({r['true_parts']}) | {r['iou']:.3f} | {r['time_total']:.1f} | "
            f"{ratio:.1f} | {r['rss_peak_gb']:.2f} | {within} | {down.get('output_points', '–')} | {stages} |"
        )
    one_m = [r for r in records if r["n_points"] == 1_000_000 and r["status"] == "ok"]
    if one_m:
        ok = one_m[0]["rss_peak_gb"] <= MEMORY_LIMIT_GB
        lines += ["", f"Target (issue 10): 1M points complete with peak memory ≤ {MEMORY_LIMIT_GB:g} GB: "
                      f"**{'pass' if ok else 'fail'}** ({one_m[0]['rss_peak_gb']:.2f} GB)."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 5_000_000])
    p.add_argument("--solid", default="l_bracket")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--downsample", type=int, help="downsample to this many points before reconstruct")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        baseline = measure(args.solid, BASELINE_POINTS, args.seed, None, Path(tmp))
        print(f"baseline {BASELINE_POINTS}: {baseline.get('time_total', baseline.get('error'))}", flush=True)
        records = []
        for n in args.sizes:
            records.append(measure(args.solid, n, args.seed, args.downsample, Path(tmp)))
            print(json.dumps(records[-1]), flush=True)
    from polysim.io import atomic_write

    args.out.mkdir(parents=True, exist_ok=True)
    text = report(records, baseline)
    atomic_write(args.out / "reliability.md", text.encode())
    atomic_write(args.out / "reliability.json", (json.dumps({"baseline": baseline, "runs": records}, indent=1) + "\n").encode())
    print(text)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child-generate":
        child_generate(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
    elif len(sys.argv) > 1 and sys.argv[1] == "--child-run":
        out = child_run(sys.argv[2], int(sys.argv[3]), sys.argv[4], int(sys.argv[5]) or None)
        print(json.dumps(out))
    else:
        sys.exit(main())
