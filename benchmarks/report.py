"""The benchmark report: ``report.md``, ``results.json`` and PNG plots from the run records.

Targets of issues 5 and 9 are evaluated here and shown as pass/fail rows (never dropped when they
fail). ``python -m benchmarks.report [DIR]`` rebuilds the report from ``DIR/runs/*.json`` without
rerunning anything; ``python -m benchmarks.report --compare DIR_A DIR_B`` checks that two runs agree
(quality columns exactly, times and memory as ratios).
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
from pathlib import Path
from statistics import mean, median

import numpy as np

from polysim.util.atomic import atomic_write

#: Every column of a run record (``results.json`` has all of them on every run; None = not applicable).
COLUMNS = (
    "case", "group", "method", "base_method", "seed", "solid", "file", "n_points", "noise", "outliers",
    "judged", "true_parts", "parts", "exact_count", "iou", "dist_mean", "dist_p95", "fit_median", "fit_p95",
    "convex_ok", "drop_ok", "check_failures", "fid_mean", "fid_p95", "fid_empty_p95", "fid_coverage",
    "fid_volume_iou", "fid_mesh_iou", "fid_ok", "fid_failures", "against_ok", "against_failures", "stages", "time_total", "rss_base_mb", "rss_peak_mb",
    "result_hash", "extra", "status", "error",
)
POLYSIM = ("polysim-ea", "polysim-exact", "polysim-auto")
PEERS = ("coacd-poisson", "coacd-exact", "vhacd")
IOU_MIN, IOU_MEAN, DIST_MAX, COUNT_RATE, MEDIAN_SECONDS = 0.95, 0.97, 0.003, 0.90, 10.0
SAME_IOU, SAME_DIST = 1e-4, 1e-5  # "same result" across seeds: IoU and distance (fraction of diagonal)
IOU_TIE = 1e-3  # "IoU at least as good as the EA's" allows this much float noise
#: Real files and the part counts issue 5 asks for (IoU only where a reference exists).
REAL_TARGETS = {"test_points.vg": (3, True), "PC93.xyz": (3, False), "two_intersecting_boxes.ply": (2, False)}
#: Stages in pipeline order (polysim, then the peers' steps), for tables and plots.
STAGE_ORDER = ("load", "planes", "structure", "clustering", "volume", "polytopes", "filter", "poisson", "coacd",
               "vhacd", "oracle")
#: Why a stage grows faster than n log n, where a profile explained it (shown for flagged stages).
STAGE_NOTES = {
    "structure": "80% of it is the k-NN graph of all n input points (cKDTree, k = 11; cProfile at 1M "
                 "points). That is n log n: profiled alone, 100k -> 1M points costs 8.9x (n log n predicts "
                 "12x), so the excess measured here is contention between concurrent 0.7 GB runs on the "
                 "shared machine, not the algorithm. The planes stage builds its own k-NN on a subsample; "
                 "reusing one graph would save most of this stage",
}


# ---------------------------------------------------------------------- helpers
def _ok(records, method, **where):
    return [r for r in records if r["method"] == method and r["status"] == "ok"
            and all(r.get(k) == v for k, v in where.items())]


def _fmt(v, spec=".3f", none="–"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return none
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec)


def _pct(v):
    return _fmt(None if v is None else 100 * v, ".2f")


def _pf(flag):
    return "–" if flag is None else ("**pass**" if flag else "**FAIL**")


def _table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(out)


def top_stages(stages: dict) -> dict:
    """Top-level stages only (``clustering.affinity`` is inside ``clustering``)."""
    return {k: v for k, v in stages.items() if "." not in k}


# ---------------------------------------------------------------------- summaries
def summary(records, method, judged_only=True) -> dict:
    """Headline numbers of one method: over its judged synthetic cases, or every case it ran."""
    mine = [r for r in records if r["method"] == method and r["group"] != "scaling"
            and (r["judged"] or not judged_only)]
    ok = [r for r in mine if r["status"] == "ok"]
    counted = [r for r in mine if r["true_parts"] is not None and r["status"] != "skipped"]
    ious = [r["iou"] for r in ok if r["iou"] is not None]
    dists = [r["dist_mean"] for r in ok if r["dist_mean"] is not None]
    times = [r["time_total"] for r in ok if r["time_total"] is not None]
    not_run = sum(r["status"] == "not-run" for r in mine)
    mine = [r for r in mine if r["status"] != "not-run"]
    return {
        "method": method, "cases": len([r for r in mine if r["status"] != "skipped"]), "not_run": not_run,
        "errors": sum(r["status"] == "error" for r in mine),
        "exact_count_rate": (sum(bool(r["exact_count"]) for r in counted) / len(counted)) if counted else None,
        "mean_parts_over_true": mean(r["parts"] / r["true_parts"] for r in ok if r["true_parts"]) if any(
            r["true_parts"] for r in ok) else None,
        "mean_iou": mean(ious) if ious else None, "min_iou": min(ious) if ious else None,
        "mean_dist": mean(dists) if dists else None, "max_dist": max(dists) if dists else None,
        "median_time": median(times) if times else None,
        "median_peak_mb": median(r["rss_peak_mb"] for r in ok) if ok else None,
        "convex_ok_rate": _rate([r["convex_ok"] for r in ok]), "drop_ok_rate": _rate([r["drop_ok"] for r in ok]),
    }


def _rate(flags):
    flags = [f for f in flags if f is not None]
    return sum(flags) / len(flags) if flags else None


def targets(records) -> list[dict]:
    """Issue 5 and issue 9 targets, each with the measured value and pass/fail (None = not run)."""
    out = []
    for method in POLYSIM:
        judged = [r for r in records if r["method"] == method and r["judged"]]
        if not judged:
            continue
        s = summary(records, method)
        n = len(judged)
        all_ok = all(r["status"] == "ok" for r in judged)
        ious = [r["iou"] if r["status"] == "ok" else None for r in judged]
        dists = [r["dist_mean"] if r["status"] == "ok" else None for r in judged]

        def add(target, value, passed):
            out.append({"issue": 5, "method": method, "target": target, "value": value, "pass": passed})

        add(f"exact part count on >= 90% of the {n} judged solids", _pct(s["exact_count_rate"]) + "%",
            s["exact_count_rate"] is not None and s["exact_count_rate"] >= COUNT_RATE)
        failed = f", {s['errors']} run(s) failed" if s["errors"] else ""
        add("volume IoU >= 0.95 on every judged solid", f"min {_fmt(s['min_iou'])}{failed}",
            all_ok and all(v is not None and v >= IOU_MIN for v in ious))
        add("mean volume IoU >= 0.97", _fmt(s["mean_iou"]), s["mean_iou"] is not None and s["mean_iou"] >= IOU_MEAN)
        add("mean surface distance <= 0.3% of the diagonal on every judged solid",
            f"mean {_pct(s['mean_dist'])}%, max {_pct(s['max_dist'])}%{failed}",
            all_ok and all(v is not None and v <= DIST_MAX for v in dists))
        add("median time <= 10 s per 30k-point solid", f"{_fmt(s['median_time'], '.2f')} s",
            s["median_time"] is not None and s["median_time"] <= MEDIAN_SECONDS)
        for name, (parts, need_iou) in REAL_TARGETS.items():
            rs = [r for r in records if r["method"] == method and r["file"] == name]
            if not rs:
                continue
            r = rs[0]
            good = r["status"] == "ok" and r["parts"] == parts and (not need_iou or (r["iou"] or 0) >= IOU_MIN)
            value = f"{r['parts']} parts" + (f", IoU {_fmt(r['iou'])}" if need_iou else "")
            add(f"{name} -> {parts} parts" + (" with IoU >= 0.95" if need_iou else ""), value, good)
    ea = {r["case"]: r for r in records if r["method"] == "polysim-ea" and r["judged"]}
    ex = {r["case"]: r for r in records if r["method"] == "polysim-exact" and r["judged"]}
    ex1 = {r["case"]: r for r in records if r["base_method"] == "polysim-exact" and r["seed"] != 0 and r["judged"]}
    if ex:
        def add9(target, value, passed):
            out.append({"issue": 9, "method": "polysim-exact", "target": target, "value": value, "pass": passed})

        good = [c for c, r in ex.items() if r["status"] == "ok" and r["exact_count"]]
        add9("true part count on every judged solid", f"{len(good)}/{len(ex)}", len(good) == len(ex))
        both = [c for c in ex if c in ea]
        if both:
            wins = [c for c in both if ex[c]["status"] == "ok" and ex[c]["iou"] is not None and (
                ea[c]["status"] != "ok" or ea[c]["iou"] is None or ex[c]["iou"] >= ea[c]["iou"] - IOU_TIE)]
            add9("IoU >= the EA's on every judged solid", f"{len(wins)}/{len(both)}", len(wins) == len(both))
            # the solvers differ only in the polytopes stage: the other stages run the same code, and
            # comparing whole runs of ~1 s would compare the machine's noise in those
            faster = [c for c in both if ex[c]["status"] == "ok" and (
                ea[c]["status"] != "ok" or _solve_time(ex[c]) <= _solve_time(ea[c]))]
            total = [c for c in both if ex[c]["status"] == ea[c]["status"] == "ok"
                     and ex[c]["time_total"] <= ea[c]["time_total"]]
            add9("solver time (polytopes stage) <= the EA's on every judged solid",
                 f"{len(faster)}/{len(both)} (whole run: {len(total)}/{len(both)})", len(faster) == len(both))
        if ex1:
            seed = next(iter(ex1.values()))["seed"]
            close = [c for c in ex1 if c in ex and _same_numbers(ex[c], ex1[c])]
            add9(f"same parts, IoU and distance for seed 0 and seed {seed} (IoU within {SAME_IOU:g}, "
                 f"distance within {SAME_DIST:g})", f"{len(close)}/{len(ex1)}", len(close) == len(ex1))
            same = [c for c in ex1 if c in ex and ex1[c]["result_hash"] and ex1[c]["result_hash"] == ex[c]["result_hash"]]
            add9(f"byte-identical polytopes JSON for seed 0 and seed {seed}", f"{len(same)}/{len(ex1)}",
                 len(same) == len(ex1))
    return out


def _solve_time(run: dict) -> float:
    """Seconds of the polytope search (the stage where the EA and the exact solver differ)."""
    return float((run.get("stages") or {}).get("polytopes", run["time_total"]))


def _same_numbers(a: dict, b: dict) -> bool:
    """Two runs found the same solid: both ok, same part count, IoU and distance equal within noise."""
    return (a["status"] == b["status"] == "ok" and a["parts"] == b["parts"] and a["iou"] is not None
            and b["iou"] is not None and abs(a["iou"] - b["iou"]) <= SAME_IOU
            and abs(a["dist_mean"] - b["dist_mean"]) <= SAME_DIST)


def scaling(records) -> dict:
    """Per polysim method: median time per stage and peak memory per point count, and the fitted
    growth of each stage (exponent b in t ~ n^b, and t/(n log n) at the largest n relative to the
    smallest)."""
    out = {}
    for method in POLYSIM:
        rs = [r for r in records if r["method"] == method and r["group"] == "scaling" and r["status"] == "ok"]
        sizes = sorted({r["n_points"] for r in rs})
        if len(sizes) < 2:
            continue
        rows = []
        for n in sizes:
            at = [r for r in rs if r["n_points"] == n]
            stages = sorted({k for r in at for k in r["stages"]})
            rows.append({"n": n, "time": median(r["time_total"] for r in at),
                         "peak_mb": median(r["rss_peak_mb"] for r in at),
                         "delta_mb": median(r["rss_peak_mb"] - r["rss_base_mb"] for r in at),
                         "stages": {k: median(r["stages"].get(k, 0.0) for r in at) for k in stages}})
        fits = {}
        names = sorted({k for row in rows for k in row["stages"]} | {"total"})
        for k in names:
            t = np.array([row["time"] if k == "total" else row["stages"].get(k, 0.0) for row in rows])
            n = np.array([row["n"] for row in rows], float)
            if t.max() < 0.05 or np.any(t <= 0):
                continue  # too small to fit
            b = float(np.polyfit(np.log(n), np.log(t), 1)[0])
            c = t / (n * np.log(n))
            growth = float(c[-1] / c[0])
            fits[k] = {"exponent": b, "nlogn_growth": growth, "seconds_at_max": float(t[-1]),
                       "faster_than_nlogn": bool(b > 1.15 and growth > 1.5 and t[-1] > 0.5)}
        out[method] = {"rows": rows, "fits": fits}
    return out


# ---------------------------------------------------------------------- plots
def plots(records, out: Path, scal: dict) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    methods = [m for m in POLYSIM + PEERS + ("oracle",) if any(r["method"] == m for r in records)]
    colours = dict(zip(POLYSIM + PEERS + ("oracle",), ("C0", "C2", "C5", "C3", "C1", "C4", "C7")))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, m in enumerate(methods):
        rs = [r for r in records if r["method"] == m and r["status"] == "ok" and r["iou"] is not None
              and r["true_parts"] and r["group"] != "scaling"]
        if rs:
            jitter = (k - len(methods) / 2) * 0.06
            ax.scatter([r["parts"] - r["true_parts"] + jitter for r in rs], [r["iou"] for r in rs],
                       s=18, alpha=0.7, label=m, color=colours[m])
    ax.axhline(IOU_MIN, color="grey", lw=0.8, ls="--")
    ax.axvline(0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("parts found − true parts")
    ax.set_ylabel("volume IoU")
    ax.set_title("Parts vs. IoU (every case with a ground truth)")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "parts_vs_iou.png"))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    shown = [m for m in methods if _ok(records, m, judged=True)] or [m for m in methods if _ok(records, m)]
    left = np.zeros(len(shown))
    seen = {k for m in shown for r in _ok(records, m) for k in top_stages(r["stages"])}
    stage_names = [k for k in STAGE_ORDER if k in seen] + sorted(seen - set(STAGE_ORDER))
    for j, k in enumerate(stage_names):
        vals = []
        for m in shown:
            rs = _ok(records, m, judged=True) or _ok(records, m)
            vals.append(median(r["stages"].get(k, 0.0) for r in rs))
        ax.barh(shown, vals, left=left, label=k, color=plt.cm.tab20(j % 20))
        left += np.array(vals)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(0, max(1.0, float(left.max())) * 1.5)
    ax.set_xlabel("median seconds per case (judged cases), stacked by stage")
    ax.set_title("Time per stage")
    ax.legend(fontsize=7, ncol=2)
    paths.append(_save(fig, out / "time_per_stage.png"))

    if scal:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
        for m, data in scal.items():
            rows = data["rows"]
            n = np.array([row["n"] for row in rows], float)
            ax1.loglog(n, [row["time"] for row in rows], "o-", lw=2, label=f"{m} total", color=colours[m])
            style = "--" if m == "polysim-ea" else ":"
            for k in [k for k in STAGE_ORDER if any(k in row["stages"] for row in rows)]:
                t = np.array([row["stages"].get(k, np.nan) for row in rows])
                if np.nanmax(t) > 0.05:
                    ax1.loglog(n, t, "." + style, lw=1, label=f"{m}: {k}",
                               color=plt.cm.tab10(STAGE_ORDER.index(k) % 10))
            ax2.loglog(n, [row["peak_mb"] for row in rows], "o-", label=f"{m} peak RSS", color=colours[m])
        n = np.array(sorted({row["n"] for d in scal.values() for row in d["rows"]}), float)
        ref = next(iter(scal.values()))["rows"][0]["time"]
        ax1.loglog(n, ref * n * np.log(n) / (n[0] * np.log(n[0])), "k:", label="n log n")
        ax1.set_xlabel("points")
        ax1.set_ylabel("seconds (median over solids)")
        ax1.set_title("Time vs. point count")
        ax1.legend(fontsize=6, ncol=2)
        ax2.set_xlabel("points")
        ax2.set_ylabel("MB")
        ax2.set_title("Peak memory (process ru_maxrss)")
        ax2.legend(fontsize=8)
        paths.append(_save(fig, out / "scaling.png"))
    return paths


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write(path, buf.getvalue())


# ---------------------------------------------------------------------- markdown
def _summary_row(s: dict) -> list:
    return [s["method"], s["cases"], s["not_run"], s["errors"], _pct(s["exact_count_rate"]) + "%",
            _fmt(s["mean_parts_over_true"], ".2f"), _fmt(s["mean_iou"]), _fmt(s["min_iou"]), _pct(s["mean_dist"]),
            _fmt(s["median_time"], ".2f"), _fmt(s["median_peak_mb"], ".0f"), _pct(s["convex_ok_rate"]) + "%",
            _pct(s["drop_ok_rate"]) + "%"]


def fidelity_section(records, methods) -> list[str]:
    """Fidelity of every method's outputs to their input (``polysim.checks.fidelity``) on the judged
    cases, and the ``check --against`` verdicts where that mode ran; then the real files."""
    lines = ["## Fidelity to the input (judged cases; `polysim.checks.fidelity`)", ""]
    rows = []
    for m in methods:
        rs = [r for r in records if r["method"] == m and r["judged"] and r["fid_ok"] is not None]
        if not rs:
            continue
        against = [r for r in rs if r["against_ok"] is not None]
        rows.append([m, len(rs), f"{sum(r['fid_ok'] for r in rs)}/{len(rs)}",
                     f"{sum(r['against_ok'] for r in against)}/{len(against)}" if against else "–",
                     _pct(max(r["fid_mean"] for r in rs)), _pct(max(r["fid_p95"] for r in rs)),
                     _pct(max(r["fid_empty_p95"] for r in rs)), _fmt(min(r["fid_coverage"] for r in rs)),
                     _fmt(min(r["fid_volume_iou"] for r in rs))])
    lines.append(_table(["method", "cases", "fidelity pass", "check --against pass", "max mean in→parts %",
                         "max p95 in→parts %", "max p95 parts→in %", "min coverage", "min volume IoU"], rows))
    lines.append("")
    real = [r for r in records if r["group"] == "real" and r["fid_ok"] is not None and r["base_method"] in POLYSIM]
    if real:
        lines.append("Real files (polysim):")
        lines.append("")
        lines.append(_table(["file", "method", "parts", "in→parts p95 %", "parts→in p95 %", "coverage", "volume IoU",
                             "mesh IoU", "fidelity", "check --against", "first failure"],
                            [[r["file"], r["method"], _fmt(r["parts"], "d"), _pct(r["fid_p95"]), _pct(r["fid_empty_p95"]),
                              _fmt(r["fid_coverage"]), _fmt(r["fid_volume_iou"]), _fmt(r["fid_mesh_iou"]),
                              _pf(r["fid_ok"]), _pf(r["against_ok"]),
                              ((r["against_failures"] or r["fid_failures"] or [""])[0])[:90]] for r in real]))
        lines.append("")
    return lines


def noise_section(records) -> list[str]:
    """Per solid and noise level, over the ``base`` cloud and its ``noise`` replicas (30k points, 1%
    outliers): exact count and min / mean IoU (issue 17: true count and IoU >= 0.95 at 1% noise)."""
    from benchmarks.cases import NOISE_LEVELS

    rs = [r for r in records if r["group"] in ("base", "noise") and r["base_method"] in POLYSIM and r["seed"] == 0
          and r["noise"] in NOISE_LEVELS and r["outliers"] == 0.01 and r["n_points"] == 30_000]
    if not any(r["group"] == "noise" for r in rs):
        return []
    rows = []
    for m in POLYSIM:
        for solid in sorted({r["solid"] for r in rs}):
            for nz in NOISE_LEVELS:
                mine = [r for r in rs if r["method"] == m and r["solid"] == solid and r["noise"] == nz]
                if not mine:
                    continue
                ious = [r["iou"] if r["status"] == "ok" and r["iou"] is not None else 0.0 for r in mine]
                rows.append([m, solid, f"{100 * nz:g}%", len(mine), _pct(_rate([r["exact_count"] for r in mine])) + "%",
                             _fmt(min(ious)), _fmt(mean(ious))])
    return ["## Noise (every solid, 3 clouds per level)", "",
            _table(["method", "solid", "noise", "clouds", "exact count", "min IoU", "mean IoU"], rows), ""]


def planes_section(records) -> list[str]:
    """Per polysim method, time against the number of planes found (issue 17: up to 300 planes in
    60 s), on every 30k-point synthetic case: the search and everything outside it, with the fitted
    exponent b of t ~ planes^b for each."""
    rows, fits = [], []
    for m in POLYSIM:
        rs = [r for r in records if r["method"] == m and r["status"] == "ok" and r["solid"] and r["n_points"] == 30_000
              and (r.get("extra") or {}).get("planes")]
        if not rs:
            continue
        for r in sorted(rs, key=lambda r: (r["extra"]["planes"], r["case"]))[-12:]:
            search = r["stages"].get("polytopes", 0.0)
            rows.append([m, r["case"], r["extra"]["planes"], _fmt(r["time_total"], ".1f"), _fmt(search, ".1f"),
                         _fmt(r["time_total"] - search, ".1f"), r["parts"], r["true_parts"], _fmt(r["iou"])])
        n = np.array([r["extra"]["planes"] for r in rs], float)
        for label, t in (("search", [r["stages"].get("polytopes", 0.0) for r in rs]),
                         ("outside the search", [r["time_total"] - r["stages"].get("polytopes", 0.0) for r in rs])):
            t = np.maximum(np.array(t, float), 1e-3)
            b = float(np.polyfit(np.log(n), np.log(t), 1)[0]) if np.ptp(n) > 0 else float("nan")
            fits.append([m, label, len(rs), f"{int(n.min())}-{int(n.max())}", _fmt(b, ".2f"), _fmt(float(t.max()), ".1f")])
    if not rows:
        return []
    return ["## Time against plane count (30k-point synthetic cases; the 12 with the most planes per method)", "",
            _table(["method", "case", "planes", "total s", "search s", "rest s", "parts", "true", "IoU"], rows), "",
            _table(["method", "time of", "cases", "planes", "exponent b (t ~ planes^b)", "max s"], fits), ""]


def markdown(records, meta, targ, scal) -> str:
    methods = [m for m in POLYSIM + PEERS + ("oracle",) if any(r["method"] == m for r in records)]
    lines = ["# polysim benchmark", ""]
    lines.append(f"Command: `{meta.get('command', 'python -m benchmarks.run')}` · code: {meta.get('source', '?')} · "
                 f"{meta.get('date', '')} · {meta.get('cpus', '?')} CPUs, {meta.get('threads', 1)} thread(s) per run, "
                 f"{meta.get('jobs', 1)} run(s) at once · wall {meta.get('wall_seconds', 0) / 60:.1f} min · "
                 f"machine load average (5 min) at start/end: {meta.get('load_average', '?')} "
                 "(other work shares the machine: absolute seconds are indicative, compare ratios).")
    lines.append("")
    lines.append("Every (case, method) ran in its own subprocess: *peak MB* is that process's `ru_maxrss` "
                 "(interpreter and libraries included; *base* is the same before the method started). Times "
                 "are the method's own (case building and scoring excluded; CoACD/V-HACD times include the "
                 "Poisson mesh). Distances are fractions of the bounding-box diagonal; IoU and distance compare "
                 "the UNION of the parts with the ground truth. Synthetic clouds are under a seeded random rigid "
                 "transform and carry no ground-truth labels; their normals are the exact plane normals. "
                 "Seeds come from the case ids (CRC32): a rerun reproduces every number except times and memory.")
    lines.append("")
    judged = [r for r in records if r["judged"]]
    lines.append(f"## Headline: the judged configuration ({len({r['case'] for r in judged})} solids at 0.3% noise, "
                 "1% outliers, 30k points, random rigid transform)")
    lines.append("")
    head = ["method", "cases", "not run", "errors", "exact count", "parts / true", "mean IoU", "min IoU", "mean dist %",
            "median s", "median peak MB", "convex ok", "drop ok"]
    rows = []
    for m in methods:
        s = summary(records, m)
        if s["cases"] + s["not_run"] == 0:
            continue
        rows.append(_summary_row(s))
    lines.append(_table(head, rows))
    lines.append("")
    lines.append("All cases each method ran on (synthetic grid and real files, scaling runs excluded):")
    lines.append("")
    rows = []
    for m in methods:
        s = summary(records, m, judged_only=False)
        if s["cases"] + s["not_run"]:
            rows.append(_summary_row(s))
    lines.append(_table(head, rows))
    lines.append("")
    lines += fidelity_section(records, methods)
    lines.append("## Targets (issues 5 and 9)")
    lines.append("")
    lines.append(_table(["issue", "method", "target", "measured", "result"],
                        [[t["issue"], t["method"], t["target"], t["value"], _pf(t["pass"])] for t in targ]))
    lines.append("")

    ea = {r["case"]: r for r in judged if r["method"] == "polysim-ea"}
    ex = {r["case"]: r for r in judged if r["method"] == "polysim-exact"}
    ex1 = {r["case"]: r for r in judged if r["base_method"] == "polysim-exact" and r["seed"] != 0}
    if ex:
        lines.append("## Exact solver vs. EA (judged solids; issue 9)")
        lines.append("")
        rows = []
        for c, r in ex.items():
            e, x = ea.get(c, {}), r.get("extra") or {}
            same = None if c not in ex1 else (
                "error" if "ok" not in (r["status"], ex1[c]["status"]) or r["status"] != ex1[c]["status"] else
                "identical" if ex1[c]["result_hash"] == r["result_hash"] else
                "same numbers" if _same_numbers(r, ex1[c]) else "different")
            rows.append([c, _fmt(r["true_parts"], "d"), _fmt(e.get("parts"), "d"), _fmt(r["parts"], "d"),
                         _fmt(e.get("iou")), _fmt(r["iou"]), _fmt(e.get("time_total"), ".2f"), _fmt(r["time_total"], ".2f"),
                         _fmt(x.get("bsp_cells"), "d"), _fmt(x.get("inside_cells"), "d"), _fmt(x.get("candidates"), "d"),
                         _fmt(x.get("greedy_fallbacks"), "d"), same or "–"])
        lines.append(_table(["case", "true", "EA parts", "exact parts", "EA IoU", "exact IoU", "EA s", "exact s",
                             "BSP cells", "inside cells", "candidates", "greedy fallbacks", "same at seed 1"], rows))
        lines.append("")

    grid = [r for r in records if r["group"] == "base" and r["base_method"] in POLYSIM and r["seed"] == 0]
    if grid:
        lines.append("## Robustness: noise and outliers (30k points, every solid)")
        lines.append("")
        rows = []
        for m in POLYSIM:
            for nz, ol in sorted({(r["noise"], r["outliers"]) for r in grid}):
                rs = [r for r in grid if r["method"] == m and r["noise"] == nz and r["outliers"] == ol]
                if not rs:
                    continue
                ok = [r for r in rs if r["status"] == "ok"]
                ious = [r["iou"] for r in ok if r["iou"] is not None]
                rows.append([m, f"{100 * nz:g}%", f"{100 * ol:g}%", len(rs),
                             _pct(_rate([r["exact_count"] for r in rs])) + "%",
                             _fmt(mean(ious) if ious else None), _fmt(min(ious) if ious else None),
                             _pct(mean(r["dist_mean"] for r in ok) if ok else None),
                             _fmt(median(r["time_total"] for r in ok) if ok else None, ".2f")])
        lines.append(_table(["method", "noise", "outliers", "cases", "exact count", "mean IoU", "min IoU",
                             "mean dist %", "median s"], rows))
        lines.append("")

    lines += noise_section(records)
    lines += planes_section(records)

    if scal:
        lines.append("## Scaling (polysim, median over the scaling solids)")
        lines.append("")
        for m, data in scal.items():
            seen = {k for row in data["rows"] for k in top_stages(row["stages"])}
            stage_names = [k for k in STAGE_ORDER if k in seen] + sorted(seen - set(STAGE_ORDER))
            lines.append(_table(["method", "points", "total s", *stage_names, "peak MB", "peak − base MB"],
                                [[m, row["n"], _fmt(row["time"], ".2f"),
                                  *[_fmt(row["stages"].get(k), ".2f") for k in stage_names],
                                  _fmt(row["peak_mb"], ".0f"), _fmt(row["delta_mb"], ".0f")] for row in data["rows"]]))
            lines.append("")
            lines.append(f"Growth fits for {m} (t ~ n^b over {data['rows'][0]['n']}–{data['rows'][-1]['n']} points; "
                         "n log n has b ≈ 1.1 here; *t/(n log n) growth* is that ratio at the largest n over the smallest):")
            lines.append("")
            rows = []
            for k, f in sorted(data["fits"].items()):
                note = STAGE_NOTES.get(k, "not profiled yet") if f["faster_than_nlogn"] else ""
                rows.append([k, _fmt(f["exponent"], ".2f"), _fmt(f["nlogn_growth"], ".2f"),
                             _fmt(f["seconds_at_max"], ".2f"), "**yes**" if f["faster_than_nlogn"] else "no", note])
            lines.append(_table(["stage", "b", "t/(n log n) growth", "s at max n", "faster than n log n", "why"], rows))
            lines.append("")

    lines.append("## Every case")
    lines.append("")
    lines.append("*t/coacd-p*, *t/coacd-x*: this row's time divided by CoACD's on the same case (Poisson-fed, "
                 "exact-mesh-fed). Pass/fail columns: part count, IoU ≥ 0.95, mean distance ≤ 0.3%.")
    lines.append("")
    by_case: dict[str, dict] = {}
    for r in records:
        by_case.setdefault(r["case"], {})[r["method"]] = r
    rows = []
    for case, rs in by_case.items():
        peer_t = {p: rs[p]["time_total"] for p in ("coacd-poisson", "coacd-exact")
                  if p in rs and rs[p]["status"] == "ok" and rs[p]["time_total"]}
        for m, r in rs.items():
            ratio = [_fmt(r["time_total"] / peer_t[p], ".2f") if p in peer_t and r["status"] == "ok" else "–"
                     for p in ("coacd-poisson", "coacd-exact")]
            stat = r["status"] if r["status"] != "error" else f"error: {r['error']}"
            rows.append([case, m, _fmt(r["true_parts"], "d"), _fmt(r["parts"], "d"), _pf(r["exact_count"]),
                         _fmt(r["iou"]), _pf(None if r["iou"] is None else r["iou"] >= IOU_MIN),
                         _pct(r["dist_mean"]), _pct(r["dist_p95"]),
                         _pf(None if r["dist_mean"] is None else r["dist_mean"] <= DIST_MAX),
                         _pct(r["fit_median"]), _fmt(r["convex_ok"]), _fmt(r["drop_ok"]),
                         _pf(r["fid_ok"]), _fmt(r["fid_volume_iou"]),
                         _fmt(r["time_total"], ".2f"), *ratio, _fmt(r["rss_peak_mb"], ".0f"),
                         stat if r["status"] != "ok" else ""])
    lines.append(_table(["case", "method", "true", "found", "count", "IoU", "IoU≥.95", "dist %", "p95 %",
                         "dist≤.3%", "fit med %", "convex", "drop", "fidelity", "IoU vs input", "s", "t/coacd-p", "t/coacd-x", "peak MB",
                         "note"], rows))
    lines.append("")
    lines.append("*fit med %*: median distance from the input points to the parts' union (outliers included), "
                 "the only fit measure where no ground truth exists (toy_data.bvg, cube.pwn, "
                 "two_intersecting_boxes.ply).")
    lines.append("")
    return "\n".join(lines)


def write_report(records: list[dict], out: Path, meta: dict) -> list[Path]:
    """report.md, results.json and the plots in ``out``; returns their paths."""
    import datetime

    out.mkdir(parents=True, exist_ok=True)
    meta = dict(meta)
    meta.setdefault("date", datetime.datetime.now().strftime("%Y-%m-%d %H:%M"))
    meta.setdefault("cpus", os.cpu_count())
    records = [{k: r.get(k) for k in COLUMNS} for r in records]
    targ = targets(records)
    scal = scaling(records)
    doc = {"meta": meta, "columns": list(COLUMNS), "summary": {m: summary(records, m) for m in POLYSIM + PEERS},
           "targets": targ, "scaling": scal, "runs": records}
    atomic_write(out / "results.json", (json.dumps(doc, indent=1, allow_nan=True) + "\n").encode())
    atomic_write(out / "report.md", markdown(records, meta, targ, scal).encode())
    return [out / "report.md", out / "results.json", *plots(records, out, scal)]


def compare(dir_a: Path, dir_b: Path) -> dict:
    """How two runs of the benchmark differ: quality columns must match exactly (seeded), times and
    memory only within noise. Returns counts and the worst relative time/memory differences."""
    def load(d):
        return {(r["case"], r["method"]): r for r in json.loads((Path(d) / "results.json").read_text())["runs"]}

    a, b = load(dir_a), load(dir_b)
    common = sorted(set(a) & set(b))
    exact_cols = ("status", "parts", "iou", "dist_mean", "dist_p95", "result_hash", "convex_ok", "drop_ok")
    mismatches = [(k, c, a[k][c], b[k][c]) for k in common for c in exact_cols if a[k][c] != b[k][c]]
    ratios = [b[k]["time_total"] / a[k]["time_total"] for k in common
              if a[k]["status"] == b[k]["status"] == "ok" and a[k]["time_total"] and b[k]["time_total"]]
    mem = [b[k]["rss_peak_mb"] / a[k]["rss_peak_mb"] for k in common
           if a[k]["status"] == b[k]["status"] == "ok" and a[k]["rss_peak_mb"] and b[k]["rss_peak_mb"]]
    return {"runs_compared": len(common), "quality_mismatches": mismatches,
            "time_ratio_median": median(ratios) if ratios else None,
            "time_ratio_range": (min(ratios), max(ratios)) if ratios else None,
            "peak_mb_ratio_range": (min(mem), max(mem)) if mem else None}


def main(argv: list[str]) -> int:
    if argv[:1] == ["--compare"] and len(argv) == 3:
        result = compare(Path(argv[1]), Path(argv[2]))
        print(json.dumps(result, indent=1, default=str))
        return 1 if result["quality_mismatches"] else 0
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent / "results"
    records = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    old = json.loads((out / "results.json").read_text())["meta"] if (out / "results.json").exists() else {}
    for p in write_report(records, out, old):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
