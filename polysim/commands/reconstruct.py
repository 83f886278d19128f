"""``polysim reconstruct INPUT -o OUTDIR``: a point cloud or mesh in, convex parts and assets out."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from exporters import ExportOptions
from polysim.commands.asset_options import (add_asset_arguments, add_decomposition_arguments,
                                            decomposition_settings, export_options)
from polysim.errors import PolysimError, printable
from polysim.solvers.problem import MAX_OBJECT_PLANES

DEFAULT_FORMATS = "mjcf,urdf,gltf"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct",
        help="reconstruct a solid as convex polytopes and write JSON, preview and physics assets",
        description="Fit planes, find convex polytopes bounded by them (whole object by default, or "
        "per weakly convex cluster with --clustering) and write OUTDIR/<name>.polytopes.json, "
        "OUTDIR/<name>.preview.png and MJCF/URDF/glTF assets, measure the parts' fidelity to the input "
        "and run the quality check: fidelity thresholds plus the quick MuJoCo physics check "
        "(convexity per part, a flat and a corner drop). Exit status 0 when everything passes, 3 when "
        "the outputs were written but the quality check failed (the last line says so), 2 for bad "
        "input or usage.",
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser, with_input: bool = True) -> None:
    """The reconstruction's options; ``with_input`` adds INPUT, -o, --name and --overwrite (the
    demo has its own input and output folder, which it always replaces)."""
    if with_input:
        p.add_argument("input", type=Path, help="point cloud (ply, xyz, pwn, npy, vg, bvg...) or mesh")
        p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same output)")
    p.add_argument("--clustering", choices=("parts", "los", "wcseg"),
                   help="cluster into weakly convex parts first and solve each, as the paper (default: solve "
                   "the whole object; the exact solver's scope 'auto' clusters objects of more than 24 planes)")
    p.add_argument("--solver", help=f"polytope solver: auto (the EA for objects of up to {MAX_OBJECT_PLANES} planes, "
                   "the exact solver beyond), ea or exact (default: from config, else auto)")
    p.add_argument("--config", type=Path, help="JSON or TOML file of stage settings")
    p.add_argument("--time-limit", type=float, metavar="SECONDS",
                   help="wall-clock budget of the reconstruction after reading the input; when it runs out the best result so "
                   "far is used, with a warning (a limited run depends on the machine's speed)")
    add_decomposition_arguments(p, hull_vertices=False)  # --max-hull-vertices is an asset option
    p.add_argument("--formats", default=DEFAULT_FORMATS,
                   help=f"comma list of export formats ({DEFAULT_FORMATS}...), or 'none' (default {DEFAULT_FORMATS})")
    p.add_argument("--no-preview", action="store_true", help="do not render the preview PNG")
    p.add_argument("--no-check", action="store_true",
                   help="skip the quality check (physics and fidelity verdict; fidelity is still measured)")
    p.add_argument("--timings", action="store_true",
                   help="store stage timings in the JSON (then reruns are no longer byte-identical)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    if with_input:
        p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_asset_arguments(p, with_name=with_input)


@dataclass(frozen=True)
class ReconstructOptions:
    """What ``reconstruct`` (and ``demo``) were asked for, typed once at the command edge.

    Attributes:
        seed: seeds every random step (same seed, same output).
        clustering: a clustering method to solve per cluster with (None: the config's scope).
        solver: a name in ``polysim.solvers.SOLVERS`` (None: the config's).
        config: a JSON/TOML file of stage settings (None: defaults).
        time_limit: wall-clock budget of the reconstruction in seconds (None: the config's).
        formats: the export formats (names in ``exporters.FORMATS``), possibly none.
        preview, check: render the preview PNG / run the quick MuJoCo check.
        timings: store stage timings in the JSON (reruns are then no longer byte-identical).
        quiet: no progress on stderr.
        overwrite: replace existing outputs.
        name: the model's name (None: the input file's stem).
        assets: how the parts become assets (units, mass, friction, package, visual...); a mesh
            input is its own visual unless ``assets.visual`` names another.
        mesh: the mesh decomposition's settings given on the command line (``tolerance``,
            ``max_hull_vertices``, ``max_parts``), applied over the config's.
    """

    seed: int = 0
    clustering: str | None = None
    solver: str | None = None
    config: Path | None = None
    time_limit: float | None = None
    formats: tuple[str, ...] = tuple(DEFAULT_FORMATS.split(","))
    preview: bool = True
    check: bool = True
    timings: bool = False
    quiet: bool = False
    overwrite: bool = False
    name: str | None = None
    assets: ExportOptions = ExportOptions()
    mesh: tuple[tuple[str, float | int], ...] = ()

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "ReconstructOptions":
        return cls(seed=args.seed, clustering=args.clustering, solver=args.solver, config=args.config,
                   time_limit=args.time_limit, formats=parse_formats(args.formats), preview=not args.no_preview,
                   check=not args.no_check, timings=args.timings, quiet=args.quiet,
                   overwrite=getattr(args, "overwrite", False), name=getattr(args, "name", None),
                   assets=export_options(args),
                   mesh=decomposition_settings(args))


def parse_formats(text: str) -> tuple[str, ...]:
    """``--formats``: a comma list of export formats, or "none"."""
    if text.strip().lower() in ("", "none"):
        return ()
    from exporters import FORMATS

    formats = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise PolysimError(f"--formats: unknown format(s) {', '.join(bad)} (choose from {', '.join(FORMATS)})")
    return formats


def build_config(options: ReconstructOptions):
    """The run's ``Config``: the config file (or defaults) with the command's choices applied."""
    from polysim.config import Config

    config = Config.load(options.config) if options.config else Config()
    if options.solver:
        config = dataclasses.replace(config, solver=options.solver)
    if options.clustering:  # per-cluster solves, whichever solver
        config = dataclasses.replace(config.with_stage("clustering", method=options.clustering), scope="cluster")
    if options.time_limit is not None:
        config = dataclasses.replace(config, time_limit=options.time_limit)
    if options.mesh:
        config = config.with_stage("mesh", **dict(options.mesh))
    return config


@dataclass(frozen=True)
class Outputs:
    """What :func:`reconstruct_files` made: the reconstruction, the quick check's report (None when
    skipped) and the files written (``json``, ``preview`` and the exporters' keys)."""

    result: object
    report: object
    files: dict


def reconstruct_files(input_path: Path, outdir: Path, options: ReconstructOptions, name: str | None = None) -> Outputs:
    """Run the pipeline on ``input_path`` and write everything into ``outdir``, printing nothing
    but the progress ``options.quiet`` allows."""
    from polysim.pipeline import check_seed, reconstruct
    from polysim.util.atomic import check_output_folder, staged_output
    from polysim.util.progress import Progress

    check_seed(options.seed)
    config = build_config(options)
    if not Path(input_path).is_file():
        raise PolysimError(f"{input_path}: no such file")
    try:
        from exporters import export, planned_files
        from exporters.files import check_writable, safe_name
    except ImportError as exc:
        raise PolysimError(f"the exporters package is not importable ({exc}); reinstall polysim") from exc

    title = name or options.name or Path(input_path).name.split(".")[0]  # the model's title; files use its safe form
    stem = safe_name(title)
    json_path = outdir / f"{stem}.polytopes.json"
    preview_path = outdir / f"{stem}.preview.png"
    assets = dataclasses.replace(options.assets, overwrite=options.overwrite)
    if assets.visual is not None and not Path(assets.visual).is_file():
        raise PolysimError(f"{assets.visual}: no such visual mesh")
    if assets.package:
        from exporters.package import check_package

        check_package(assets.package)
    if assets.visual is None and Path(input_path).suffix.lower() in MESH_INPUTS:
        assets = dataclasses.replace(assets, visual=Path(input_path))  # a mesh keeps its own look
    # Refuse before the (long) reconstruction: nothing is computed or written when an output exists
    # or the folder cannot be written.
    planned = [json_path, *([preview_path] if options.preview else []),
               *planned_files(outdir, title, options.formats, assets)]
    check_output_folder(outdir)
    check_writable(planned, options.overwrite, outdir)
    progress = Progress(quiet=options.quiet)
    result = reconstruct(input_path, config, seed=options.seed, progress=progress)
    # Everything (assets, JSON, preview) is staged and moved in together after the check: an
    # interrupted or failed run leaves nothing, and --overwrite never mixes two runs' files.
    stale = [*planned, preview_path] if options.overwrite else []
    fidelity = result.fidelity
    with staged_output(outdir, stale) as stage:
        written = {}
        if options.formats:
            with progress.stage("export"):
                written = export(result.meshes(), stage, title, formats=options.formats,
                                 options=dataclasses.replace(assets, overwrite=True))
        result.write_json(stage / json_path.name, timings=options.timings)
        if options.preview:
            with progress.stage("preview"):
                from polysim.evaluation.preview import render_preview

                render_preview(stage / preview_path.name, result.cloud.points, result.meshes(),
                               distances=fidelity.distances, tolerance=fidelity.fit_tolerance)
        report = None
        if options.check:
            with progress.stage("check"):  # after the preview: importing mujoco fixes its GL backend
                from polysim.checks import QUICK, quick_check

                # the budget is the limit the exporter was asked to respect; physics in metres, as
                # simulated; fidelity is the pipeline's, measured in input units on the same target
                config = dataclasses.replace(QUICK, max_vertices=assets.max_hull_vertices)
                report = dataclasses.replace(quick_check(scaled(result.meshes(), assets.scale), config),
                                             fidelity=result.fidelity, against=result.name)
        written = {key: outdir / path.relative_to(stage) for key, path in written.items()}
    files = {"json": json_path, **({"preview": preview_path} if options.preview else {}), **written}
    return Outputs(result, report, files)


def reconstruct_to(input_path: Path, outdir: Path, options: ReconstructOptions, name: str | None = None) -> int:
    """Run the pipeline on ``input_path`` and write everything into ``outdir``; print a summary.
    Exit status 3 when the outputs were written but the quality check failed."""
    out = reconstruct_files(input_path, outdir, options, name)
    report = out.report
    if report is not None and not options.quiet:
        print(report.table())
    print(summary(out.result, input_path, report))
    for key, path in out.files.items():
        print(f"  {'scene' if key == 'mjcf_scene' else key:8s} {printable(path)}")
    if "mjcf_scene" in out.files:
        print(f"view it: python -m mujoco.viewer --mjcf {printable(out.files['mjcf_scene'])}")
    if report is not None and not report.passed:
        problems = report.problems()
        print(printable(f"polysim: outputs written, but the quality check FAILED ({len(problems)} problem(s); "
                        f"first: {problems[0]}); exit status 3"))
        return 3
    return 0


#: Inputs that are meshes (their own visual); PLY can be either and keeps the union of the parts.
MESH_INPUTS = (".obj", ".stl", ".off", ".glb", ".gltf")


def scaled(meshes, scale: float) -> list:
    """Copies of ``meshes`` scaled by ``scale`` (metres per input unit)."""
    return [m.copy().apply_scale(scale) for m in meshes] if scale != 1.0 else list(meshes)


def summary(result, input_path, check=None) -> str:
    """Parts, their fit, seconds per stage, their fidelity to the input, and the quality check's
    verdict (``check``, a ``polysim.checks.CheckReport``, or None when skipped), in a few lines."""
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
    mesh = result.info.get("mesh")
    if mesh:
        cfg = result.config.mesh
        lines[0] = (f"{input_path}: {len(result.polytopes)} convex part(s) of the mesh's solid (winding number; "
                    f"{'watertight' if mesh['watertight'] else 'not watertight'}, {mesh['faces_used']} faces); "
                    f"fit min {min(scores):.3f} mean {sum(scores) / len(scores):.3f}")
        lines.append(f"  mesh     tolerance {cfg.tolerance:g}, largest part error {mesh['error']:.4f} of the diagonal; "
                     f"bound by {', '.join(mesh['bound'])}"
                     + (f" ({mesh['budget_bound_hulls']} hull(s) at their budget of {cfg.max_hull_vertices} vertices / "
                        f"{cfg.max_hull_faces} faces, costing up to {mesh['budget_cost']:.4f} of the diagonal)"
                        if mesh["budget_bound_hulls"] else ""))
    for side in (result.info.get("open_scan") or {}).get("closed_sides", ()):
        lines.append(f"  open     {side}")
    if result.info.get("solver") and result.info["solver"] != result.config.solver:
        lines.append(f"  solver   {result.info['solver']} ({result.config.solver}: {len(result.planes)} planes)")
    if result.info.get("time_limit_reached"):
        lines.append(f"  warning  time limit reached ({result.config.time_limit:g} s): best result so far")
    if result.fidelity is not None:
        lines.append(f"  fidelity {result.fidelity.measures()}")
    if check is not None:
        failures = check.problems()
        verdict = "PASS" if check.passed else f"FAIL ({len(failures)} problem(s): {'; '.join(failures[:3])})"
        lines.append(f"  check    {verdict} [fidelity and quick MuJoCo check: {len(check.parts)} part(s), "
                     f"{len(check.drops)} drop(s)]")
    return "\n".join(printable(line) for line in lines)


def run(args: argparse.Namespace) -> int:
    return reconstruct_to(args.input, args.output, ReconstructOptions.from_args(args))
