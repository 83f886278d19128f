"""Line of sight between surface points, for LoS and WCSEG (paper §3.3.1).

The object's surface is only known as structured points on fitted planes, so it is approximated
per plane by a 2D alpha shape of the plane's points (Delaunay triangles in the plane's own frame,
minus those with a circumradius above a radius tied to the point spacing). All planes' triangles
go into one Embree scene, which answers millions of segment-occlusion queries per second.

A segment p→q is a line of sight when
  1. it leaves each endpoint into the solid: ``(q-p)·n < tol·|q-p|`` for at least one plane n of
     p (a crease point at a concave edge sees into both its planes' sides), and the same at q;
     points on a common plane pass with the tolerance;
  2. the segment between the endpoints moved slightly inside (``inset``·ε along their inward
     normal) crosses no surface triangle. Moving the endpoints off the surface replaces "ignore
     hits at the endpoints' own planes": a segment from an inset point can only reach its own
     plane again by first leaving the solid, and test 1 rejects that for planar points;
     segments between coplanar points run parallel to their plane, inside, so a wall or gap
     between them (the two prongs of a U) still blocks them.
Without test 1, points facing each other across a concave notch would see each other.

Structured points near an edge can sit up to a cell past the neighbouring plane (occupancy grid
cells, noisy planes). Two repairs keep that from blocking sight lines inside the solid: hits are
ignored on the stretch of a segment that is still outside a neighbouring plane its end point
overshoots (``_trim``, the "ignore hits near the endpoints" of the paper, but only where the
segment really is in the air), and flap points just past a crease are left out of the surface
(``past_creases``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import Delaunay, QhullError, cKDTree

from polysim.geometry.frames import plane_basis
from polysim.stages.structure import StructuredCloud
from polysim.util.deadline import Deadline, expired

#: Longest trim of an overshooting segment end, in margins (a 6° segment over a ε overshoot).
TRIM_CAP = 10.0

#: Pairs per vectorised batch in ``visibility_matrix`` (bounds memory to ~100 MB).
PAIR_BATCH = 1 << 19


def alpha_triangles(xy: np.ndarray, radius: float) -> np.ndarray:
    """(t, 3) Delaunay triangles of 2D points whose circumradius is at most ``radius``.

    Their union is the 2D alpha shape of the points (alpha = radius), a polygon with holes.
    """
    if len(xy) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    try:
        tri = Delaunay(xy).simplices
    except QhullError:  # all points collinear: no area to cover
        return np.zeros((0, 3), dtype=np.int64)
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    la, lb, lc = (np.linalg.norm(b - c, axis=1), np.linalg.norm(c - a, axis=1),
                  np.linalg.norm(a - b, axis=1))
    area2 = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        circumradius = la * lb * lc / (2.0 * area2)
    return tri[(area2 > 0) & (circumradius <= radius)].astype(np.int64)


@dataclass(frozen=True)
class SurfaceApproximation:
    """All planes' alpha-shape triangles, with an Embree scene for segment and ray queries.

    Attributes:
        mesh: the triangles (vertices are the structured points themselves).
        face_planes: (f,) the plane each triangle belongs to.
        origin, scale: the frame the Embree scene works in (bbox corner, 1/diagonal), so its
            float32 precision is the same at any position and size of the input.
    """

    mesh: trimesh.Trimesh
    face_planes: np.ndarray
    origin: np.ndarray
    scale: float
    scene: object = field(repr=False, compare=False)

    def local(self, x: np.ndarray) -> np.ndarray:
        """Points in the scene's float32 frame."""
        return ((x - self.origin) * self.scale).astype(np.float32)

    def occluded_local(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(n,) bool: does the segment starts[i]→ends[i] (float32 points already in the scene frame,
        see :meth:`local`) cross a surface triangle?"""
        d = ends - starts
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        hit = np.zeros(len(starts), dtype=bool)
        live = length > 0
        if self.scene is None or not live.any():
            return hit
        if not live.all():
            starts, d, length = starts[live], d[live], length[live]
        d /= length[:, None]
        res = self.scene.run(starts, d, dists=length, query="OCCLUDED")
        hit[live] = res == 0
        return hit

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) distance (input units) to the first triangle along each unit ray, inf if none."""
        dist = np.full(len(origins), np.inf)
        if self.scene is None or len(origins) == 0:
            return dist
        res = self.scene.run(self.local(origins), directions.astype(np.float32), output=1)
        hit = res["geomID"] != -1
        dist[hit] = res["tfar"][hit] / self.scale
        return dist


def past_creases(structured: StructuredCloud, planes: np.ndarray) -> np.ndarray:
    """(m,) bool: planar points that lie just past a crease of their plane (flaps).

    Occupancy-grid points of a plane b can extend up to a cell beyond its crease with an adjacent
    plane a. Such a flap sticks out into the air at a convex edge (harmless) but into the solid at
    a concave one, where it would block sight lines inside the solid. A planar point of b within
    1.5 cells of a crease point (a, b), level with it along the crease, is a flap point when it
    lies on the other side of plane a than plane b's points 2-3 cells from that crease point.
    """
    pts, ids, eps = structured.points, structured.plane_ids, structured.epsilon
    cell = np.sqrt(2.0) * eps
    flap = np.zeros(len(pts), dtype=bool)
    # crease points only: near a corner, "level along the crease" would reach round the corner
    crease = np.flatnonzero((ids[:, 1] >= 0) & (ids[:, 2] < 0))
    planar = np.flatnonzero(ids[:, 1] < 0)
    if len(crease) == 0 or len(planar) == 0:
        return flap
    pairs = cKDTree(pts[planar]).query_ball_point(pts[crease], 3.0 * cell, return_sorted=False)
    lens = np.fromiter((len(x) for x in pairs), dtype=np.int64, count=len(pairs))
    if lens.sum() == 0:
        return flap
    q = np.repeat(crease, lens)  # (crease point, nearby planar point) pairs
    p = planar[np.concatenate([np.asarray(x, dtype=np.int64) for x in pairs])]
    own = ids[p, 0]
    on_crease = (ids[q] == own[:, None]).any(axis=1)  # the crease is one of the point's plane's
    p, q, own = p[on_crease], q[on_crease], own[on_crease]
    other = np.where(ids[q, 0] == own, ids[q, 1], ids[q, 0])
    side = np.einsum("ij,ij->i", pts[p], planes[other, :3]) - planes[other, 3]
    t = np.cross(planes[own, :3], planes[other, :3])
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    level = np.abs(np.einsum("ij,ij->i", pts[p] - pts[q], t)) <= eps
    # which side of plane a plane b's bulk lies on, seen from each crease point
    bulk = level & (np.abs(side) > 2.0 * cell)
    vote = np.zeros(len(pts))
    np.add.at(vote, q[bulk], np.sign(side[bulk]))
    near = level & (np.abs(side) <= 1.5 * cell) & (vote[q] != 0)
    flap[p[near & (np.sign(side) == -np.sign(vote[q]))]] = True
    return flap


def approximate_surface(structured: StructuredCloud, planes: np.ndarray,
                        radius: float = 2.0) -> SurfaceApproximation:
    """Triangulate each plane's structured points as a 2D alpha shape, all planes in one mesh.

    Flap points just past a crease (``past_creases``) are left out of the triangulation.

    Args:
        structured: the structured cloud O_s (every point lies on each plane it lists).
        planes: (k, 4) plane equations ``n·x = d``.
        radius: alpha-shape circumradius limit, in units of the plane's median point spacing
            (a grid's triangles have circumradius 0.71 spacing; 2.0 closes holes of a few
            missing cells but not gaps wider than about four cells).
    """
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    points = structured.points
    keep = ~past_creases(structured, planes)
    faces, face_planes = [], []
    for j in range(len(planes)):
        idx = np.flatnonzero((structured.plane_ids == j).any(axis=1) & keep)
        if len(idx) < 3:
            continue
        xy = points[idx] @ plane_basis(planes[j, :3]).T
        spacing = float(np.median(cKDTree(xy).query(xy, k=2)[0][:, 1]))
        tri = alpha_triangles(xy, radius * spacing)
        faces.append(idx[tri])
        face_planes.append(np.full(len(tri), j, dtype=np.int64))
    faces_arr = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    mesh = trimesh.Trimesh(points, faces_arr, process=False, validate=False)
    lo = points.min(axis=0) if len(points) else np.zeros(3)
    diag = float(np.linalg.norm(points.max(axis=0) - lo)) if len(points) else 1.0
    scale = 1.0 / diag if diag > 0 else 1.0
    scene = None
    if len(faces_arr):
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=scene, vertices=((points - lo) * scale).astype(np.float32),
                     indices=faces_arr.astype(np.int32))
    return SurfaceApproximation(mesh, np.concatenate(face_planes) if face_planes else
                                np.zeros(0, dtype=np.int64), lo, scale, scene)


