"""What every format needs: checked convex parts, safe names, union mass properties, part files."""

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

ASSETS = "assets"


@dataclass(frozen=True)
class Prepared:
    """Parts ready to write. ``title`` is the user's name (escaped by the XML/JSON writers),
    ``base`` its file-safe form, ``names`` one safe asset name per part."""

    parts: tuple[trimesh.Trimesh, ...]
    title: str
    base: str
    names: tuple[str, ...]
    mass: MassProperties
    bounds: np.ndarray  # (2, 3) of all parts

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    def asset_files(self, fmt: str) -> list[str]:
        """Part file names relative to the output folder (``assets/<name>.<fmt>``)."""
        return [f"{ASSETS}/{n}.{fmt}" for n in self.names]


def prepare(parts: Sequence[trimesh.Trimesh], name: str, options: ExportOptions) -> Prepared:
    """Hull (optionally) and check the parts, name them, and compute the union's mass properties."""
    ready = prepare_parts(parts, hull=options.hull)
    base = safe_name(name)
    mass = union_mass_properties(ready, density=options.density, mass=options.mass)
    allv = np.vstack([p.vertices for p in ready])
    bounds = np.array([allv.min(axis=0), allv.max(axis=0)])
    return Prepared(tuple(ready), display_name(name, base), base, tuple(part_names(base, len(ready))), mass, bounds)


def write_part_files(prep: Prepared, outdir: Path, fmt: str) -> list[Path]:
    """One mesh file per part under ``outdir/assets`` (MuJoCo re-hulls each mesh asset, so parts
    never share a file)."""
    paths = []
    for mesh, name, rel in zip(prep.parts, prep.names, prep.asset_files(fmt)):
        paths.append(atomic_write(Path(outdir) / rel, mesh_bytes(mesh, fmt, name)))
    return paths


def body_position(prep: Prepared, options: ExportOptions) -> np.ndarray:
    """Where a free body starts: its lowest point ``drop_height × diagonal`` above z = 0."""
    pos = np.zeros(3)
    if options.freejoint:
        pos[2] = -float(prep.bounds[0, 2]) + options.drop_height * prep.diagonal
    return pos
