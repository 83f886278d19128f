"""``polysim demo``: the whole pipeline on the bundled scan of an L-bracket."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from ..errors import printable
from .reconstruct import add_arguments, reconstruct_to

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
    p.set_defaults(func=run, overwrite=True)


def write_demo_scan(path: str | Path, n_points: int = 20_000, seed: int = 5) -> Path:
    """Regenerate the bundled scan: a tilted L-bracket test solid sampled with 0.3% noise and 1%
    outliers, as a binary little-endian PLY with float32 x y z nx ny nz."""
    import numpy as np

    from ..atomic import atomic_write
    from ..shapes import get_solid, random_rigid_transform, sample_surface

    solid = get_solid("l_bracket")
    solid = solid.transformed(random_rigid_transform(seed, size=solid.diagonal))
    cloud = sample_surface(solid, n_points, noise=0.003, outliers=0.01, random_state=seed)
    data = np.hstack([cloud.points, cloud.normals]).astype("<f4")
    header = ("ply\nformat binary_little_endian 1.0\ncomment polysim demo: l_bracket scan, noise 0.3%, outliers 1%\n"
              f"element vertex {len(data)}\n" + "".join(f"property float {c}\n" for c in ("x", "y", "z", "nx", "ny", "nz"))
              + "end_header\n")
    return atomic_write(Path(path), header.encode("ascii") + data.tobytes())


def demo_input() -> Path:
    """Path of the bundled demo scan."""
    return Path(str(resources.files("polysim") / "data" / DEMO_FILE))


def run(args: argparse.Namespace) -> int:
    args.overwrite = True  # the demo folder is ours: rerunning it replaces the previous run
    code = reconstruct_to(demo_input(), args.output, args, name="l_bracket")
    print(f"demo output written to {printable(args.output.resolve())}")
    return code
