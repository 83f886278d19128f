"""Meshes as solids, polysim vs CoACD (default settings for both) in the same run.

Each tool runs in its own child process per mesh (peak RSS is the child's own, a timeout kills it);
the parent scores both against the same reference: the mesh's winding-number solid at a finer grid
than polysim uses (``polysim.metrics.mesh_volume_iou``: exact booleans for one watertight body) and
the symmetric surface distance to the solid's boundary (``mesh_surface_distance``).

    python benchmarks/bench_meshes.py [--quick] [--tolerance 0.02 ...] [--threshold 0.05 ...] [--timeout 600]

Per mesh, every polysim tolerance and every CoACD threshold run back to back, so both see the same
machine load (recorded per row as the 1-minute load average); ``--tolerance``/``--threshold`` with
several values give the parts-fidelity curve of each tool.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path(os.environ.get("POLYSIM_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


QUICK = ["kuka_iiwa/meshes/link_0.stl", "kuka_iiwa/meshes/link_3.stl", "kuka_iiwa/meshes/link_5.stl",
         "kuka_iiwa/meshes/finger_tip_left.stl", "franka_panda/meshes/collision/link3.obj",
         "franka_panda/meshes/collision/hand.obj"]
ROBOT_DIRS = ["kuka_iiwa/meshes", "franka_panda/meshes/collision", "franka_panda/meshes/visual",
              "xarm/xarm_description/meshes/xarm6/collision", "xarm/xarm_description/meshes/xarm6/visual",
              "gripper/meshes"]
OBJECTS = ["duck_vhacd.obj", "duck.obj", "teddy2_VHACD_CHs.obj", "lego/lego.obj", "objects/mug.obj"]
SHARED = ["fandisk.off", "link0.stl", "tray_textured.obj", "cubes.off"]


def corpus(quick: bool) -> list[Path]:
    """The issue's corpus: every robot mesh in pybullet_data's kuka, franka, xarm6 and gripper folders
    (kuka's OBJ copies of its STLs left out), its object meshes, and four /work/shared/data files."""
    import pybullet_data

    d = Path(pybullet_data.getDataPath())
    if quick:
        return [d / n for n in QUICK if (d / n).is_file()]
    files = []
    for folder in ROBOT_DIRS:
        found = sorted(p for p in (d / folder).glob("*") if p.suffix.lower() in (".stl", ".obj"))
        stems = {p.stem for p in found if p.suffix.lower() == ".stl"}
        files += [p for p in found if not (p.suffix.lower() == ".obj" and p.stem in stems)]
    files += [d / n for n in OBJECTS if (d / n).is_file()]
    files += [DATA / n for n in SHARED]
    return files


CHILD = r"""
import json, resource, sys, time
import numpy as np
tool, path, out, tol = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
t = time.perf_counter()
if tool == "polysim":
    from polysim.config import Config
    from polysim.pipeline import reconstruct
    from polysim.stages.mesh_decompose import DecomposeConfig
    rec = reconstruct(path, Config(mesh=DecomposeConfig(tolerance=tol)))
    hulls = [p.vertices for p in rec.polytopes]
    info = {k: v for k, v in rec.info.get("mesh", {"path": "planes"}).items()
            if isinstance(v, (int, float, str, bool, list))}  # closed flat-faced meshes: the plane pipeline
else:
    import trimesh
    from benchmarks.peers import run_coacd
    mesh = trimesh.load(path, force="mesh", process=False)
    hulls = [np.asarray(m.vertices) for m in run_coacd(mesh, threshold=tol)]
    info = {}
seconds = time.perf_counter() - t
np.savez(out, *hulls)
peak = [l for l in open("/proc/self/status") if l.startswith("VmHWM")]  # this process's own peak
rss = int(peak[0].split()[1]) / 1024 if peak else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
use = resource.getrusage(resource.RUSAGE_SELF)  # CPU seconds, all threads: the work, whatever the load
print(json.dumps({"seconds": seconds, "cpu_s": use.ru_utime + use.ru_stime, "rss_mb": rss, "info": info}))
"""


def run_tool(tool: str, path: Path, out: Path, tolerance: float, timeout: float) -> dict:
    """Run one tool on one mesh in a child; its hulls (vertex arrays), time and peak RSS."""
    npz = out / f"{tool}_{path.stem}.npz"
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, tool, str(path), str(npz), str(tolerance)],
                              capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout {timeout:g} s"}
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1][:200]}
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    with np.load(npz) as z:
        row["hulls"] = [z[k] for k in sorted(z.files, key=lambda k: int(k.split("_")[1]))]
    return row


