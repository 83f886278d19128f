"""The benchmark: polysim and its peers on the same clouds, one command, one report.

    python -m benchmarks.run [--quick] [--out DIR] [--methods M1,M2] [--cases PATTERN ...] [--jobs 1]

Every (case, method) runs in its own Python subprocess (``--worker``) so that its peak memory is
that process's ``ru_maxrss`` and a crash or timeout of one method cannot take the run down. Each
subprocess is limited to ``--threads`` BLAS/OpenMP/numba threads (1 by default, the same for every
method: the machine is shared and thread oversubscription made screened Poisson 10x slower).
Results land in ``DIR/runs/*.json``; ``benchmarks/report.py`` turns them into ``report.md``,
``results.json`` and the PNG plots. Seeds come from the case ids, so a rerun gives the same numbers
(times and memory within noise).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
from benchmarks import cases as cases_mod  # noqa: E402

DEFAULT_OUT = HERE / "results"
POLYSIM_METHODS = ("polysim-ea", "polysim-exact")
PEER_METHODS = ("coacd-poisson", "coacd-exact", "vhacd")
DEFAULT_METHODS = POLYSIM_METHODS + PEER_METHODS
QUICK_METHODS = ("polysim-ea", "polysim-exact", "coacd-exact", "vhacd")
#: ``polysim-auto`` is polysim's default (``Config.solver = "auto"``: the EA or the exact solver by plane
#: count); on the judged solids it is the EA run again, so it runs only when asked for.
ALL_METHODS = DEFAULT_METHODS + ("polysim-auto", "oracle")
#: The exact solver is rerun with this seed on the judged cases: issue 9 asks "same result for any seed".
DETERMINISM_SEED = 1
SURFACE_SAMPLES = 5000  # per direction, for the symmetric surface distance (20000 changed no digit shown)
FIT_SAMPLES = 10000  # input points used for the cloud-to-parts fit


# ---------------------------------------------------------------------- the plan
def method_seed(method: str) -> tuple[str, int]:
    """``"polysim-exact@seed1"`` -> ("polysim-exact", 1); plain names run with seed 0."""
    name, _, seed = method.partition("@seed")
    return name, int(seed or 0)


def plan(cases: list, methods: list[str]) -> list[tuple]:
    """(case, method) pairs: polysim everywhere, peers on the judged and real cases (their cost is
    minutes per cloud; the judged configuration is where issue 5 compares against them), and the
    exact solver's determinism rerun on the judged cases."""
    pairs = []
    for case in cases:
        for method in methods:
            if method in PEER_METHODS or method == "oracle":
                if case.group in ("scaling", "unoriented", "frontier") or not (case.judged or case.group in ("real", "sampled")):
                    continue
                if case.group == "sampled" and not case.normals:  # the peers run on the mesh: once per file
                    continue
            pairs.append((case, method))
        if "polysim-exact" in methods and case.judged:
            pairs.append((case, f"polysim-exact@seed{DETERMINISM_SEED}"))
    return sorted(pairs, key=priority)


def priority(pair: tuple) -> tuple:
    """Run order: everything the targets are judged on first, then the grid; the peers (minutes
    per cloud) and the largest clouds last, so a ``--budget`` cuts the least informative runs."""
    case, method = pair
    peer = method_seed(method)[0] in PEER_METHODS
    if case.group in ("scaling", "unoriented"):
        rank = 4 if case.n_points <= 100_000 else (6 if case.n_points <= 300_000 else 8)
    elif peer:
        rank = 3 if method != "coacd-poisson" else (5 if case.judged else 7)
    else:
        rank = 0 if case.judged else {"real": 1, "sampled": 1, "base": 2, "noise": 3, "frontier": 2, "size": 4}[case.group]
    return (rank, case.group == "real" and peer, case.n_points if case.group in ("scaling", "unoriented") else 0)


