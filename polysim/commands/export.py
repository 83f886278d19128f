"""``polysim export PARTS -o OUTDIR``: simulator assets from convex parts made elsewhere."""

from __future__ import annotations

import argparse
from pathlib import Path

from polysim.commands.asset_options import add_asset_arguments, export_options


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write MJCF / URDF / glTF / USD collision assets from existing convex parts",
        description="Read convex parts (OBJ objects/groups, GLB, a mesh folder or .polytopes.json) "
        "and write MuJoCo MJCF (<name>.xml + <name>.scene.xml), URDF, glTF (.glb) and USD (.usda) assets.",
    )
    p.add_argument("parts", type=Path, help="OBJ/GLB/STL file, mesh folder or .polytopes.json")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--formats", default="mjcf,urdf,gltf", help="comma list of mjcf,urdf,gltf,usd")
    add_asset_arguments(p)
    p.add_argument("--no-hull", action="store_true", help="write parts as given, not their hulls")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exporters import export, read_parts
    from polysim.errors import printable
    from polysim.util.atomic import check_output_folder

    options = export_options(args, hull=not args.no_hull)  # every number checked before anything is read
    check_output_folder(args.output)  # and the folder, so a long read is not wasted
    parts = read_parts(args.parts)
    name = args.name or args.parts.name.split(".")[0] or "object"
    written = export(parts, args.output, name, formats=args.formats, options=options)
    print(f"{len(parts)} parts from {printable(args.parts)}")
    for key, path in written.items():
        print(f"  {key:10s} {printable(path)}")
    if "mjcf_scene" in written:
        print(f"view it: python -m mujoco.viewer --mjcf {printable(written['mjcf_scene'])}")
    return 0
