"""``polysim check ASSET [--against INPUT]``: physics checks and, against the input, fidelity.

Exit status: 0 every check passes, 1 a check failed, 2 bad input or usage (see ``polysim.cli``).
"""

from __future__ import annotations

import argparse
from dataclasses import fields, replace
from pathlib import Path

from polysim.checks.fidelity import FidelityThresholds

#: Fidelity threshold flags: (flag, field of FidelityThresholds, what it is).
THRESHOLD_FLAGS = (
    ("--fit-tolerance", "fit_tolerance", "distance within which an input point counts as covered"),
    ("--max-mean-distance", "max_mean_distance", "largest mean input->parts distance"),
    ("--max-p95-distance", "max_p95_distance", "largest 95th percentile of input->parts distances"),
    ("--max-empty-p95", "max_empty_p95", "largest 95th percentile of parts->input distances"),
    ("--min-coverage", "min_coverage", "smallest share of input points covered"),
    ("--min-volume-iou", "min_volume_iou", "smallest IoU with the input's target volume"),
    ("--min-mesh-iou", "min_mesh_iou", "smallest IoU with a mesh input's solid"),
)


def add_budget_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-vertices", type=int, default=None,
                   help="vertex budget per part (default: none, as the exporter; 64 is PhysX's GPU limit)")
    p.add_argument("--max-faces", type=int, default=None,
                   help="face (polygon) budget per part (default: none, as the exporter)")


def add_threshold_arguments(p: argparse.ArgumentParser) -> None:
    defaults = FidelityThresholds()
    group = p.add_argument_group("fidelity thresholds (lengths: fractions of the input's bounding-box diagonal)")
    for flag, name, text in THRESHOLD_FLAGS:
        group.add_argument(flag, dest=name, type=float, default=None,
                           help=f"{text} (default {getattr(defaults, name):g})")


def thresholds_from(args: argparse.Namespace) -> FidelityThresholds:
    """The defaults with every threshold flag given on the command line applied."""
    names = {f.name for f in fields(FidelityThresholds)}
    given = {name: getattr(args, name) for _, name, _ in THRESHOLD_FLAGS
             if name in names and getattr(args, name, None) is not None}
    return replace(FidelityThresholds(), **given)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check",
        help="physics checks of a collision asset in MuJoCo and, with --against, its fidelity to the input",
        description="Check a collision asset (.xml MJCF, .urdf, .glb, .polytopes.json, a mesh file "
        "or a folder of part meshes): per-part convexity/degeneracy/budget report and drops onto a "
        "plane in MuJoCo; with --against INPUT (the point cloud or mesh it was made from) also its "
        "fidelity: input->parts and parts->input distances, coverage and volume IoU. Exit status 0 "
        "when every check passes, 1 when one fails, 2 for bad input or usage.",
    )
    p.add_argument("asset", type=Path, help="the asset to check")
    p.add_argument("--against", type=Path, metavar="INPUT", help="the input cloud or mesh to measure fidelity against")
    p.add_argument("--reference", type=Path, help="a reference asset to compare resting poses with")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quick", action="store_true", help="only a flat and a corner drop")
    add_budget_arguments(p)
    p.add_argument("--density", type=float, default=1000.0, help="kg/length³ for massless assets")
    add_threshold_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from polysim.checks import QUICK, CheckConfig, check_asset
    from polysim.errors import require_number

    if args.max_vertices is not None:
        require_number(args.max_vertices, "max_vertices", 4, integer=True)
    require_number(args.density, "density", 0, low_ok=False)

    config = replace(QUICK if args.quick else CheckConfig(), max_vertices=args.max_vertices,
                     max_faces=args.max_faces, density=args.density)
    report = check_asset(args.asset, args.reference, config, args.against, thresholds_from(args))
    print(report.to_json() if args.json else report.table())
    return 0 if report.passed else 1
