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


def hulls_contain(hulls: Sequence[np.ndarray], points: np.ndarray) -> np.ndarray:
    """(n,) True where a point lies in the convex hull of some (m_i, 3) vertex array of ``hulls``."""
    from scipy.spatial import ConvexHull

    out = np.zeros(len(points), dtype=bool)
    for verts in hulls:
        eq = ConvexHull(verts).equations
        box = np.all((points >= verts.min(axis=0)) & (points <= verts.max(axis=0)), axis=1)
        rows = np.flatnonzero(box & ~out)
        step = max(1, (1 << 22) // len(eq))  # blocks of about 4M point-face products bound memory
        for start in range(0, len(rows), step):
            block = rows[start:start + step]
            out[block] = (points[block] @ eq[:, :3].T + eq[:, 3]).max(axis=1) <= 0.0
    return out


def mesh_volume_iou(hulls: Sequence[np.ndarray], solid) -> float:
    """Volume IoU of the union of convex hulls (vertex arrays) and a mesh's winding-number solid
    (``polysim.io.mesh_solid.MeshSolid``): exact booleans on the union of its bodies when every
    body is watertight, else counted on the solid's grid cells."""
    if solid.info.get("watertight"):
        bodies = trimesh.Trimesh(solid.vertices, solid.faces, process=True).split(only_watertight=False)
        if all(b.is_volume for b in bodies):
            try:
                return volume_iou([trimesh.convex.convex_hull(h) for h in hulls], list(bodies))
            except PolysimError:
                pass
    idx = np.argwhere(np.ones(solid.inside.shape, dtype=bool))
    mine = hulls_contain(hulls, solid.cell_centres(idx)).reshape(solid.inside.shape)
    union = np.count_nonzero(mine | solid.inside)
    return float(np.count_nonzero(mine & solid.inside) / union) if union else 0.0


def mesh_surface_distance(hulls: Sequence[np.ndarray], solid, n_samples: int = 20000) -> tuple[float, float]:
    """(mean, max) symmetric distance between the union of convex hulls and the boundary of a mesh's
    winding-number solid (mesh faces with the solid on one side only), fraction of the diagonal.
    Samples on a hull inside another hull are not on the union's boundary and are left out."""
    import igl
    from scipy.spatial import ConvexHull

    v, f = solid.vertices, solid.faces
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    c, delta = tri.mean(axis=1), 0.25 * solid.spacing
    side = solid.winding(np.vstack([c + delta * normal, c - delta * normal])).reshape(2, -1) > 0.5
    boundary = f[side[0] != side[1]]
    if len(boundary) == 0:
        boundary = f
    rng = np.random.default_rng(0)
    ref_pts, _ = sample_triangles(v, boundary, n_samples, rng)
    meshes = [ConvexHull(h) for h in hulls]
    hv = np.vstack([m.points for m in meshes])
    offsets = np.cumsum([0] + [len(m.points) for m in meshes])
    hf = np.vstack([m.simplices + o for m, o in zip(meshes, offsets)]).astype(np.int64)
    part_pts, _ = sample_triangles(hv, hf, n_samples, rng)
    internal = np.zeros(len(part_pts), dtype=bool)  # strictly inside another hull
    for m in meshes:
        internal |= (part_pts @ m.equations[:, :3].T + m.equations[:, 3]).max(axis=1) < -1e-6 * solid.diagonal
    part_pts = part_pts[~internal] if (~internal).any() else part_pts
    d1, _, _ = igl.point_mesh_squared_distance(ref_pts, hv, hf)
    d2, _, _ = igl.point_mesh_squared_distance(part_pts, v, boundary)
    pooled = np.sqrt(np.concatenate([d1, d2])) / solid.diagonal
    return float(pooled.mean()), float(pooled.max())