@dataclass(frozen=True)
class ViewPoints:
    """Endpoints for visibility queries: surface points, their planes' normals, inset copies.

    Attributes:
        points: (n, 3) points on the surface.
        plane_normals: (n, 3, 3) outward normals of each point's (up to three) planes; a point
            with fewer planes repeats its first plane's normal.
        inner: (n, 3) the points moved ``inset`` inside along their inward normal.
        over_normals, over_dist: (n, 3, 3) / (n, 3) the planes adjacent to a point's own that its
            inner copy lies just outside of (0 < distance <= margin; zero-padded). Structured
            points near an edge can sit a little past the neighbouring plane; a segment from such
            a point ignores surface hits until it is back inside those planes.
        margin: the overshoot a point may have (input units); see ``_trim``.
    """

    points: np.ndarray
    plane_normals: np.ndarray
    inner: np.ndarray
    over_normals: np.ndarray
    over_dist: np.ndarray
    margin: float


def view_points(structured: StructuredCloud, planes: np.ndarray, index: np.ndarray,
                inset: float = 0.5, margin: float = 1.0) -> ViewPoints:
    """The structured points ``index`` as visibility endpoints; ``inset`` and ``margin`` are in
    units of ε."""
    eps = structured.epsilon
    own = structured.plane_ids[index]
    ids = np.where(own >= 0, own, own[:, :1])
    pts = structured.points[index]
    inner = pts - inset * eps * structured.normals[index]
    # overshoot: inner point within (0, margin·ε] outside a plane adjacent to one of its own
    dist = inner @ planes[:, :3].T - planes[:, 3]
    adj = structured.adjacency
    near = np.zeros(dist.shape, dtype=bool)
    for c in range(own.shape[1]):
        has = own[:, c] >= 0
        near[has] |= adj[own[has, c]]
    near[np.arange(len(own))[:, None], ids] = False
    over = near & (dist > 0) & (dist <= margin * eps)
    order = np.argsort(~over, axis=1, kind="stable")[:, :3]
    take = np.take_along_axis(over, order, axis=1)
    over_n = np.where(take[:, :, None], planes[order, :3], 0.0)
    over_d = np.where(take, np.take_along_axis(dist, order, axis=1), 0.0)
    return ViewPoints(pts, planes[ids, :3], inner, over_n, over_d, margin * eps)


