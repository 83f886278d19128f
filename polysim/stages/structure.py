"""Point-cloud structuring (paper §3.2, after Lafarge & Alliez): clean points and the plane graph.

Each plane's inliers (within ε) are projected onto an occupancy grid on the plane (cell √2·ε); the
occupied cell centres are the PLANAR points. Two planes are adjacent (an edge of G_N) when at least
``min_shared`` points of each share an edge of the k-NN graph of the input cloud near the two
planes' intersection line (so the two faces of a thin plate are not adjacent). For every adjacent
pair, the intersection line is clipped to where both planes have support near it and sampled every
2ε (CREASE points); for every triangle of G_N, the intersection point of the three planes is kept
when all three have support near it (CORNER points). Every output point lies exactly on its
plane(s): O_s carries neither noise nor outliers.

Grids and line samples are anchored at the projection of the bounding-box centre, so scaling or
moving the cloud moves O_s with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError
from polysim.io.normals import knn
from polysim.geometry.frames import plane_basis
from polysim.stages.planes import Planes, occupied_cells, residuals, robust_sigma

PLANAR, CREASE, CORNER = 0, 1, 2


@dataclass(frozen=True)
class StructuredCloud:
    """The structured cloud O_s and the plane adjacency graph G_N.

    Attributes:
        points: (m, 3) noise-free points on the fitted planes, creases and corners.
        normals: (m, 3) outward unit normals (for crease/corner points, the normalised mean of
            their planes' normals).
        plane_ids: (m, 3) int64 plane indices of each point, padded with -1: planar points carry
            one plane, crease points two, corner points three.
        kinds: (m,) int8, PLANAR, CREASE or CORNER.
        adjacency: (k, k) bool, symmetric, False on the diagonal: G_N.
        epsilon: the structuring tolerance ε in input units (grid cell is √2·ε).
    """

    points: np.ndarray
    normals: np.ndarray
    plane_ids: np.ndarray
    kinds: np.ndarray
    adjacency: np.ndarray
    epsilon: float

    def __len__(self) -> int:
        return len(self.points)

    @property
    def primary_plane(self) -> np.ndarray:
        """(m,) the first plane of each point."""
        return self.plane_ids[:, 0]


@dataclass(frozen=True)
class StructureConfig:
    """Parameters of :func:`structure`.

    Attributes:
        epsilon: ε as a fraction of the bounding-box diagonal, or None for automatic:
            ``max(noise_multiple · σ, spacing_multiple · s)`` with σ the robust (MAD) residual of the
            labelled points around their planes and s the mean point spacing. ε is both the inlier
            tolerance and the grid scale (cell √2·ε, crease step 2ε).
        noise_multiple: see ``epsilon`` (dimensionless).
        spacing_multiple: see ``epsilon`` (multiple of the mean nearest-neighbour spacing s). A cell
            of side √2·ε holds about 0.5·(ε/s)² points of a uniform sample, so 2.5 leaves ~4 % of the
            cells of a face empty where a smaller ε would riddle the grid with holes.
        k_neighbors: size of the k-NN graph of the input cloud that defines adjacency (count).
        min_shared: planes are adjacent when at least this many points of each have a k-NN edge to
            the other (count; the paper uses 2).
        support_radius: a plane supports a crease or corner location when one of its planar points
            lies within this distance of it, and a k-NN edge between two planes counts for G_N only
            within this distance of their intersection line (multiple of ε).
        min_crease_angle: adjacent planes closer to parallel than this get no crease (degrees).
    """

    epsilon: float | None = None
    noise_multiple: float = 3.0
    spacing_multiple: float = 2.5
    k_neighbors: int = 10
    min_shared: int = 2
    support_radius: float = 3.0
    min_crease_angle: float = 5.0

    def __post_init__(self) -> None:
        if self.epsilon is not None and not self.epsilon > 0:
            raise PolysimError("StructureConfig: epsilon must be a positive fraction of the diagonal or None")
        if self.k_neighbors < 1 or self.min_shared < 1 or not self.support_radius > 0:
            raise PolysimError("StructureConfig: k_neighbors, min_shared and support_radius must be positive")


def _line_distance(x: np.ndarray, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
    """Distance of each point x (n, 3) to the intersection line of its planes ea, eb (n, 4 each);
    infinite for parallel planes. From the residuals r of x to both planes and c = n_a·n_b, the
    shortest move onto both planes has squared length (r_a² + r_b² - 2 c r_a r_b) / (1 - c²)."""
    c = np.einsum("ij,ij->i", ea[:, :3], eb[:, :3])
    ra = np.einsum("ij,ij->i", x, ea[:, :3]) - ea[:, 3]
    rb = np.einsum("ij,ij->i", x, eb[:, :3]) - eb[:, 3]
    sin2 = 1.0 - c * c
    d2 = np.divide(ra * ra + rb * rb - 2.0 * c * ra * rb, sin2, out=np.full(len(c), np.inf), where=sin2 > 1e-12)
    return np.sqrt(np.maximum(d2, 0.0))


def _adjacency(points: np.ndarray, labels: np.ndarray, idx: np.ndarray, eqs: np.ndarray, min_shared: int,
               radius: float) -> np.ndarray:
    """G_N: a and b adjacent when ≥ min_shared points of a have a k-NN edge to b, and vice versa.

    Only edges whose midpoint lies within ``radius`` of the intersection line of the two planes
    count: the two faces of a thin plate, or two parallel faces a step apart, are k-NN neighbours
    without sharing an edge of the surface."""
    k = len(eqs)
    rows = np.repeat(np.arange(len(labels)), idx.shape[1])
    cols = idx.ravel()
    a, b = labels[rows], labels[cols]
    keep = (a >= 0) & (b >= 0) & (a != b)
    rows, cols, a, b = rows[keep], cols[keep], a[keep], b[keep]
    near = _line_distance(0.5 * (points[rows] + points[cols]), eqs[a], eqs[b]) <= radius
    rows, cols, a, b = rows[near], cols[near], a[near], b[near]
    # each (point, other plane) pair once, in both directions of every edge
    point = np.r_[rows, cols]
    other = np.r_[b, a]
    pairs = np.unique(point * k + other)
    own, oth = labels[pairs // k], pairs % k
    count = np.bincount(own * k + oth, minlength=k * k).reshape(k, k)
    adj = (count >= min_shared) & (count.T >= min_shared)
    np.fill_diagonal(adj, False)
    return adj


def _planar_points(points: np.ndarray, labels: np.ndarray, eqs: np.ndarray, eps: float,
                   anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Occupied cell centres (cell √2·ε) of each plane's inliers within ε: (points, plane)."""
    inl = (labels >= 0) & (np.abs(residuals(points, labels, eqs)) <= eps)
    cell = np.sqrt(2.0) * eps
    plane, cells = occupied_cells(points, np.where(inl, labels, -1), eqs, cell, anchor)
    basis = np.stack([plane_basis(e[:3]) for e in eqs])
    centre_uv = (cells + 0.5) * cell
    # the anchor projected onto each plane, plus the in-plane offset of the cell centre
    on_plane = anchor[None, :] - (eqs[plane, :3] @ anchor - eqs[plane, 3])[:, None] * eqs[plane, :3]
    pts = on_plane + np.einsum("ni,nij->nj", centre_uv, basis[plane])
    return pts, plane


def _line(e1: np.ndarray, e2: np.ndarray, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersection line of two planes: (point nearest ``anchor``, unit direction)."""
    t = np.cross(e1[:3], e2[:3])
    t /= np.linalg.norm(t)
    a = np.stack([e1[:3], e2[:3], t])
    p = np.linalg.solve(a, np.array([e1[3], e2[3], t @ anchor]))
    return p, t


def _creases(eqs: np.ndarray, adj: np.ndarray, planar: np.ndarray, planar_of: np.ndarray, eps: float,
             radius: float, min_angle: float, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples every 2ε along each adjacent pair's line, where both planes have support nearby."""
    step = 2.0 * eps
    cos_min = np.cos(np.radians(min_angle))
    out_pts, out_ids = [], []
    order = np.argsort(planar_of, kind="stable")
    bounds = np.searchsorted(planar_of[order], np.arange(len(eqs) + 1))
    for a, b in zip(*np.nonzero(np.triu(adj))):  # loop over plane pairs (few), vectorised inside
        if abs(eqs[a, :3] @ eqs[b, :3]) > cos_min:
            continue
        p0, t = _line(eqs[a], eqs[b], anchor)
        occupied = []
        for plane in (a, b):
            q = planar[order[bounds[plane]:bounds[plane + 1]]] - p0
            s = q @ t
            near = np.linalg.norm(q - s[:, None] * t, axis=1) <= radius
            occupied.append(np.unique(np.floor(s[near] / step).astype(np.int64)))
        bins = np.intersect1d(*occupied)
        if len(bins):
            out_pts.append(p0 + ((bins + 0.5) * step)[:, None] * t)
            out_ids.append(np.tile([a, b, -1], (len(bins), 1)))
    if not out_pts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.vstack(out_pts), np.vstack(out_ids)


def _corners(eqs: np.ndarray, adj: np.ndarray, planar: np.ndarray, planar_of: np.ndarray,
             radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Intersection points of mutually adjacent plane triples with support of all three nearby."""
    triples = []
    for a in range(len(eqs)):  # loop over planes (few): triangles of G_N with a < b < c
        nb = np.flatnonzero(adj[a, a + 1:]) + a + 1
        if len(nb) >= 2:
            sub = np.triu(adj[np.ix_(nb, nb)], 1)
            bi, ci = np.nonzero(sub)
            triples.extend(zip([a] * len(bi), nb[bi], nb[ci]))
    if not triples:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    tri = np.array(triples, dtype=np.int64)
    mats = eqs[tri, :3]
    ok = np.abs(np.linalg.det(mats)) > 1e-6
    tri, mats = tri[ok], mats[ok]
    if not len(tri):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    x = np.linalg.solve(mats, eqs[tri, 3][..., None])[..., 0]
    tree = cKDTree(planar)
    near = tree.query_ball_point(x, radius)
    keep = np.array([set(tri[i]).issubset(planar_of[np.asarray(nb, dtype=np.int64)]) for i, nb in enumerate(near)],
                    dtype=bool)
    return x[keep], tri[keep]


def structure(cloud: PointCloud, planes: Planes, config: StructureConfig = StructureConfig()) -> StructuredCloud:
    """Build O_s (planar, crease and corner points, all exactly on their planes) and G_N."""
    if len(planes.labels) != len(cloud):
        raise PolysimError(f"{cloud.name}: {len(planes.labels)} plane labels for {len(cloud)} points")
    k = len(planes)
    pts = cloud.points
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    anchor = (lo + hi) / 2
    diag = cloud.diagonal
    eqs = np.asarray(planes.equations, dtype=np.float64).reshape(-1, 4)
    labels = np.asarray(planes.labels, dtype=np.int64)
    dist, idx = knn(pts, min(config.k_neighbors + 1, len(pts)))
    dist, idx = dist[:, 1:], idx[:, 1:]
    if config.epsilon is not None:
        eps = config.epsilon * diag
    else:
        resid = residuals(pts, labels, eqs)[labels >= 0]
        sigma = robust_sigma(resid)
        eps = max(config.noise_multiple * sigma, config.spacing_multiple * float(dist[:, 0].mean()))
    if not eps > 0:
        raise PolysimError(f"{cloud.name}: structuring tolerance is zero (all points coincide?)")

    radius = config.support_radius * eps
    adj = _adjacency(pts, labels, idx, eqs, config.min_shared, radius) if k else np.zeros((0, 0), dtype=bool)
    planar, planar_of = _planar_points(pts, labels, eqs, eps, anchor) if k else (np.zeros((0, 3)), np.zeros(0, np.int64))
    crease, crease_ids = _creases(eqs, adj, planar, planar_of, eps, radius, config.min_crease_angle, anchor)
    corner, corner_ids = _corners(eqs, adj, planar, planar_of, radius) if len(planar) else (np.zeros((0, 3)), np.zeros((0, 3), np.int64))

    ids = np.vstack([np.c_[planar_of, np.full((len(planar_of), 2), -1)], crease_ids, corner_ids]).astype(np.int64)
    points = np.vstack([planar, crease, corner])
    normals = np.where((ids >= 0)[..., None], eqs[np.maximum(ids, 0), :3], 0.0).sum(axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    kinds = np.r_[np.full(len(planar), PLANAR), np.full(len(crease), CREASE), np.full(len(corner), CORNER)]
    return StructuredCloud(points, normals, ids, kinds.astype(np.int8), adj, float(eps))