def run_file(out: Path, case, method: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", f"{case.id}__{method}")
    return out / "runs" / f"{safe}.json"


def write_json(path: Path, data) -> None:
    """Atomic JSON write (temp file in the same folder, then ``os.replace``)."""
    from polysim.util.atomic import atomic_write

    atomic_write(path, (json.dumps(data, indent=1, sort_keys=True, allow_nan=True) + "\n").encode())


def launch(case, method: str, out: Path, timeout: float, threads: int, check: bool, against: bool = False) -> dict:
    """Run one (case, method) in a subprocess; its record (or a failure record) is returned."""
    dest = run_file(out, case, method)
    log = dest.with_suffix(".log")
    spec = {"case": case.to_dict(), "method": method, "check": check, "against": against}
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(HERE.parent), os.environ.get("PYTHONPATH")) if p))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = str(threads)
    dest.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        try:
            proc = subprocess.run([sys.executable, "-m", "benchmarks.run", "--worker", json.dumps(spec), str(dest)],
                                  stdout=fh, stderr=subprocess.STDOUT, env=env, timeout=timeout)
            status = None if proc.returncode == 0 else f"worker exited with code {proc.returncode}"
        except subprocess.TimeoutExpired:
            status = f"timeout after {timeout:.0f} s"
    if status is None and dest.exists():
        return json.loads(dest.read_text())
    record = base_record(case, method)
    record.update(status="error", error=status or "worker wrote no result", time_total=time.perf_counter() - t0)
    write_json(dest, record)
    return record


# ---------------------------------------------------------------------- the worker
def base_record(case, method: str) -> dict:
    """Every column of a run, empty (``report.COLUMNS`` is exactly these keys)."""
    name, seed = method_seed(method)
    return {
        "case": case.id, "group": case.group, "method": method, "base_method": name, "seed": seed,
        "solid": case.solid, "file": case.path, "n_points": case.n_points, "noise": case.noise,
        "outliers": case.outliers, "judged": case.judged, "true_parts": case.true_parts,
        "parts": None, "exact_count": None, "iou": None, "dist_mean": None, "dist_p95": None,
        "fit_median": None, "fit_p95": None, "convex_ok": None, "drop_ok": None, "check_failures": None,
        "fid_mean": None, "fid_p95": None, "fid_empty_p95": None, "fid_coverage": None, "fid_volume_iou": None,
        "fid_mesh_iou": None, "fid_ok": None, "fid_failures": None, "against_ok": None, "against_failures": None,
        "stages": {}, "time_total": None, "rss_base_mb": None, "rss_peak_mb": None,
        "result_hash": None, "extra": {}, "status": "pending", "error": None,
    }


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def _polysim(built, solver: str, seed: int):
    from polysim.pipeline import Config, reconstruct
    from polysim.util.progress import Progress

    log = io.StringIO()
    progress = Progress(quiet=False, stream=log)
    rec = reconstruct(built.cloud, Config(solver=solver), seed=seed, progress=progress)
    extra = {"planes": int(len(rec.planes.equations)), "curved": rec.info.get("curved"), "solver": rec.info.get("solver")}
    if rec.info.get("solver") == "exact":
        found = re.findall(r"(\d+) BSP cells, (\d+) cells \((\d+) inside\), (\d+) candidates", log.getvalue())
        sums = [sum(int(f[i]) for f in found) for i in range(4)]
        extra.update(zip(("bsp_cells", "cells", "inside_cells", "candidates"), sums), problems=len(found),
                     greedy_fallbacks=log.getvalue().count("GREEDY FALLBACK"))
    digest = hashlib.sha256(rec.to_json().encode()).hexdigest()[:16]
    return rec.meshes(), dict(rec.timings), extra, digest


