"""``polysim robot MODEL.urdf|MODEL.xml -o OUTDIR``: new convex collision geometry for every link."""

from __future__ import annotations

import argparse
from pathlib import Path

from polysim.commands.asset_options import add_decomposition_arguments, decomposition_settings


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "robot",
        help="replace every link's collision geometry of a URDF or MJCF with convex parts of its mesh",
        description="Decompose each link's mesh (the visual one by default) into convex parts with the "
        "normal pipeline, each distinct mesh once, and write OUTDIR/<name>.urdf|.xml with everything else "
        "kept (visuals, joints, limits, inertials, materials, sites, actuators, contact exclusions), the parts "
        "under OUTDIR/meshes/ and the per-link table OUTDIR/<name>.links.md.",
    )
    p.add_argument("model", type=Path, help="URDF (.urdf) or MJCF (.xml)")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--from", dest="use", choices=("visual", "collision"), default="visual",
                   help="which mesh of each link to decompose (default visual)")
    p.add_argument("--package-path", type=Path, action="append", default=[],
                   help="folder searched for package://NAME/... (repeatable; the model's folder is searched last)")
    p.add_argument("--time-limit", type=float, metavar="SECONDS", help="polytope search budget per link mesh")
    add_decomposition_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same output)")
    p.add_argument("--solver", help="polytope solver (auto, ea or exact)")
    p.add_argument("--config", type=Path, help="JSON or TOML file of stage settings")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from polysim.robot import RobotOptions, convert_robot
    from polysim.robot.links import LinkBudget

    budget = LinkBudget(time_limit=args.time_limit, seed=args.seed, config=args.config,
                        solver=args.solver, mesh=decomposition_settings(args))
    budget.config_for_meshes()  # bad settings are refused before any work
    options = RobotOptions(use=args.use, package_paths=tuple(args.package_path), budget=budget,
                           overwrite=args.overwrite, quiet=args.quiet)
    result = convert_robot(args.model, args.output, options)
    print(result.table.read_text().rstrip())
    print(f"  model    {result.model}")
    return 0
