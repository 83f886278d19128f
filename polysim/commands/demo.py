"""``polysim demo``: the whole pipeline on the bundled scan of an L-bracket."""

from __future__ import annotations

import argparse
import dataclasses
from importlib import resources
from pathlib import Path

from polysim.commands.reconstruct import ReconstructOptions, add_arguments, reconstruct_to
from polysim.errors import printable

DEMO_FILE = "l_bracket_scan.ply"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the whole reconstruction on a bundled L-bracket scan",
        description="Reconstruct the bundled noisy L-bracket scan (20k points, 0.3% noise, 1% outliers) and write the "
        "polytopes JSON, a preview PNG and MJCF/URDF/glTF assets to OUTDIR (default ./polysim-demo).",
    )
    p.add_argument("-o", "--output", type=Path, default=Path("polysim-demo"), help="output folder")
    add_arguments(p, with_input=False)
    p.set_defaults(func=run)


def demo_input() -> Path:
    """Path of the bundled demo scan."""
    return Path(str(resources.files("polysim") / "data" / DEMO_FILE))


def run(args: argparse.Namespace) -> int:
    # the demo folder is ours: rerunning it replaces the previous run
    options = dataclasses.replace(ReconstructOptions.from_args(args), overwrite=True)
    print(f"demo: writing to {printable(args.output.resolve())}")
    return reconstruct_to(demo_input(), args.output, options, name="l_bracket")  # ends with how to view it