def score(row: dict, reference) -> dict:
    """Parts, max hull vertices/faces, IoU and surface distance against the reference solid."""
    from scipy.spatial import ConvexHull

    from polysim.evaluation.metrics import mesh_surface_distance, mesh_volume_iou

    if "error" in row:
        return {"error": row["error"]}
    hulls = row["hulls"]
    faces = [len(ConvexHull(h).simplices) for h in hulls]
    mean, worst = mesh_surface_distance(hulls, reference)
    return {"parts": len(hulls), "max_vertices": max(len(h) for h in hulls), "max_faces": max(faces),
            "iou": mesh_volume_iou(hulls, reference), "surface": mean, "surface_max": worst,
            "seconds": row["seconds"], "cpu_s": row.get("cpu_s"), "rss_mb": row["rss_mb"], "info": row.get("info", {})}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first 6 meshes only")
    ap.add_argument("--tolerance", type=float, nargs="+", default=[None],
                    help="polysim tolerances to run (default: polysim's default)")
    ap.add_argument("--threshold", type=float, nargs="*", default=[0.05],
                    help="CoACD concavity thresholds to run (default: CoACD's default 0.05; none: skip CoACD)")
    ap.add_argument("--no-polysim", action="store_true", help="CoACD only")
    ap.add_argument("--only", nargs="*", help="meshes to run: stems, or folder/file names as in the table")
    ap.add_argument("--coacd-from", type=Path, nargs="*", default=[],
                    help="earlier bench_meshes JSON files whose CoACD rows are reused instead of rerun "
                         "(CoACD is seeded, so only its time and memory would differ)")
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/meshes"))
    args = ap.parse_args(argv)
    from polysim.io.mesh_solid import SolidConfig, load_mesh_solid
    from polysim.stages.mesh_decompose import DecomposeConfig

    args.out.mkdir(parents=True, exist_ok=True)
    tolerances = [] if args.no_polysim else [DecomposeConfig().tolerance if t is None else t for t in args.tolerance]
    earlier = {(r["name"], k): v for f in args.coacd_from for r in json.loads(f.read_text())
               for k, v in r.items() if k.startswith("coacd@")}
    paths = corpus(args.quick)
    if args.only:
        names = {n: p for p in paths for n in (p.stem, f"{p.parent.name}/{p.name}")}
        unknown = [n for n in args.only if n not in names]
        if unknown:
            ap.error(f"--only: not in the corpus: {', '.join(unknown)} (give stems or folder/file names)")
        paths = [p for p in paths if p.stem in args.only or f"{p.parent.name}/{p.name}" in args.only]
    rows = []
    for path in paths:
        reference = load_mesh_solid(path, SolidConfig(resolution=180, max_cells=3_000_000))
        result = {"mesh": str(path), "name": path.parent.name + "/" + path.name,
                  "watertight": bool(reference.info["watertight"]), "faces": reference.info["faces_read"]}
        for tol in tolerances:
            result[f"polysim@{tol:g}"] = score(run_tool("polysim", path, args.out, tol, args.timeout), reference)
        for thr in args.threshold:
            key = f"coacd@{thr:g}"
            reused = earlier.get((result["name"], key))
            result[key] = (dict(reused, reused=True) if reused is not None
                           else score(run_tool("coacd", path, args.out, thr, args.timeout), reference))
        result["load"] = os.getloadavg()[0]
        rows.append(result)
        print(json.dumps({k: ({kk: (round(vv, 4) if isinstance(vv, float) else vv) for kk, vv in v.items() if kk != "info"}
                              if isinstance(v, dict) else v) for k, v in result.items()}), flush=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    (args.out / f"bench_meshes_{stamp}.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    print(table(rows, tolerances, args.threshold))
    if tolerances and args.threshold:
        print(bars(rows, f"polysim@{tolerances[0]:g}", f"coacd@{args.threshold[0]:g}"))
    if len(tolerances) + len(args.threshold) > 2:
        curve(rows, tolerances, args.threshold, args.out / "parts_vs_fidelity.png")
    return 0


def table(rows: list[dict], tolerances: list[float], thresholds: list[float]) -> str:
    """A markdown table: per mesh, each polysim tolerance and CoACD threshold."""
    tools = [f"polysim@{t:g}" for t in tolerances] + [f"coacd@{t:g}" for t in thresholds]
    head = ("| mesh | wt | tool | parts | max verts | IoU | surf dist | time s | CPU s | RSS MB |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        for tool in tools:
            s = r.get(tool, {})
            if "error" in s:
                lines.append(f"| {r['name']} | {'y' if r['watertight'] else 'n'} | {tool} | {s['error']} ||||||||")
                continue
            lines.append(f"| {r['name']} | {'y' if r['watertight'] else 'n'} | {tool} | {s['parts']} | {s['max_vertices']} | "
                         f"{s['iou']:.3f} | {s['surface']:.4f} | {s['seconds']:.1f} | {s['cpu_s'] or 0:.1f} | {s['rss_mb']:.0f} |")
    return "\n".join(lines)


def bars(rows: list[dict], ours: str, peer: str) -> str:
    """Issue 16's judged bars for one polysim and one CoACD setting, over the meshes both finished."""
    both = [r for r in rows if "error" not in r.get(ours, {"error": 1}) and "error" not in r.get(peer, {"error": 1})]
    failed = [r["name"] for r in rows if "error" in r.get(ours, {"error": 1})]
    lines = [f"### Bars: {ours} against {peer} on the {len(both)} meshes both finished"
             + (f" (polysim failed on {', '.join(failed)})" if failed else "")]
    tight = [r for r in both if r["watertight"]]
    iou_ok = [r for r in tight if r[ours]["iou"] >= max(r[peer]["iou"] - 0.01, 0.9)]
    lines.append(f"- watertight, IoU >= CoACD - 0.01 and >= 0.9: {len(iou_ok)}/{len(tight)}"
                 + "".join(f"; miss {r['name']} {r[ours]['iou']:.3f} vs {r[peer]['iou']:.3f}"
                           for r in tight if r not in iou_ok))
    open_ = [r for r in both if not r["watertight"]]
    dist_ok = [r for r in open_ if r[ours]["surface"] <= r[peer]["surface"]]
    lines.append(f"- not watertight, surface distance <= CoACD's: {len(dist_ok)}/{len(open_)}"
                 + "".join(f"; miss {r['name']} {r[ours]['surface']:.4f} vs {r[peer]['surface']:.4f}"
                           for r in open_ if r not in dist_ok))
    fewer = [r for r in both if r[ours]["parts"] <= r[peer]["parts"]]
    lines.append(f"- parts <= CoACD's: {len(fewer)}/{len(both)} = {len(fewer) / max(len(both), 1):.0%} (bar 80%)"
                 + "".join(f"; more on {r['name']} {r[ours]['parts']} vs {r[peer]['parts']}"
                           for r in both if r not in fewer))
    within = [r for r in rows if "error" not in r.get(ours, {"error": 1})
              and r[ours]["max_vertices"] <= 64 and r[ours]["max_faces"] <= 255]
    lines.append(f"- polysim hulls within 64 vertices and 255 faces: {len(within)}/{len(rows) - len(failed)}")
    for unit in ("cpu_s", "seconds"):
        a = np.median([r[ours][unit] for r in both]) if both else float("nan")
        b = np.median([r[peer][unit] for r in both]) if both else float("nan")
        lines.append(f"- median {unit}: polysim {a:.1f}, CoACD {b:.1f} (ratio {a / b:.2f})")
    lines.append(f"- peak RSS: polysim max {max((r[ours]['rss_mb'] for r in both), default=0):.0f} MB, "
                 f"CoACD max {max((r[peer]['rss_mb'] for r in both), default=0):.0f} MB")
    if any(r[peer].get("reused") for r in both):
        lines.append("- CoACD rows reused from an earlier run (--coacd-from): times are from that run's load")
    return "\n".join(lines)


def curve(rows: list[dict], tolerances: list[float], thresholds: list[float], out: Path) -> None:
    """Parts against fidelity, one point per setting (median over the meshes every setting finished)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tools = {"polysim (tolerance)": [f"polysim@{t:g}" for t in tolerances],
             "CoACD (threshold)": [f"coacd@{t:g}" for t in thresholds]}
    keys = [k for ks in tools.values() for k in ks]
    done = [r for r in rows if all("error" not in r.get(k, {"error": 1}) for k in keys)]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for label, ks in tools.items():
        parts = [np.median([r[k]["parts"] for r in done]) for k in ks]
        iou = [np.median([r[k]["iou"] for r in done]) for k in ks]
        dist = [np.median([r[k]["surface"] for r in done]) for k in ks]
        for a, y in zip(ax, (iou, dist)):
            a.plot(parts, y, "o-", label=label)
            for x, yy, k in zip(parts, y, ks):
                a.annotate(k.split("@")[1], (x, yy), fontsize=7)
    ax[0].set_ylabel("median volume IoU")
    ax[1].set_ylabel("median surface distance (fraction of diagonal)")
    for a in ax:
        a.set_xlabel("median parts")
        a.legend()
    fig.suptitle(f"parts against fidelity on {len(done)} meshes")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
