"""The asset options every command that writes assets takes (``reconstruct``, ``export``, ``demo``):
the object's name, units, mass, friction, contact, fixed base, package and visual, parsed once
into ``exporters.ExportOptions``."""

from __future__ import annotations

import argparse
from pathlib import Path

from exporters.units import UNITS


HULL_VERTICES_HELP = ("vertices per convex part at most: the mesh decomposition's budget (default 64, PhysX's "
                      "GPU limit) and, when given, MuJoCo's maxhullvert on every part")
#: The mesh decomposition's settings a command line may give (``polysim.stages.mesh_decompose``).
DECOMPOSITION_FLAGS = ("tolerance", "max_hull_vertices", "max_parts")


def add_decomposition_arguments(p: argparse.ArgumentParser, hull_vertices: bool = True) -> None:
    """Add the mesh decomposition's tolerance and budgets to ``p`` (``--max-hull-vertices`` only when
    ``hull_vertices``: the asset options carry it where both are added)."""
    p.add_argument("--tolerance", type=float, metavar="FRACTION",
                   help="meshes: how far a part may stray from the mesh's solid, fraction of the diagonal "
                   "(smaller: more parts, closer fit; default from the mesh config)")
    if hull_vertices:
        p.add_argument("--max-hull-vertices", type=int, metavar="N", help=HULL_VERTICES_HELP)
    p.add_argument("--max-parts", type=int, metavar="N", help="meshes: parts at most (default unlimited)")


def decomposition_settings(args: argparse.Namespace) -> tuple[tuple[str, float | int], ...]:
    """The decomposition settings given on the command line, as ``(field, value)`` pairs."""
    return tuple((k, getattr(args, k)) for k in DECOMPOSITION_FLAGS if getattr(args, k, None) is not None)


def add_asset_arguments(p: argparse.ArgumentParser, with_name: bool = True) -> None:
    """Add the asset options to ``p`` (``--name`` unless ``with_name`` is False)."""
    g = p.add_argument_group("assets")
    if with_name:
        g.add_argument("--name", help="model name (default: the input file's stem); files use its safe form")
    g.add_argument("--units", choices=tuple(UNITS), default="m",
                   help="length unit of the input (default m); every format is written in metres")
    g.add_argument("--scale", type=float, default=1.0, help="extra factor on the input's lengths (default 1)")
    mass = g.add_mutually_exclusive_group()
    mass.add_argument("--density", type=float, default=1000.0, help="kg/m³ of the solid (default 1000)")
    mass.add_argument("--mass", type=float, help="total mass in kg (overrides --density)")
    g.add_argument("--friction", type=float, nargs=3, default=(1.0, 0.005, 0.0001),
                   metavar=("SLIDE", "TORSION", "ROLL"),
                   help="friction coefficients (MuJoCo's three; URDF, glTF and USD get the sliding one, "
                   "pybullet all three)")
    g.add_argument("--condim", type=int, default=3, choices=(1, 3, 4, 6), help="MuJoCo condim")
    g.add_argument("--margin", type=float, default=0.0, help="MuJoCo contact margin in metres")
    g.add_argument("--max-hull-vertices", type=int, metavar="N", help=HULL_VERTICES_HELP)
    g.add_argument("--fixed", action="store_true", help="no free joint: the object is fixed to the world")
    g.add_argument("--mesh-format", choices=("obj", "stl"), default="obj", help="part mesh files (default obj)")
    g.add_argument("--package", help="the output folder is the ROS package PACKAGE: writes package.xml, URDF "
                   "mesh paths become package://PACKAGE/assets/... (name the folder after the package)")
    g.add_argument("--visual", type=Path, metavar="MESH",
                   help="mesh shown instead of the default visual (a mesh input itself, else the union of the parts)")
    g.add_argument("--ucx", action="store_true", help="Unreal UCX_<name>_NN collider names in glTF")


def export_options(args: argparse.Namespace, **overrides):
    """The asset flags as ``exporters.ExportOptions``, once, at the command edge."""
    from exporters import ExportOptions
    from exporters.units import metres_per_unit

    values = dict(
        scale=metres_per_unit(args.units, args.scale), density=args.density, mass=args.mass,
        friction=tuple(args.friction), condim=args.condim, margin=args.margin,
        max_hull_vertices=args.max_hull_vertices,
        freejoint=not args.fixed, mesh_format=args.mesh_format, package=args.package, visual=args.visual,
        ucx=args.ucx, overwrite=getattr(args, "overwrite", False),
    )
    values.update(overrides)
    return ExportOptions(**values)
