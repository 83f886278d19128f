"""Ground-truth inputs of the later stages for the test solids, for tests and benchmarks: structured
clouds (clustering) and whole-object solver problems (``true_problem``).

Built without the planes/structure stages, from the solid's exact union mesh: an occupancy grid
of cell centres on every surface plane (cell = √2·ε), crease points every 2ε along the edges where
two planes meet, corner points at mesh vertices on three or more planes, the plane graph from the
creases, and the true convex part of every point. Lets the clustering be tested against a known
answer whatever the state of the earlier stages.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from polysim.evaluation.shapes import TestSolid, get_solid, sample_surface, sample_triangles
from polysim.geometry.frames import plane_basis
from polysim.solvers.problem import ClusterProblem
from polysim.stages.volume import TargetVolume, grid_for, grid_nodes
from polysim.stages.structure import CORNER, CREASE, PLANAR, StructuredCloud


def _face_planes(mesh, planes: np.ndarray, tol: float) -> np.ndarray:
    """(f,) the surface plane each union-mesh triangle lies on (-1 for slivers)."""
    off = np.abs(mesh.triangles_center @ planes[:, :3].T - planes[:, 3])
    along = mesh.face_normals @ planes[:, :3].T
    score = np.where((off <= tol) & (along > 0.999), off, np.inf)
    return np.where(np.isfinite(score.min(axis=1)), score.argmin(axis=1), -1)


def _grid_on_plane(tri: np.ndarray, plane: np.ndarray, spacing: float) -> np.ndarray:
    """Cell centres of a grid in the plane's frame that fall inside the given (t, 3, 3) triangles."""
    frame = plane_basis(plane[:3])
    uv = tri @ frame.T  # (t, 3, 2)
    lo = np.floor(uv.reshape(-1, 2).min(axis=0) / spacing) * spacing
    hi = uv.reshape(-1, 2).max(axis=0)
    gu, gv = np.meshgrid(np.arange(lo[0] + spacing / 2, hi[0], spacing),
                         np.arange(lo[1] + spacing / 2, hi[1], spacing), indexing="ij")
    g = np.column_stack([gu.ravel(), gv.ravel()])
    inside = np.zeros(len(g), dtype=bool)
    for a, b, c in uv:  # few triangles per plane; vectorised over grid points
        m = np.column_stack([b - a, c - a])
        if abs(np.linalg.det(m)) < 1e-14:
            continue
        w = np.linalg.solve(m, (g - a).T).T
        inside |= (w[:, 0] >= -1e-9) & (w[:, 1] >= -1e-9) & (w.sum(axis=1) <= 1 + 1e-9)
    g = g[inside]
    return g @ frame + plane[3] * plane[:3]


