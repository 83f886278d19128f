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


def corpus(quick: bool) -> list[Path]:
    """The issue's corpus: pybullet_data robot and object meshes and four /work/shared/data files."""
    import pybullet_data

    d = Path(pybullet_data.getDataPath())
    names = [
        "kuka_iiwa/meshes/link_0.stl", "kuka_iiwa/meshes/link_3.stl", "kuka_iiwa/meshes/link_5.stl",
        "kuka_iiwa/meshes/finger_tip_left.stl",
        "franka_panda/meshes/collision/link3.obj", "franka_panda/meshes/collision/hand.obj",
        "franka_panda/meshes/collision/link6.obj", "franka_panda/meshes/visual/link4.obj",
        "gripper/meshes/l_gripper_tip_scaled.stl",
        "duck_vhacd.obj", "duck.obj", "teddy_vhacd.obj", "lego/lego.obj", "objects/mug.obj",
    ]
    files = [d / n for n in names if (d / n).is_file()]
    files += [DATA / n for n in ("fandisk.off", "link0.stl", "tray_textured.obj", "cubes.off")]
    return files[:6] if quick else files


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
    ap.add_argument("--only", nargs="*", help="mesh file names to run (stems)")
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/meshes"))
    args = ap.parse_args(argv)
    from polysim.io.mesh_solid import SolidConfig, load_mesh_solid
    from polysim.stages.mesh_decompose import DecomposeConfig

    args.out.mkdir(parents=True, exist_ok=True)
    tolerances = [] if args.no_polysim else [DecomposeConfig().tolerance if t is None else t for t in args.tolerance]
    rows = []
    for path in corpus(args.quick):
        if args.only and path.stem not in args.only:
            continue
        reference = load_mesh_solid(path, SolidConfig(resolution=180, max_cells=3_000_000))
        result = {"mesh": str(path), "name": path.parent.name + "/" + path.name,
                  "watertight": bool(reference.info["watertight"]), "faces": reference.info["faces_read"]}
        for tol in tolerances:
            result[f"polysim@{tol:g}"] = score(run_tool("polysim", path, args.out, tol, args.timeout), reference)
        for thr in args.threshold:
            result[f"coacd@{thr:g}"] = score(run_tool("coacd", path, args.out, thr, args.timeout), reference)
        result["load"] = os.getloadavg()[0]
        rows.append(result)
        print(json.dumps({k: ({kk: (round(vv, 4) if isinstance(vv, float) else vv) for kk, vv in v.items() if kk != "info"}
                              if isinstance(v, dict) else v) for k, v in result.items()}), flush=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    (args.out / f"bench_meshes_{stamp}.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    print(table(rows, tolerances, args.threshold))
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


if __name__ == "__main__":
    raise SystemExit(main())
