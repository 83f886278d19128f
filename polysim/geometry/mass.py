"""Mass properties of the UNION of the parts (overlaps counted once), via a manifold3d boolean."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import manifold3d
import numpy as np
import trimesh

from polysim.errors import PolysimError
from polysim.geometry.polytope import manifold_to_trimesh


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body mass properties in the parts' frame.

    ``mass`` in kg, ``com`` (3,) in length units, ``inertia`` (3, 3) the inertia tensor about the
    centre of mass in kg·length² (off-diagonals are the tensor entries, i.e. ``-∫xy dm``),
    ``volume`` of the union in length³.
    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray
    volume: float

    def principal(self) -> tuple[np.ndarray, np.ndarray]:
        """Principal moments (ascending) and the rotation whose columns are the principal axes."""
        moments, axes = np.linalg.eigh(0.5 * (self.inertia + self.inertia.T))
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        return moments, axes


def _frame(parts: Sequence[trimesh.Trimesh]) -> tuple[np.ndarray, float]:
    """Centre and half-extent of all parts' vertices: the unit frame the union is computed in, so
    manifold3d's tolerances (relative to the largest coordinate) hold at any offset or scale."""
    pts = np.vstack([np.asarray(p.vertices, dtype=np.float64) for p in parts])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return 0.5 * lo + 0.5 * hi, float(np.max(0.5 * hi - 0.5 * lo)) or 1.0


def _unit_union(parts: Sequence[trimesh.Trimesh], centre: np.ndarray, scale: float) -> trimesh.Trimesh:
    solids = []
    for part in parts:
        hull = manifold3d.Manifold.hull_points((np.asarray(part.vertices, dtype=np.float64) - centre) / scale)
        if hull.is_empty():
            raise PolysimError("union: a part has an empty convex hull")
        solids.append(hull)
    return manifold_to_trimesh(manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add))


def hull_union_mesh(parts: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The boolean union of the parts' convex hulls as one closed mesh (manifold3d, float64)."""
    centre, scale = _frame(parts)
    unit = _unit_union(parts, centre, scale)
    return trimesh.Trimesh(np.asarray(unit.vertices) * scale + centre, np.asarray(unit.faces), process=False)


def union_mass_properties(
    parts: Sequence[trimesh.Trimesh], density: float = 1000.0, mass: float | None = None
) -> MassProperties:
    """Mass, centre of mass and inertia of the union of ``parts``.

    ``density`` in kg/length³ (default 1000, water, for metre units); when ``mass`` (kg) is given
    the density is chosen so the union weighs exactly that. Two unit cubes offset by 0.5 give a
    volume of 1.5, not 2: the overlap is counted once. Computed in the parts' unit frame and
    scaled back (volume × s³, inertia × s⁵), so it holds at any offset or scale.
    """
    centre, scale = _frame(parts)
    union = _unit_union(parts, centre, scale)
    volume = float(union.volume) * scale ** 3
    if not (volume > 0 and np.isfinite(volume)):
        raise PolysimError("union: the parts enclose no volume")
    if mass is not None:
        if not mass > 0:
            raise PolysimError(f"mass must be positive, got {mass}")
        density = mass / volume
    if not density > 0:
        raise PolysimError(f"density must be positive, got {density}")
    props = union.mass_properties  # unit density; moment about the centre of mass
    inertia = np.asarray(props.inertia, dtype=np.float64) * density * scale ** 5
    return MassProperties(
        mass=float(volume * density),
        com=np.asarray(props.center_mass, dtype=np.float64) * scale + centre,
        inertia=0.5 * (inertia + inertia.T),
        volume=volume,
    )