def solid_structured(solid: TestSolid, spacing_fraction: float = 0.02
                     ) -> tuple[StructuredCloud, np.ndarray, np.ndarray]:
    """The ground-truth structured cloud of a test solid.

    Args:
        solid: the solid (any rigid placement).
        spacing_fraction: grid cell (√2·ε) as a fraction of the solid's diagonal.

    Returns:
        (structured, planes (k, 4), part_labels (m,)): the true convex part of every point that
        lies on exactly one part's boundary, -1 where parts overlap or touch (there any of them
        is a right answer, so scores skip those points).
    """
    planes = solid.surface_planes
    diag = solid.diagonal
    h = spacing_fraction * diag
    eps = h / np.sqrt(2.0)
    mesh = solid.union_mesh()
    fplane = _face_planes(mesh, planes, 1e-6 * diag)

    pts, ids = [], []
    for j in range(len(planes)):
        g = _grid_on_plane(mesh.triangles[fplane == j], planes[j], h)
        pts.append(g)
        ids.append(np.column_stack([np.full(len(g), j), np.full((len(g), 2), -1)]))

    # creases: union-mesh edges between triangles of two different planes, sampled every <= 2ε
    adj = mesh.face_adjacency
    pa, pb = fplane[adj[:, 0]], fplane[adj[:, 1]]
    crease = (pa != pb) & (pa >= 0) & (pb >= 0)
    edges = mesh.face_adjacency_edges[crease]
    pair = np.sort(np.column_stack([pa[crease], pb[crease]]), axis=1)
    for (a, b), (p0, p1) in zip(pair, mesh.vertices[edges]):  # tens of edges
        n = int(np.ceil(np.linalg.norm(p1 - p0) / (2 * eps)))
        t = np.arange(1, n)[:, None] / n
        pts.append(p0 + t * (p1 - p0))
        ids.append(np.column_stack([np.full(len(t), a), np.full(len(t), b), np.full(len(t), -1)]))

    # mesh vertices on two or more planes: crease ends and corners
    vf = np.column_stack([mesh.faces.ravel(), np.repeat(fplane, 3)])
    vf = np.unique(vf[vf[:, 1] >= 0], axis=0)
    count = np.bincount(vf[:, 0], minlength=len(mesh.vertices))
    rank = np.arange(len(vf)) - np.repeat(np.cumsum(count) - count, count)
    vid = np.full((len(mesh.vertices), 3), -1, dtype=np.int64)
    keep = rank < 3
    vid[vf[keep, 0], rank[keep]] = vf[keep, 1]
    on_edges = count >= 2
    pts.append(mesh.vertices[on_edges])
    ids.append(vid[on_edges])

    points = np.concatenate(pts)
    plane_ids = np.concatenate(ids).astype(np.int64)
    # a vertex in the middle of a crease repeats crease samples only if it coincides; drop duplicates
    _, first = np.unique(np.round(points / (1e-6 * diag)).astype(np.int64), axis=0, return_index=True)
    first = np.sort(first)
    points, plane_ids = points[first], plane_ids[first]

    n_planes = (plane_ids >= 0).sum(axis=1)
    normals = np.where(plane_ids[:, :, None] >= 0, planes[np.maximum(plane_ids, 0), :3], 0.0).sum(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    kinds = np.select([n_planes >= 3, n_planes == 2], [CORNER, CREASE], PLANAR).astype(np.int8)
    adjacency = np.zeros((len(planes), len(planes)), dtype=bool)
    adjacency[pair[:, 0], pair[:, 1]] = True
    adjacency |= adjacency.T
    part_sd = np.stack([p.signed_distance(points) for p in solid.parts], axis=1)
    on_part = part_sd > -1e-6 * diag
    part_labels = np.where(on_part.sum(axis=1) == 1, np.argmax(on_part, axis=1), -1)
    return StructuredCloud(points, normals, plane_ids, kinds, adjacency, eps), planes, part_labels


def structured(name: str, spacing_fraction: float = 0.02, transform: np.ndarray | None = None):
    """``solid_structured`` of a library solid; returns (structured, planes, part_labels, part count)."""
    solid = get_solid(name)
    if transform is not None:
        solid = solid.transformed(transform)
    return (*solid_structured(solid, spacing_fraction), solid.part_count)


def exact_target_volume(solid: TestSolid, cells_per_diagonal: int = 40, margin: float = 0.1) -> TargetVolume:
    """Signed distance to the solid's true union on a grid, negative inside: the sign from the
    parts themselves (exact), the magnitude from a k-d tree of dense samples of the union's
    boundary (error below a quarter of the grid step)."""
    mesh = solid.union_mesh()
    lo, hi = solid.bounds
    diag = solid.diagonal
    step = diag / cells_per_diagonal
    origin, shape = grid_for(lo - margin * diag, hi + margin * diag, step)
    nodes = grid_nodes(origin, step, shape)
    count = int(mesh.area / (step / 3.0) ** 2 * 2.0)
    samples, _ = sample_triangles(mesh.vertices, mesh.faces, count, np.random.default_rng(0))
    dist, _ = cKDTree(np.vstack([samples, mesh.vertices])).query(nodes)
    inside = np.zeros(len(nodes), dtype=bool)
    for part in solid.parts:  # few parts, each test vectorised over the nodes
        inside |= part.contains(nodes)
    return TargetVolume(origin=origin, spacing=float(step), values=np.where(inside, -dist, dist).reshape(shape))


def true_problem(solid: TestSolid, n_points: int = 6000, volume: TargetVolume | None = None) -> ClusterProblem:
    """A whole-object problem with the solid's true planes, exact volume and surface samples."""
    cloud = sample_surface(solid, n_points, random_state=0)
    planes = solid.surface_planes
    lo, hi = solid.bounds
    diag = solid.diagonal
    return ClusterProblem(
        index=-1, points=cloud.points, normals=cloud.normals, plane_ids=np.arange(len(planes)),
        planes=planes, adjacency=np.ones((len(planes), len(planes)), dtype=bool),
        volume=exact_target_volume(solid) if volume is None else volume,
        epsilon=0.005 * diag, bounds=np.stack([lo - 0.05 * diag, hi + 0.05 * diag]))
