"""``polysim export PARTS -o OUTDIR``: simulator assets from convex parts made elsewhere."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write MJCF / URDF / glTF collision assets from existing convex parts",
        description="Read convex parts (OBJ objects/groups, GLB, a mesh folder or .polytopes.json) "
        "and write MuJoCo MJCF (+ scene.xml), URDF and glTF (.glb) collision assets.",
    )
    p.add_argument("parts", type=Path, help="OBJ/GLB/STL file, mesh folder or .polytopes.json")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--formats", default="mjcf,urdf,gltf", help="comma list of mjcf,urdf,gltf")
    p.add_argument("--name", help="model name (default: the input file's stem)")
    mass = p.add_mutually_exclusive_group()
    mass.add_argument("--density", type=float, default=1000.0, help="kg per length³ (default 1000)")
    mass.add_argument("--mass", type=float, help="total mass in kg (overrides --density)")
    p.add_argument("--friction", type=float, nargs=3, default=(1.0, 0.005, 0.0001),
                   metavar=("SLIDE", "TORSION", "ROLL"), help="MuJoCo friction coefficients")
    p.add_argument("--condim", type=int, default=3, choices=(1, 3, 4, 6), help="MuJoCo condim")
    p.add_argument("--margin", type=float, default=0.0, help="MuJoCo contact margin (length units)")
    p.add_argument("--maxhullvert", type=int, help="MuJoCo hull vertex limit per mesh")
    p.add_argument("--fixed", action="store_true", help="no free joint: weld the body to the world")
    p.add_argument("--mesh-format", choices=("obj", "stl"), default="obj")
    p.add_argument("--package", help="URDF mesh paths as package://PACKAGE/assets/...")
    p.add_argument("--ucx", action="store_true", help="Unreal UCX_<name>_NN collider names in glTF")
    p.add_argument("--no-hull", action="store_true", help="write parts as given, not their hulls")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.set_defaults(func=run)


def export_options(args: argparse.Namespace):
    """The parsed flags as ``exporters.ExportOptions``, once, at the command edge (validated there)."""
    from exporters import ExportOptions

    return ExportOptions(
        density=args.density, mass=args.mass, friction=tuple(args.friction), condim=args.condim,
        margin=args.margin, maxhullvert=args.maxhullvert, freejoint=not args.fixed,
        mesh_format=args.mesh_format, package=args.package, ucx=args.ucx, hull=not args.no_hull,
        overwrite=args.overwrite,
    )


def run(args: argparse.Namespace) -> int:
    from exporters import export, read_parts
    from polysim.errors import printable

    from polysim.util.atomic import check_output_folder

    options = export_options(args)  # every number checked before anything is read
    check_output_folder(args.output)  # and the folder, so a long read is not wasted
    parts = read_parts(args.parts)
    name = args.name or args.parts.name.split(".")[0] or "object"
    written = export(parts, args.output, name, formats=args.formats, options=options)
    print(f"{len(parts)} parts from {printable(args.parts)}")
    for key, path in written.items():
        print(f"  {key:10s} {printable(path)}")
    return 0