def _trim(views: ViewPoints, i: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(c,) how far along unit directions d from views.inner[i] the segment is back inside every
    plane point i overshoots (0 when none). Until then it runs in the air just past an edge.

    A shallow segment re-enters far from its end, so the trim is capped at ``TRIM_CAP`` margins.
    """
    into = -np.einsum("npk,nk->np", views.over_normals[i], d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(into > 1e-6, views.over_dist[i] / into, 0.0).max(axis=1)
    # just past the crossing: the overshot plane's own triangles lie on it
    return np.where(t > 0, np.minimum(t + 0.05 * views.margin, TRIM_CAP * views.margin), 0.0)


def _free(surface: SurfaceApproximation, views: ViewPoints, i: np.ndarray, j: np.ndarray,
          local: np.ndarray) -> np.ndarray:
    """(c,) bool: does the inset segment i→j, trimmed at overshooting ends, miss the surface?

    ``local`` is ``surface.local(views.inner)``; only the few segments with an overshooting end
    (points next to an edge) need the float64 trimming.
    """
    start, stop = local[i], local[j]
    over = views.over_dist.any(axis=1)
    k = np.flatnonzero(over[i] | over[j])
    if len(k):
        d = views.inner[j[k]] - views.inner[i[k]]
        length = np.linalg.norm(d, axis=1)
        unit = d / np.maximum(length, 1e-300)[:, None]
        t0, t1 = _trim(views, i[k], unit), _trim(views, j[k], -unit)
        a = views.inner[i[k]] + t0[:, None] * unit
        b = np.where((length - t0 - t1 > 0)[:, None], views.inner[j[k]] - t1[:, None] * unit, a)
        start[k], stop[k] = surface.local(a), surface.local(b)  # b = a: nothing left to test
    return ~surface.occluded_local(start, stop)


def _outwardness(views: ViewPoints, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(len(rows), len(cols)) min over row point's planes of n·(x_col - x_row): how far a segment
    heads out of the solid at its row end (negative: into the solid)."""
    normals = views.plane_normals[rows]  # (r, 3, 3)
    offset = np.einsum("rkd,rd->rk", normals, views.points[rows])
    proj = (normals.reshape(-1, 3) @ views.points[cols].T).reshape(len(rows), 3, len(cols))
    return (proj - offset[:, :, None]).min(axis=1)


def pair_visibility(surface: SurfaceApproximation, views: ViewPoints, i: np.ndarray, j: np.ndarray,
                    normal_tol: float = 0.02) -> np.ndarray:
    """(len(i),) bool: is the segment views[i]→views[j] a line of sight (see module doc)?

    ``normal_tol`` is the cosine slack of the normal test (0.02: segments up to ~1.1° outward of
    an endpoint's plane still pass, so coplanar points see each other despite rounding).
    """
    d = views.points[j] - views.points[i]
    slack = normal_tol * np.linalg.norm(d, axis=1)
    # How far the segment heads out of the solid at each end, along the best of its planes.
    out_i = np.einsum("npk,nk->np", views.plane_normals[i], d).min(axis=1)
    out_j = -np.einsum("npk,nk->np", views.plane_normals[j], d).max(axis=1)
    # an end that overshoots a neighbouring plane may make the other end look outward by that much
    over = views.over_dist.max(axis=1)
    ok = ((out_i < slack + over[j]) & (out_j < slack + over[i])) | (slack == 0)  # 0: same point
    cand = np.flatnonzero(ok)
    ok[cand] = _free(surface, views, i[cand], j[cand], surface.local(views.inner))
    return ok


def visibility_matrix(surface: SurfaceApproximation, views: ViewPoints,
                      normal_tol: float = 0.02, deadline: Deadline | None = None) -> np.ndarray:
    """(n, n) symmetric bool affinity: lines of sight between all pairs (diagonal True).

    Same test as ``pair_visibility``; the normal test runs as dense blocks of rows against all
    later points (two small matrix products per block) and the surviving pairs of a block go to
    Embree as one ray batch. Pairs not reached when ``deadline`` is spent count as not visible.
    """
    n = len(views.points)
    vis = np.eye(n, dtype=bool)
    block = max(1, PAIR_BATCH // max(n, 1))
    everything = np.arange(n)
    local = surface.local(views.inner)
    over = views.over_dist.max(axis=1)
    pts = views.points - views.points.mean(axis=0)
    sq = np.einsum("ij,ij->i", pts, pts)
    for r0 in range(0, n - 1, block):
        if expired(deadline):
            break
        rows = everything[r0:r0 + block]
        cols = everything[r0 + 1:]
        gap2 = sq[rows, None] + sq[None, cols] - 2.0 * (pts[rows] @ pts[cols].T)
        slack = normal_tol * np.sqrt(np.maximum(gap2, 0.0))
        ok = ((_outwardness(views, rows, cols) < slack + over[None, cols])
              & (_outwardness(views, cols, rows).T < slack + over[rows, None]))
        ok |= slack <= 0.0
        ok &= cols[None, :] > rows[:, None]
        bi, bj = np.nonzero(ok)
        i, j = rows[bi], cols[bj]
        free = _free(surface, views, i, j, local)
        vis[i[free], j[free]] = True
    return vis | vis.T
