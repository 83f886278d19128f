"""Convex parts -> simulator assets: MuJoCo MJCF, URDF and glTF (.glb) collision sets.

Depends on geometry only (numpy, trimesh, manifold3d, lxml), never on polysim's reconstruction
stages, so parts from any decomposition (V-HACD, CoACD, hand-made) can be exported::

    from exporters import export, read_parts, ExportOptions
    export(read_parts("link2_vhacd.obj"), "out/", "link2", options=ExportOptions(mass=1.2))
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import trimesh

from polysim.errors import PolysimError

from .common import ASSETS, Prepared, prepare
from .files import check_writable, safe_name
from polysim.atomic import staged_output

from .gltf import planned_gltf, write_prepared_gltf
from .inertia import MassProperties, union_mass_properties, union_mesh
from .mjcf import planned_mjcf, write_prepared_mjcf
from .options import ExportOptions
from .parts import read_parts
from .urdf import planned_urdf, visual_file, write_prepared_urdf

FORMATS = ("mjcf", "urdf", "gltf")

__all__ = [
    "ExportOptions", "FORMATS", "MassProperties", "export", "read_parts", "safe_name",
    "union_mass_properties", "union_mesh", "write_gltf", "write_mjcf", "write_urdf",
]


def _planned(prep: Prepared, outdir: Path, formats: Sequence[str], options: ExportOptions) -> list[Path]:
    paths: list[Path] = []
    if "mjcf" in formats or "urdf" in formats:
        paths += [outdir / a for a in prep.asset_files(options.mesh_format)]
    if "mjcf" in formats:
        paths += planned_mjcf(prep, outdir, options).values()
    if "urdf" in formats:
        paths += [*planned_urdf(prep, outdir, options).values(), outdir / visual_file(prep)]
    if "gltf" in formats:
        paths += planned_gltf(prep, outdir, options).values()
    return paths


def export(
    parts: Sequence[trimesh.Trimesh],
    outdir,
    name: str,
    formats: Sequence[str] = FORMATS,
    options: ExportOptions = ExportOptions(),
) -> dict[str, Path]:
    """Write the parts as every requested format into ``outdir``; return what was written.

    Keys: ``"mjcf"`` (``<name>.xml``), ``"mjcf_scene"`` (``scene.xml``), ``"urdf"``, ``"gltf"``
    (``<name>.glb``) and ``"assets"`` (the mesh folder) for the formats asked for. Nothing is
    written when any output exists and ``options.overwrite`` is False (``PolysimError``).
    """
    if isinstance(formats, str):
        formats = [f.strip() for f in formats.split(",") if f.strip()]
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown or not formats:
        raise PolysimError(f"unknown export format(s) {unknown or formats}; choose from {', '.join(FORMATS)}")
    outdir = Path(outdir)
    prep = prepare(parts, name, options)
    check_writable(_planned(prep, outdir, formats, options), options.overwrite, outdir)
    # an older run's part files beyond the new count go too: the folder never mixes two runs
    stale = sorted((outdir / ASSETS).glob(f"{prep.base}_part*.{options.mesh_format}")) if options.overwrite else []
    with staged_output(outdir, stale) as stage:
        written: dict[str, Path] = {}
        if "mjcf" in formats:
            written.update(write_prepared_mjcf(prep, stage, options))
        if "urdf" in formats:
            written.update(write_prepared_urdf(prep, stage, options, parts="mjcf" not in formats))
        if "gltf" in formats:
            written.update(write_prepared_gltf(prep, stage, options))
        if "mjcf" in formats or "urdf" in formats:
            written["assets"] = stage / ASSETS
        written = {key: outdir / path.relative_to(stage) for key, path in written.items()}
    return written


def write_mjcf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.xml``, ``scene.xml`` and ``assets/<name>_partNN.<fmt>`` into ``outdir``.

    Returns ``{"mjcf": object file, "mjcf_scene": scene file}``.
    """
    written = export(parts, outdir, name, ("mjcf",), options)
    return {key: written[key] for key in ("mjcf", "mjcf_scene")}


def write_urdf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.urdf``, the part meshes and ``assets/<name>_visual.obj`` into ``outdir``.

    Returns ``{"urdf": path}``.
    """
    return {"urdf": export(parts, outdir, name, ("urdf",), options)["urdf"]}


def write_gltf(parts: Sequence[trimesh.Trimesh], outdir, name: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Path]:
    """Write ``<name>.glb`` into ``outdir``. Returns ``{"gltf": path}``."""
    return {"gltf": export(parts, outdir, name, ("gltf",), options)["gltf"]}