def _peer(built, method: str):
    from benchmarks import peers

    stages: dict[str, float] = {}
    if method == "coacd-exact":
        if built.exact_mesh is None:
            return None, stages, {"skipped": "no exact ground-truth mesh"}, None
        mesh = built.exact_mesh
    else:
        if built.cloud.normals is None:
            return None, stages, {"skipped": "the cloud has no normals for Poisson"}, None
        t0 = time.perf_counter()
        mesh = peers.poisson_mesh(built.cloud.points, built.cloud.normals)
        stages["poisson"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    parts = peers.run_vhacd(mesh) if method == "vhacd" else peers.run_coacd(mesh)
    stages["vhacd" if method == "vhacd" else "coacd"] = time.perf_counter() - t0
    return parts, stages, {"input_faces": int(len(mesh.faces))}, None


def _oracle(built):
    """The true parts themselves: proves the scoring machinery (IoU 1, distance 0, true count)."""
    if built.reference is None:
        return None, {}, {"skipped": "no ground truth"}, None
    parts = [p.mesh() if hasattr(p, "mesh") else p for p in built.reference]
    return parts, {"oracle": 0.0}, {}, None


_PREIMPORT = {
    "polysim": ("polysim.pipeline", "polysim.stages.planes", "polysim.stages.structure", "polysim.stages.clustering", "polysim.solvers.exact"),
    "coacd-poisson": ("coacd", "pymeshlab"), "coacd-exact": ("coacd",), "vhacd": ("pybullet", "pymeshlab"),
    "oracle": (),
}


def score(record: dict, parts: list, built) -> None:
    """Fill the quality columns of ``record`` from ``parts`` (convex meshes) and the ground truth."""
    import numpy as np
    import trimesh

    from polysim.evaluation.metrics import surface_distance, volume_iou
    from polysim.geometry.polytope import union_mesh

    record["parts"] = len(parts)
    if built.solid is not None and parts:  # a mesh's winding-number solid: on its grid unless watertight
        from polysim.evaluation.metrics import mesh_surface_distance, mesh_volume_iou

        hulls = [np.asarray(p.vertices, dtype=np.float64) for p in parts]
        record["iou"] = mesh_volume_iou(hulls, built.solid)
        record["dist_mean"], record["extra"]["dist_max"] = mesh_surface_distance(hulls, built.solid, SURFACE_SAMPLES)
    if built.case.true_parts is not None:
        record["exact_count"] = len(parts) == built.case.true_parts
    if built.reference is not None and parts:
        record["iou"] = volume_iou(parts, built.reference)
        record["dist_mean"], record["dist_p95"] = surface_distance(parts, built.reference, SURFACE_SAMPLES, 0)
    if parts:
        pts = built.cloud.points[:: max(1, len(built.cloud) // FIT_SAMPLES)]
        _, dist, _ = trimesh.proximity.ProximityQuery(union_mesh(parts)).on_surface(pts)
        dist = dist / built.cloud.diagonal
        record["fit_median"], record["fit_p95"] = float(np.median(dist)), float(np.percentile(dist, 95))


def fidelity(record: dict, parts: list, built) -> None:
    """The fidelity columns: ``polysim.checks.fidelity.measure`` of the parts against the cloud the
    method was given (prepared as ``polysim reconstruct`` prepares it), for every method alike."""
    from polysim.checks.fidelity import measure
    from polysim.io import prepare_cloud

    try:
        fid = measure(parts, prepare_cloud(built.cloud))
    except Exception as exc:  # a peer's odd hull must not lose the run's other numbers
        record["extra"]["fidelity"] = f"failed: {type(exc).__name__}: {exc}"
        return
    record.update(fid_mean=fid.input_to_parts.mean, fid_p95=fid.input_to_parts.p95,
                  fid_empty_p95=fid.parts_to_input.p95, fid_coverage=fid.coverage,
                  fid_volume_iou=fid.volume_iou, fid_mesh_iou=fid.mesh_iou, fid_ok=fid.passed,
                  fid_failures=list(fid.failures))


def check_against(record: dict, parts: list, built) -> None:
    """``polysim check ASSET --against INPUT`` (the full check) on the MJCF and GLB written from the
    parts, against the input file (real cases) or the cloud written as PLY (synthetic cases)."""
    from exporters import export
    from polysim.checks import check_asset
    from polysim.io import save_ply

    with tempfile.TemporaryDirectory(prefix="polysim-against-") as tmp:
        if built.case.path is not None:
            source = cases_mod.DATA_DIR / built.case.path
        else:
            source = Path(tmp) / f"{built.case.id}.ply"
            save_ply(source, built.cloud.points, built.cloud.normals)
        written = export(parts, Path(tmp) / "out", "asset", formats=("mjcf", "gltf"))
        problems = []
        for key in ("mjcf", "gltf"):
            report = check_asset(written[key], against=source)
            problems += [f"{key}: {p}" for p in report.problems()]
    record["against_ok"] = not problems
    record["against_failures"] = problems


def physics(record: dict, parts: list) -> None:
    """Convexity report and drop tests (``polysim.checks.quick_check``), when that module is there."""
    try:
        from polysim.checks import quick_check
    except ImportError as exc:
        record["extra"]["check"] = f"unavailable: {exc}"
        return
    try:
        rep = quick_check(parts)
    except Exception as exc:  # a peer's odd hull must not lose the run's other numbers
        record["extra"]["check"] = f"failed: {type(exc).__name__}: {exc}"
        return
    record["convex_ok"] = all(p.passed for p in rep.parts) and not rep.issues
    record["drop_ok"] = all(d.passed for d in rep.drops)
    record["check_failures"] = sum(not p.passed for p in rep.parts) + sum(not d.passed for d in rep.drops)


def worker(spec: dict, dest: Path) -> int:
    """Build the case, run the method once, score it, write the record. Always writes a record."""
    import importlib

    case = cases_mod.Case(**spec["case"])
    method = spec["method"]
    name, seed = method_seed(method)
    record = base_record(case, method)
    try:
        for module in _PREIMPORT["polysim" if name.startswith("polysim") else name]:
            importlib.import_module(module)
        built = cases_mod.build_case(case)
        record["n_points"] = len(built.cloud)
        record["rss_base_mb"] = _rss_mb()
        t0 = time.perf_counter()
        if name.startswith("polysim-"):
            parts, stages, extra, digest = _polysim(built, name.removeprefix("polysim-"), seed)
        elif name == "oracle":
            parts, stages, extra, digest = _oracle(built)
        elif name in PEER_METHODS:
            parts, stages, extra, digest = _peer(built, name)
        else:
            raise ValueError(f"unknown method {name!r}; valid: {', '.join(ALL_METHODS)}")
        record["time_total"] = time.perf_counter() - t0
        record["rss_peak_mb"] = _rss_mb()
        record.update(stages=stages, extra=extra, result_hash=digest)
        if parts is None:
            record["status"] = "skipped"
        else:
            score(record, parts, built)
            if parts:
                fidelity(record, parts, built)
            if spec.get("check", True) and parts:
                physics(record, parts)
            if spec.get("against") and parts:
                check_against(record, parts, built)
            record["status"] = "ok"
    except Exception as exc:
        record["status"] = "error"
        record["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        traceback.print_exc()
    write_json(dest, record)
    return 0


# ---------------------------------------------------------------------- main
def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a few small cases (CI; under 3 minutes)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="report folder (default benchmarks/results)")
    ap.add_argument("--methods", default=None,
                    help=f"comma-separated, from {', '.join(ALL_METHODS)} (default: {','.join(DEFAULT_METHODS)}; "
                         f"--quick: {','.join(QUICK_METHODS)})")
    ap.add_argument("--cases", nargs="*", default=None,
                    help="only cases whose id contains one of these strings, or whose group is one of "
                         "base/size/real/frontier/scaling")
    ap.add_argument("--jobs", type=int, default=1, help="subprocesses at once (timings are cleanest at 1)")
    ap.add_argument("--threads", type=int, default=1, help="BLAS/OpenMP/numba threads per subprocess")
    ap.add_argument("--timeout", type=float, default=None, help="seconds per run (default 1200; --quick 240)")
    ap.add_argument("--budget", type=float, default=None,
                    help="minutes after which no new run starts (the rest are reported as not run)")
    ap.add_argument("--resume", action="store_true", help="keep finished runs found in OUT/runs")
    ap.add_argument("--snapshot", nargs="?", const="HEAD", default=None, metavar="REV",
                    help="measure a commit (default HEAD; git archive in a temp folder), not the working tree")
    ap.add_argument("--no-check", action="store_true", help="skip the MuJoCo convexity and drop tests")
    ap.add_argument("--check-against", action="store_true",
                    help="also run the full `polysim check --against INPUT` on the MJCF and GLB of every output")
    ap.add_argument("--worker", nargs=2, metavar=("SPEC", "DEST"), help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def run_snapshot(argv: list[str], rev: str, out: Path) -> int:
    """Rerun this command on ``git archive REV`` in a temp folder (first on PYTHONPATH), so that
    uncommitted edits in the shared working tree cannot change the numbers mid-run."""
    import tarfile

    repo = HERE.parent
    commit = subprocess.run(["git", "rev-parse", "--short", rev], cwd=repo, capture_output=True, text=True,
                            check=True).stdout.strip()
    archive = subprocess.run(["git", "archive", commit], cwd=repo, capture_output=True, check=True).stdout
    with tempfile.TemporaryDirectory(prefix="polysim-bench-") as snap:
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(snap, filter="data")
        env = dict(os.environ, POLYSIM_SHARED_DATA=str(cases_mod.DATA_DIR), POLYSIM_BENCH_SOURCE=f"commit {commit}",
                   POLYSIM_BENCH_COMMAND="python -m benchmarks.run " + " ".join(argv),
                   PYTHONPATH=os.pathsep.join(p for p in (snap, os.environ.get("PYTHONPATH")) if p))
        rest = [a for i, a in enumerate(argv) if not a.startswith("--snapshot")
                and not (i and argv[i - 1] == "--snapshot" and a == rev)]
        cmd = [sys.executable, "-m", "benchmarks.run", *rest, "--out", str(Path(out).resolve())]
        return subprocess.run(cmd, env=env, cwd=snap).returncode


def _source() -> str:
    """What code is measured: a snapshot's commit, or the working tree (and whether it is dirty)."""
    if os.environ.get("POLYSIM_BENCH_SOURCE"):
        return os.environ["POLYSIM_BENCH_SOURCE"]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True,
                                text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "polysim", "exporters"], cwd=HERE.parent,
                               capture_output=True, text=True).stdout.strip()
    except OSError:
        return "working tree"
    return f"working tree at {commit}" + (" with uncommitted changes to polysim/exporters" if dirty else "")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse(argv)
    if args.worker:
        return worker(json.loads(args.worker[0]), Path(args.worker[1]))
    if args.snapshot:
        return run_snapshot(argv, args.snapshot, args.out.resolve())
    methods = args.methods.split(",") if args.methods else list(QUICK_METHODS if args.quick else DEFAULT_METHODS)
    unknown = [m for m in methods if method_seed(m)[0] not in ALL_METHODS]
    if unknown:
        print(f"run.py: unknown method(s) {', '.join(unknown)}; valid: {', '.join(ALL_METHODS)}", file=sys.stderr)
        return 2
    selected = cases_mod.select(cases_mod.all_cases(args.quick), args.cases)
    if not selected:
        print("run.py: no case matches --cases", file=sys.stderr)
        return 2
    pairs = plan(selected, methods)
    timeout = args.timeout or (240.0 if args.quick else 1200.0)
    out = args.out.resolve()
    t_start = time.perf_counter()
    load_start = os.getloadavg()[1]
    print(f"benchmark: {len(selected)} cases, {len(pairs)} runs -> {out}", file=sys.stderr, flush=True)

    def one(item):
        i, (case, method) = item
        dest = run_file(out, case, method)
        if args.resume and dest.exists():
            record = json.loads(dest.read_text())
            if record.get("status") in ("ok", "skipped"):
                return record
        if args.budget and time.perf_counter() - t_start > 60.0 * args.budget:
            record = base_record(case, method)
            record.update(status="not-run", error=f"not started: --budget {args.budget:g} min reached")
            write_json(dest, record)
            return record
        record = launch(case, method, out, timeout, args.threads, not args.no_check, args.check_against)
        iou = record.get("iou")
        print(f"[{i + 1}/{len(pairs)}] {case.id} {method}: {record['status']}"
              f" parts={record.get('parts')}/{case.true_parts} iou={'-' if iou is None else f'{iou:.3f}'}"
              f" t={record.get('time_total') or 0:.1f}s" + (f" ({record['error']})" if record.get("error") else ""),
              file=sys.stderr, flush=True)
        return record

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        records = list(pool.map(one, enumerate(pairs)))
    from benchmarks import report

    command = os.environ.get("POLYSIM_BENCH_COMMAND") or "python -m benchmarks.run " + " ".join(argv)
    meta = {"command": command, "source": _source(),
            "quick": args.quick, "methods": methods, "jobs": args.jobs, "threads": args.threads,
            "wall_seconds": time.perf_counter() - t_start,
            "load_average": [round(load_start, 1), round(os.getloadavg()[1], 1)]}  # 5-min, start and end
    paths = report.write_report(records, out, meta)
    print("report: " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
