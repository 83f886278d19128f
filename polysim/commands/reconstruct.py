"""``polysim reconstruct INPUT -o OUTDIR``: a point cloud or mesh in, convex parts and assets out."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..errors import PolysimError, printable

DEFAULT_FORMATS = "mjcf,urdf,gltf"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct",
        help="reconstruct a solid as convex polytopes and write JSON, preview and physics assets",
        description="Fit planes, find convex polytopes bounded by them (whole object by default, or "
        "per weakly convex cluster with --clustering) and write OUTDIR/<name>.polytopes.json, "
        "OUTDIR/<name>.preview.png and MJCF/URDF/glTF assets, then run the quick MuJoCo physics check "
        "(convexity per part, a flat and a corner drop) and print its table. The exit code is 0 "
        "whenever the assets were written, even when that check fails: the summary then says "
        "'check FAIL' (use `polysim check` on the assets for a CI gate).",
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser, with_input: bool = True) -> None:
    if with_input:
        p.add_argument("input", type=Path, help="point cloud (ply, xyz, pwn, npy, vg, bvg...) or mesh")
        p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same output)")
    p.add_argument("--clustering", choices=("parts", "los", "wcseg"),
                   help="cluster into weakly convex parts first and solve each, as the paper (default: solve "
                   "the whole object; the exact solver's scope 'auto' clusters objects of more than 24 planes)")
    p.add_argument("--solver", choices=("ea", "exact"), help="polytope solver (default: from config, else ea)")
    p.add_argument("--config", type=Path, help="JSON or TOML file of stage settings")
    p.add_argument("--time-limit", type=float, metavar="SECONDS",
                   help="wall-clock budget of the polytope search; when it runs out the best result so "
                   "far is used, with a warning (a limited run depends on the machine's speed)")
    p.add_argument("--formats", default=DEFAULT_FORMATS,
                   help=f"comma list of mjcf,urdf,gltf, or 'none' (default {DEFAULT_FORMATS})")
    p.add_argument("--no-preview", action="store_true", help="do not render the preview PNG")
    p.add_argument("--no-check", action="store_true", help="skip the quick MuJoCo physics check")
    p.add_argument("--timings", action="store_true",
                   help="store stage timings in the JSON (then reruns are no longer byte-identical)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def _formats(text: str) -> tuple[str, ...]:
    if text.strip().lower() in ("", "none"):
        return ()
    formats = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in formats if f not in ("mjcf", "urdf", "gltf")]
    if bad:
        raise PolysimError(f"--formats: unknown format(s) {', '.join(bad)} (choose from mjcf, urdf, gltf)")
    return formats


def build_config(args: argparse.Namespace):
    from ..pipeline import Config

    config = Config.load(args.config) if args.config else Config()
    if args.solver:
        config = dataclasses.replace(config, solver=args.solver)
    if args.clustering:  # per-cluster solves, whichever solver
        config = config.with_stage("clustering", method=args.clustering)
        config = config.with_stage("evolve", scope="cluster").with_stage("exact", scope="cluster")
    if getattr(args, "time_limit", None) is not None:
        config = dataclasses.replace(config, time_limit=args.time_limit)
    return config


def reconstruct_to(input_path: Path, outdir: Path, args: argparse.Namespace, name: str | None = None) -> int:
    """Run the pipeline on ``input_path`` and write everything into ``outdir``; print a summary."""
    from ..pipeline import reconstruct
    from ..progress import Progress

    from ..pipeline import check_seed

    check_seed(args.seed)
    formats = _formats(args.formats)
    config = build_config(args)
    if not Path(input_path).is_file():
        raise PolysimError(f"{input_path}: no such file")
    try:
        from exporters import ExportOptions, export
        from exporters.files import check_writable, safe_name

        from ..atomic import check_output_folder, staged_output
    except ImportError as exc:
        raise PolysimError(f"the exporters package is not importable ({exc}); reinstall polysim") from exc

    title = name or Path(input_path).name.split(".")[0]  # the model's title; files use its safe form
    stem = safe_name(title)
    json_path = outdir / f"{stem}.polytopes.json"
    preview_path = outdir / f"{stem}.preview.png"
    # Refuse before the (long) reconstruction: nothing is computed or written when an output exists
    # or the folder cannot be written.
    planned = [json_path, *([] if args.no_preview else [preview_path]), *planned_assets(outdir, stem, formats)]
    check_output_folder(outdir)
    check_writable(planned, args.overwrite, outdir)
    progress = Progress(quiet=args.quiet)
    result = reconstruct(input_path, config, seed=args.seed, progress=progress)
    # Everything (assets, JSON, preview) is staged and moved in together after the check: an
    # interrupted or failed run leaves nothing, and --overwrite never mixes two runs' files.
    stale = [*planned, preview_path] if args.overwrite else []
    with staged_output(outdir, stale) as stage:
        written = {}
        if formats:
            with progress.stage("export"):
                written = export(result.meshes(), stage, title, formats=formats, options=ExportOptions(overwrite=True))
        result.write_json(stage / json_path.name, timings=args.timings)
        if not args.no_preview:
            with progress.stage("preview"):
                from ..preview import render_preview

                render_preview(stage / preview_path.name, result.cloud.points, result.meshes())
        report = None
        if not getattr(args, "no_check", False):
            with progress.stage("check"):  # after the preview: importing mujoco fixes its GL backend
                from ..check import quick_check

                report = quick_check(result.meshes())
        written = {key: outdir / path.relative_to(stage) for key, path in written.items()}
    if report is not None and not args.quiet:
        print(report.table())
    print(summary(result, input_path, report))
    print(f"  json     {printable(json_path)}")
    if not args.no_preview:
        print(f"  preview  {printable(preview_path)}")
    for key, path in written.items():
        print(f"  {key:8s} {printable(path)}")
    return 0


def planned_assets(outdir: Path, stem: str, formats: tuple[str, ...]) -> list[Path]:
    """The asset files ``exporters.export`` will write for ``formats`` under the safe name ``stem``
    (its naming: ``<stem>.xml`` + ``scene.xml``, ``<stem>.urdf`` + ``assets/<stem>_visual.obj``,
    ``<stem>.glb``, ``assets/<stem>_partNN.obj``). The part count is not known yet, so every existing
    part file of that name counts; ``export`` checks the exact list again before it writes."""
    from exporters.common import ASSETS

    paths = []
    if "mjcf" in formats:
        paths += [outdir / f"{stem}.xml", outdir / "scene.xml"]
    if "urdf" in formats:
        paths += [outdir / f"{stem}.urdf", outdir / ASSETS / f"{stem}_visual.obj"]
    if "gltf" in formats:
        paths.append(outdir / f"{stem}.glb")
    if "mjcf" in formats or "urdf" in formats:
        paths += sorted((outdir / ASSETS).glob(f"{stem}_part*.obj"))
    return paths


def summary(result, input_path, check=None) -> str:
    """Parts, their fit, seconds per stage, and the quick physics check's verdict (``check``, a
    ``polysim.check.CheckReport``, or None when skipped), in a few lines."""
    scores = [p.score for p in result.polytopes]
    lines = [
        f"{input_path}: {len(result.polytopes)} convex part(s) from {len(result.planes)} planes and "
        f"{result.clusters.count} cluster(s); fit min {min(scores):.3f} mean {sum(scores) / len(scores):.3f}",
        "  time     " + ", ".join(f"{k} {v:.2f}s" for k, v in result.timings.items() if "." not in k)
        + f" (total {sum(v for k, v in result.timings.items() if '.' not in k):.2f}s)",
    ]
    sampled = result.info.get("downsample") or {}
    if sampled.get("downsampled"):
        lines.append(f"  input    downsampled {sampled['input_points']} -> {sampled['output_points']} points "
                     f"(max_points {result.config.max_points})")
    if result.info.get("time_limit_reached"):
        lines.append(f"  warning  time limit reached ({result.config.time_limit:g} s): best result so far")
    if check is not None:
        failures = [*check.issues, *(f"{p.name}: {f}" for p in check.parts for f in p.failures),
                    *(f"drop {d.orientation}: {f}" for d in check.drops for f in d.failures)]
        verdict = "PASS" if check.passed else f"FAIL ({len(failures)} problem(s): {'; '.join(failures[:3])})"
        lines.append(f"  check    {verdict} [quick MuJoCo check: {len(check.parts)} part(s), "
                     f"{len(check.drops)} drop(s)]")
    return "\n".join(printable(line) for line in lines)


def run(args: argparse.Namespace) -> int:
    return reconstruct_to(args.input, args.output, args)
