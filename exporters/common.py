"""What every format needs: checked convex parts in metres, safe names, union mass properties, the
visual, and the shared files under ``assets/`` (one mesh per part, the visual meshes and textures)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from .files import atomic_write, display_name, mesh_bytes, part_names, safe_name
from .hulls import prepare_parts
from polysim.geometry.mass import MassProperties, union_mass_properties
from polysim.util.text import fmt_floats  # noqa: F401  (the writers' number format)
from .options import ExportOptions
from .package import check_package
from .units import scale_warnings
from .visual import VisualPiece, load_visual, obj_files, piece_names, texture_names, union_visual

ASSETS = "assets"


@dataclass(frozen=True)
class Prepared:
    """Parts ready to write, in metres. ``title`` is the user's name (escaped by the XML/JSON
    writers), ``base`` its file-safe form, ``names`` one safe asset name per part, ``visual`` the
    pieces shown instead of the parts (``visual_names`` their asset names), ``warnings`` lines
    about an implausible size or mass."""

    parts: tuple[trimesh.Trimesh, ...]
    title: str
    base: str
    names: tuple[str, ...]
    mass: MassProperties
    bounds: np.ndarray  # (2, 3) of all parts
    visual: tuple[VisualPiece, ...] = ()
    visual_names: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    def asset_files(self, fmt: str) -> list[str]:
        """Part file names relative to the output folder (``assets/<name>.<fmt>``)."""
        return [f"{ASSETS}/{n}.{fmt}" for n in self.names]

    @property
    def textures(self) -> list[str | None]:
        """The texture asset name of each visual piece (``assets/<name>.png``), or None."""
        return texture_names(self.base, self.visual)

    def texture_files(self) -> dict[str, bytes]:
        """One PNG per distinct texture (``assets/<name>.png``) and its bytes."""
        return {f"{ASSETS}/{texture}.png": piece.texture
                for piece, texture in zip(self.visual, self.textures) if texture is not None}

    def visual_files(self) -> dict[str, bytes]:
        """The visual's meshes relative to the output folder (OBJ + MTL per piece; the textures
        they name are :meth:`texture_files`) and their bytes."""
        files = {}
        for name, piece, texture in zip(self.visual_names, self.visual, self.textures):
            files.update({f"{ASSETS}/{rel}": data for rel, data in obj_files(name, piece, texture).items()})
        return files


def prepare(parts: Sequence[trimesh.Trimesh], name: str, options: ExportOptions) -> Prepared:
    """Hull (optionally) and check the parts, name them, and compute the union's mass properties."""
    if options.package:
        check_package(options.package)
    ready = prepare_parts(parts, hull=options.hull)
    if options.scale != 1.0:
        ready = [trimesh.Trimesh(p.vertices * options.scale, p.faces, process=False) for p in ready]
    base = safe_name(name)
    mass = union_mass_properties(ready, density=options.density, mass=options.mass)
    allv = np.vstack([p.vertices for p in ready])
    bounds = np.array([allv.min(axis=0), allv.max(axis=0)])
    visual = load_visual(options.visual, options.scale) if options.visual else union_visual(ready)
    warnings = scale_warnings(float(np.linalg.norm(bounds[1] - bounds[0])), mass.mass, options.scale)
    return Prepared(tuple(ready), display_name(name, base), base, tuple(part_names(base, len(ready))), mass,
                    bounds, visual, tuple(piece_names(base, visual)), tuple(warnings))


def write_part_files(prep: Prepared, outdir: Path, fmt: str) -> list[Path]:
    """One mesh file per part under ``outdir/assets`` (MuJoCo re-hulls each mesh asset, so parts
    never share a file)."""
    paths = []
    for mesh, name, rel in zip(prep.parts, prep.names, prep.asset_files(fmt)):
        paths.append(atomic_write(Path(outdir) / rel, mesh_bytes(mesh, fmt, name)))
    for rel, data in prep.visual_files().items():
        paths.append(atomic_write(Path(outdir) / rel, data))
    return paths


def drop_position(prep: Prepared, options: ExportOptions) -> np.ndarray:
    """Where a scene puts a free object: its lowest point ``drop_height × diagonal`` above z = 0."""
    pos = np.zeros(3)
    if options.freejoint:
        pos[2] = -float(prep.bounds[0, 2]) + options.drop_height * prep.diagonal
    return pos
