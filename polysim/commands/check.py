"""``polysim check ASSET``: convexity report and MuJoCo drop tests; exit 0 only when all pass."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check",
        help="physics checks of a collision asset in MuJoCo (convexity, drop tests)",
        description="Check a collision asset (.xml MJCF, .urdf, .glb, .polytopes.json, a mesh file "
        "or a folder of part meshes): per-part convexity/degeneracy/budget report and drops onto a "
        "plane in MuJoCo. Exit status 0 only when every check passes.",
    )
    p.add_argument("asset", type=Path, help="the asset to check")
    p.add_argument("--reference", type=Path, help="a reference asset to compare resting poses with")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quick", action="store_true", help="only a flat and a corner drop, 4 s each")
    p.add_argument("--max-vertices", type=int, default=64, help="vertex budget per part (default 64)")
    p.add_argument("--density", type=float, default=1000.0, help="kg/length³ for massless assets")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from polysim.checks import QUICK, CheckConfig, check_asset
    from polysim.errors import require_number

    require_number(args.max_vertices, "max_vertices", 4, integer=True)
    require_number(args.density, "density", 0, low_ok=False)

    config = replace(QUICK if args.quick else CheckConfig(), max_vertices=args.max_vertices,
                     density=args.density)
    report = check_asset(args.asset, args.reference, config)
    print(report.to_json() if args.json else report.table())
    return 0 if report.passed else 1
