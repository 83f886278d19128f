"""Quality metrics of a set of convex parts against a reference solid.

Both sides are compared as the UNIONS of their parts (overlaps counted once): volume IoU by
manifold3d booleans, and the symmetric point-to-surface distance with exact point-to-triangle
distances (not nearest samples), as a fraction of the reference's bounding-box diagonal.
"""

from __future__ import annotations

from collections.abc import Sequence

import manifold3d
import numpy as np
import trimesh

from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope, manifold_to_trimesh, union_manifold
from polysim.evaluation.shapes import TestSolid, sample_triangles

#: What the metrics accept: a TestSolid, one part, or a sequence of parts (Polytope or closed mesh).
Solid = TestSolid | Polytope | trimesh.Trimesh | Sequence[Polytope | trimesh.Trimesh]


def _union(solid: Solid) -> manifold3d.Manifold:
    if isinstance(solid, TestSolid):
        return union_manifold(solid.parts)
    if isinstance(solid, (Polytope, trimesh.Trimesh)):
        return union_manifold([solid])
    if isinstance(solid, (list, tuple)):
        return union_manifold(solid)
    raise PolysimError(f"metrics: expected a TestSolid, Polytope, mesh or a list of them, got {type(solid).__name__}")


def part_count(parts: Solid) -> int:
    """Number of parts (a single Polytope or mesh counts as one)."""
    if isinstance(parts, TestSolid):
        return parts.part_count
    if isinstance(parts, (Polytope, trimesh.Trimesh)):
        return 1
    return len(parts)


def volume_iou(parts: Solid, reference: Solid) -> float:
    """``|A ∩ B| / |A ∪ B|`` of the two unions, in [0, 1]; 0 when ``parts`` is empty."""
    a, b = _union(parts), _union(reference)
    union = (a + b).volume()
    if not union > 0.0:
        raise PolysimError("metrics: both solids are empty, IoU is undefined")
    return float((a ^ b).volume() / union)


def surface_distance(
    parts: Solid,
    reference: Solid,
    n_samples: int = 20000,
    random_state: int | np.random.Generator | None = 0,
) -> tuple[float, float]:
    """(mean, 95th percentile) of the symmetric point-to-surface distance, fraction of the diagonal.

    ``n_samples`` points are drawn uniformly by area on each union's boundary and their exact
    distance to the other union's boundary is computed; the two directions are pooled. Distances
    are divided by the reference's bounding-box diagonal, so the result is scale-free.
    """
    rng = np.random.default_rng(random_state)
    mesh_a = manifold_to_trimesh(_union(parts))
    mesh_b = manifold_to_trimesh(_union(reference))
    if len(mesh_a.faces) == 0 or len(mesh_b.faces) == 0:
        raise PolysimError("metrics: surface distance needs two non-empty solids")
    lo, hi = mesh_b.bounds
    diag = float(np.linalg.norm(hi - lo))
    dists = []
    for src, dst in ((mesh_a, mesh_b), (mesh_b, mesh_a)):  # the two directions
        pts, _ = sample_triangles(src.vertices, src.faces, n_samples, rng)
        _, dist, _ = trimesh.proximity.ProximityQuery(dst).on_surface(pts)
        dists.append(dist)
    pooled = np.concatenate(dists) / diag
    return float(pooled.mean()), float(np.percentile(pooled, 95))
