"""Convex parts -> simulator assets: MuJoCo MJCF, URDF, glTF (.glb) and USD (.usda) collision sets.

Depends on geometry only (numpy, trimesh, manifold3d, lxml and ``polysim.geometry``/``polysim.io``
readers), never on polysim's reconstruction stages, so parts from any decomposition (V-HACD, CoACD,
hand-made) can be exported::

    from exporters import export, read_parts, ExportOptions
    export(read_parts("link2_vhacd.obj"), "out/", "link2", options=ExportOptions(mass=1.2))

A format is one module of this package named after it, exposing ``PART_FILES`` (whether it refers
to the shared ``assets/<name>_partNN`` mesh files and the visual's OBJ+MTL), ``TEXTURE_FILES``
(whether it refers to the shared ``assets/<name>_texNN.png`` textures), ``planned(base, outdir,
options)`` (the files it will write) and ``write(prepared, outdir, options)``; ``FORMATS`` below
lists them, in writing order. The shared files are written once, by :func:`export`.
"""

from __future__ import annotations

import re
import sys
from importlib import import_module
from pathlib import Path
from types import ModuleType
from typing import Sequence

import trimesh

from polysim.errors import PolysimError
from polysim.util.atomic import staged_output

from .common import ASSETS, Prepared, prepare, write_part_files
from .files import atomic_write, check_writable, safe_name
from polysim.geometry.mass import MassProperties, hull_union_mesh as union_mesh, union_mass_properties
from .options import ExportOptions
from .package import manifest_to_write, package_xml
from .parts import read_parts

#: What :func:`export` writes when not told.
DEFAULT_FORMATS: tuple[str, ...] = ("mjcf", "urdf", "gltf")
#: Format name -> its module (``exporters.<name>``), in the order they are written.
FORMATS: dict[str, ModuleType] = {name: import_module(f"{__name__}.{name}") for name in ("mjcf", "urdf", "gltf", "usd")}

__all__ = [
    "ExportOptions", "FORMATS", "MassProperties", "export", "planned_files", "read_parts", "safe_name",
    "union_mass_properties", "union_mesh", "write_gltf", "write_mjcf", "write_urdf",
]


def check_formats(formats: Sequence[str] | str) -> tuple[str, ...]:
    """The requested formats (a sequence or a comma list) in writing order; PolysimError for unknown ones."""
    if isinstance(formats, str):
        formats = [f.strip() for f in formats.split(",") if f.strip()]
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown or not formats:
        raise PolysimError(f"unknown export format(s) {unknown or list(formats)}; choose from {', '.join(FORMATS)}")
    return tuple(name for name in FORMATS if name in formats)


def planned_files(outdir, name: str, formats: Sequence[str], options: ExportOptions = ExportOptions(),
                  prepared: Prepared | None = None) -> list[Path]:
    """Every file :func:`export` writes for ``name`` (before anything is written, to refuse
    clobbering). Without ``prepared`` the part count is not known yet, so every existing part file
    of that name counts."""
    outdir = Path(outdir)
    base = safe_name(name) if prepared is None else prepared.base
    paths = [path for fmt in formats for path in FORMATS[fmt].planned(base, outdir, options)]
    meshes = any(FORMATS[fmt].PART_FILES for fmt in formats)
    textures = any(FORMATS[fmt].TEXTURE_FILES for fmt in formats)
    if prepared is None:
        kinds = [rf"part\d+\.{options.mesh_format}", r"visual(\d+)?\.(obj|mtl)"] if meshes else []
        kinds += [r"tex\d+\.png"] if textures else []
        if kinds:
            own = re.compile(rf"{re.escape(base)}_({'|'.join(kinds)})")
            paths += sorted(p for p in (outdir / ASSETS).glob(f"{base}_*") if own.fullmatch(p.name))
    else:
        if meshes:
            paths += [outdir / a for a in prepared.asset_files(options.mesh_format)]
            paths += [outdir / a for a in prepared.visual_files()]
        if textures:
            paths += [outdir / a for a in prepared.texture_files()]
    if options.package:
        paths += manifest_to_write(outdir, options.package)
    return paths


def export(
    parts: Sequence[trimesh.Trimesh],
    outdir,
    name: str,
    formats: Sequence[str] | str = DEFAULT_FORMATS,
    options: ExportOptions = ExportOptions(),
) -> dict[str, Path]:
    """Write the parts as every requested format into ``outdir``; return what was written.

    Keys: ``"mjcf"`` (``<name>.xml``), ``"mjcf_scene"`` (``<name>.scene.xml``), ``"urdf"``,
    ``"gltf"`` (``<name>.glb``), ``"usd"`` (``<name>.usda``), ``"package"`` (``package.xml``)
    and ``"assets"`` (the mesh folder) for the formats asked for. Nothing is written when any
    output exists and ``options.overwrite`` is False (``PolysimError``). An implausible size or
    mass (wrong units?) is printed to stderr as a warning.
    """
    formats = check_formats(formats)
    outdir = Path(outdir)
    prep = prepare(parts, name, options)
    for line in prep.warnings:
        print(f"polysim: warning: {line}", file=sys.stderr)
    check_writable(planned_files(outdir, name, formats, options, prep), options.overwrite, outdir)
    shared = any(FORMATS[fmt].PART_FILES for fmt in formats)
    textures = any(FORMATS[fmt].TEXTURE_FILES for fmt in formats)
    # an older run's part files beyond the new count go too: the folder never mixes two runs
    stale = planned_files(outdir, name, formats, options) if options.overwrite else []
    manifests = manifest_to_write(outdir, options.package) if options.package else []
    with staged_output(outdir, stale) as stage:  # all files appear together, or none
        if shared:
            write_part_files(prep, stage, options.mesh_format)
        if textures:
            for rel, data in prep.texture_files().items():
                atomic_write(stage / rel, data)
        written: dict[str, Path] = {}
        for fmt in formats:
            written.update(FORMATS[fmt].write(prep, stage, options))
        if options.package:
            for path in manifests:
                atomic_write(stage / path.relative_to(outdir), package_xml(options.package, prep.title))
            written["package"] = stage / "package.xml"
        if shared:
            written["assets"] = stage / ASSETS
        written = {key: outdir / path.relative_to(stage) for key, path in written.items()}
    return written


def _one(fmt: str, parts, outdir, name: str, options: ExportOptions) -> dict[str, Path]:
    written = export(parts, outdir, name, (fmt,), options)
    written.pop("assets", None)
    return written


def write_mjcf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.xml``, ``<name>.scene.xml`` and the assets; returns
    ``{"mjcf": object file, "mjcf_scene": scene file}``."""
    return _one("mjcf", parts, outdir, name, options)


def write_urdf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.urdf``, the part meshes and the visual; returns ``{"urdf": path}``."""
    return _one("urdf", parts, outdir, name, options)


def write_gltf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.glb``; returns ``{"gltf": path}``."""
    return _one("gltf", parts, outdir, name, options)
