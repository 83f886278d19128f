"""Convex polytope geometry: a convex part as planes ``n·x <= d``, its vertices, mesh and volume.

A polytope is stored only in H-representation (rows ``nx ny nz d`` with unit outward normals); every
other view (vertices via Qhull's dual hull, rays of unbounded sets via pycddlib, the outward-wound
hull mesh, volume, voxel mask) is derived from the planes once and cached. Tolerances are relative to the polytope's own size, so scaling or moving a
polytope changes no decision.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import cdd
import manifold3d
import numpy as np
import trimesh
from scipy.optimize import linprog
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from polysim.errors import PolysimError
from polysim.geometry.frames import box_planes

#: Vertices closer than this fraction of the polytope's bbox diagonal are one vertex.
MERGE_TOLERANCE = 1e-7
#: A vertex within this fraction of the diagonal of a plane lies on it (facet incidence).
INCIDENCE_TOLERANCE = 1e-6
#: A polytope whose inscribed ball radius is below this fraction of its size has no volume.
EMPTY_TOLERANCE = 1e-9
#: Cap of the inscribed radius in the LP (offsets scaled to 1): a bounded polytope has radius <= 1.
_RADIUS_CAP = 2.0
#: A scaled inscribed radius above this proves the polytope unbounded.
_UNBOUNDED_RADIUS = 1.0 + 1e-6
#: Points per block in vectorised plane evaluations (bounds memory to ~32 MB per block).
_BLOCK = 1 << 22


@dataclass(frozen=True, eq=False)
class _VRep:
    """The V-representation cdd found: finite vertices plus directions of unboundedness."""

    vertices: np.ndarray  # (m, 3)
    rays: np.ndarray  # (r, 3) directions d with x + t·d inside for t >= 0
    lines: np.ndarray  # (l, 3) directions inside in both senses


@dataclass(frozen=True, eq=False)
class Polytope:
    """A convex polytope ``{x : n_i·x <= d_i}``; equality is identity (planes are arrays).

    Attributes:
        planes: (k, 4) float64 rows ``nx ny nz d``; normals are normalised to unit length on
            construction and the array is read-only. Units are the input's.
    """

    planes: np.ndarray

    def __post_init__(self) -> None:
        pl = np.array(self.planes, dtype=np.float64, copy=True)
        if pl.ndim == 1 and pl.size == 4:
            pl = pl.reshape(1, 4)
        if pl.ndim != 2 or pl.shape[1] != 4 or len(pl) == 0:
            raise PolysimError(f"polytope: planes must be a non-empty (k, 4) array, got shape {pl.shape}")
        if not np.all(np.isfinite(pl)):
            raise PolysimError("polytope: planes contain NaN or inf")
        norms = np.linalg.norm(pl[:, :3], axis=1)
        if np.any(norms <= 1e-12 * max(1.0, float(np.abs(pl).max()))):
            raise PolysimError("polytope: a plane has a zero normal")
        pl /= norms[:, None]
        pl.setflags(write=False)
        object.__setattr__(self, "planes", pl)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def box(cls, lo: np.ndarray, hi: np.ndarray) -> "Polytope":
        """The axis-aligned box ``lo <= x <= hi`` (six planes: -x, +x, -y, +y, -z, +z)."""
        return cls(box_planes(lo, hi))

    @classmethod
    def from_points(cls, points: np.ndarray) -> "Polytope":
        """The convex hull of ``points`` as planes; Qhull's coplanar triangles merged into one plane."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4 or not np.all(np.isfinite(pts)):
            raise PolysimError(f"polytope: from_points needs >= 4 finite (n, 3) points, got shape {pts.shape}")
        try:
            hull = ConvexHull(pts)
        except QhullError as exc:
            raise PolysimError("polytope: from_points got coplanar or degenerate points") from exc
        eq = hull.equations.copy()
        eq[:, 3] *= -1.0  # Qhull: n·x + offset <= 0  ->  n·x <= d
        diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
        return cls(merge_planes(eq, diag))

    # ------------------------------------------------------------------ basic views
    @property
    def normals(self) -> np.ndarray:
        """(k, 3) unit outward normals."""
        return self.planes[:, :3]

    @property
    def offsets(self) -> np.ndarray:
        """(k,) offsets d of ``n·x <= d``."""
        return self.planes[:, 3]

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(n,) ``min_i(d_i - n_i·x)``: positive inside, zero on the boundary, negative outside.

        Inside it is the exact Euclidean distance to the boundary; outside it is a lower bound of
        minus the distance (exact where the nearest boundary point is on a facet interior).
        """
        pts = _as_points(points)
        out = np.empty(len(pts))
        step = max(1, _BLOCK // len(self.planes))
        n, d = self.normals, self.offsets
        for start in range(0, len(pts), step):  # blocks bound memory; each block is vectorised
            block = pts[start : start + step]
            out[start : start + step] = np.min(d[None, :] - block @ n.T, axis=1)
        return out

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """(n,) bool: points with signed distance >= -tol (``tol`` in input units)."""
        return self.signed_distance(points) >= -float(tol)

    # ------------------------------------------------------------------ V-representation
    @cached_property
    def _chebyshev(self) -> tuple[np.ndarray, float, bool, float]:
        """(centre, radius, unbounded, scale) of the largest inscribed ball (HiGHS LP).

        The LP runs on planes scaled to unit offsets, so its absolute tolerances act relatively. A
        bounded polytope then has radius <= 1 (for a positive combination of normals summing to
        zero, r·Σλ = Σλ(d - n·c) <= Σλ), so the radius is capped at ``_RADIUS_CAP`` and a radius
        above 1 proves unboundedness; a far larger cap (1e9 once) left HiGHS badly scaled and it
        gave up (status 15) on boxes of near-parallel plane pairs. A negative radius means empty.
        When the polytope is small against its distance from the origin, a second LP re-centred
        on the first centre restores the precision. ``scale`` is the largest plane offset seen
        from the centre, input units.
        """
        centre = np.zeros(3)
        for _ in range(2):
            d = self.offsets - self.normals @ centre
            scale = max(float(np.abs(d).max()), 1e-300)
            x = _inscribed_ball(self.normals, d / scale)
            radius = float(x[3])
            centre = centre + x[:3] * scale
            if radius <= 0.0 or radius > 1e-3:  # empty, unbounded or well resolved
                break
        return centre, radius * scale, radius > _UNBOUNDED_RADIUS, scale

    @cached_property
    def _vrep(self) -> _VRep:
        """Vertices of a bounded polytope from Qhull's dual hull, rays of an unbounded one from cdd.

        pycddlib's float arithmetic judges incidence with an absolute zero tolerance, and on boxes
        whose opposite planes are antiparallel to ~1e-8 (independently fitted faces of a thin
        step) it silently dropped 2 of the 8 corners, or raised, depending on the frame's scale.
        Qhull's hull of the dual points has no such blind spot once a strictly interior point is
        known (the inscribed ball's centre), so cdd is only asked about polytopes whose dual hull
        does not surround the origin, i.e. unbounded ones, where its rays are needed.
        """
        centre, radius, huge, scale = self._chebyshev
        empty3 = np.zeros((0, 3))
        if huge:  # unbounded: any frame will do to read off the rays
            centre, radius = np.zeros(3), scale
        elif radius <= EMPTY_TOLERANCE * scale * 1e-3:
            return _VRep(empty3, empty3, empty3)
        # Work in coordinates centred on the inscribed ball and scaled by its radius: a unit ball
        # inside conditions near-degenerate input for both enumerations.
        local_d = (self.offsets - self.normals @ centre) / radius
        if not huge:
            local = _dual_hull_vertices(self.normals, local_d)
            if local is not None:
                return _VRep(_merge_vertices(centre + radius * local), empty3, empty3)
        rows = np.hstack([local_d[:, None], -self.normals])
        try:
            mat = cdd.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)
            gen = cdd.copy_generators(cdd.polyhedron_from_matrix(mat))
            arr = np.array(gen.array, dtype=np.float64).reshape(-1, 4)
            lin = np.zeros(len(arr), dtype=bool)
            lin[list(gen.lin_set)] = True
        except (RuntimeError, ValueError) as exc:
            raise PolysimError(f"polytope: vertex enumeration of {len(self.planes)} planes failed ({exc})") from exc
        is_point = arr[:, 0] > 0.5
        verts = centre + radius * arr[is_point, 1:] / arr[is_point, :1]
        rays = arr[~is_point & ~lin, 1:]
        lines = arr[~is_point & lin, 1:]
        if len(rays) == 0 and len(lines) == 0:  # bounded after all (a vertex beyond the dual test)
            return _VRep(_merge_vertices(verts), empty3, empty3)
        return _VRep(verts, rays, lines)

    @property
    def inradius(self) -> float:
        """Radius of the largest ball inside (input units; 0 when empty, inf when unbounded)."""
        _, radius, unbounded, _ = self._chebyshev
        return float("inf") if unbounded else max(radius, 0.0)

    @property
    def is_bounded(self) -> bool:
        """True when the polytope is bounded (the empty set counts as bounded)."""
        v = self._vrep
        return len(v.rays) == 0 and len(v.lines) == 0

    @property
    def is_empty(self) -> bool:
        """True when the polytope has no interior (empty, or flat with zero volume)."""
        _, radius, huge, scale = self._chebyshev
        if huge:
            return False
        if not self.is_bounded:  # unbounded but thin (a slab): empty only without interior
            return radius <= EMPTY_TOLERANCE * scale
        verts = self._vrep.vertices
        if len(verts) < 4:
            return True
        diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
        return radius <= EMPTY_TOLERANCE * diag

    @property
    def vertices(self) -> np.ndarray:
        """(m, 3) the extreme points (near-duplicates merged); (0, 3) when empty.

        Raises PolysimError on an unbounded polytope (it has rays, not just vertices).
        """
        self._require_bounded("vertices")
        return self._vrep.vertices.copy()

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounding box ``[lo, hi]`` of a bounded, non-empty polytope."""
        self._require_solid("bounds")
        v = self._vrep.vertices
        return np.stack([v.min(0), v.max(0)])

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal (0 for an empty polytope)."""
        self._require_bounded("diagonal")
        v = self._vrep.vertices
        return float(np.linalg.norm(v.max(0) - v.min(0))) if len(v) else 0.0

    def _require_bounded(self, what: str) -> None:
        if not self.is_bounded:
            raise PolysimError(f"polytope: {what} of an unbounded polytope ({len(self.planes)} planes); clip it first")

    def _require_solid(self, what: str) -> None:
        self._require_bounded(what)
        if self.is_empty:
            raise PolysimError(f"polytope: {what} of an empty polytope ({len(self.planes)} planes)")

    # ------------------------------------------------------------------ facets and mesh
    @cached_property
    def _facets(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """(plane indices, ordered vertex loops): one entry per true facet, duplicates dropped.

        A plane is a facet when the vertices on it span a polygon (rank 2); each loop is sorted
        counter-clockwise seen from outside, so a fan over it is outward-wound.
        """
        verts = self._vrep.vertices
        diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
        on = np.abs(self.offsets[None, :] - verts @ self.normals.T) <= INCIDENCE_TOLERANCE * diag
        keep: list[int] = []
        loops: list[np.ndarray] = []
        seen: set[bytes] = set()
        for i in np.flatnonzero(on.sum(axis=0) >= 3):  # loop over planes (few), not points
            idx = np.flatnonzero(on[:, i])
            key = idx.tobytes()
            if key in seen:
                continue
            loop = _ordered_loop(verts[idx], self.normals[i], diag)
            if loop is None:
                continue
            seen.add(key)
            keep.append(int(i))
            loops.append(idx[loop])
        return np.array(keep, dtype=np.int64), loops

    @cached_property
    def _mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        self._require_solid("mesh")
        verts = self._vrep.vertices
        _, loops = self._facets
        faces = np.concatenate(
            [np.stack([np.full(len(lp) - 2, lp[0]), lp[1:-1], lp[2:]], axis=1) for lp in loops]
        ) if loops else np.zeros((0, 3), dtype=np.int64)
        used = np.unique(faces)
        mesh = trimesh.Trimesh(verts, faces, process=False)
        if len(used) != len(verts) or not mesh.is_watertight or not mesh.is_winding_consistent:
            # Near-degenerate planes gave an inconsistent facet set: fall back to Qhull's hull.
            mesh = trimesh.convex.convex_hull(verts)
            return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
        return verts, faces.astype(np.int64)

    def mesh(self) -> trimesh.Trimesh:
        """A new outward-wound, watertight convex triangle mesh (each facet a fan over its corners).

        Raises PolysimError when the polytope is unbounded or empty.
        """
        verts, faces = self._mesh_arrays
        return trimesh.Trimesh(verts.copy(), faces.copy(), process=False)

    @cached_property
    def _hull_moments(self) -> tuple[float, np.ndarray]:
        verts, faces = self._mesh_arrays
        apex = verts.mean(axis=0)
        a, b, c = (verts[faces[:, j]] - apex for j in range(3))
        vol6 = np.einsum("ij,ij->i", a, np.cross(b, c))
        total = float(vol6.sum()) / 6.0
        cen = apex + ((a + b + c) / 4.0 * vol6[:, None]).sum(axis=0) / (6.0 * total)
        return total, cen

    @property
    def volume(self) -> float:
        """Volume (input units cubed); 0 for an empty polytope, PolysimError when unbounded."""
        self._require_bounded("volume")
        if self.is_empty:
            return 0.0
        return self._hull_moments[0]

    @property
    def centroid(self) -> np.ndarray:
        """(3,) centre of mass of the solid (uniform density)."""
        self._require_solid("centroid")
        return self._hull_moments[1].copy()

    # ------------------------------------------------------------------ derived polytopes
    def without_redundant(self) -> "Polytope":
        """The same set with only its facet planes (redundant and duplicate planes dropped).

        Bounded: a plane stays when the vertices on it span a polygon. Unbounded: cdd's LP test.
        Empty polytopes are returned unchanged (no plane is a facet of the empty set).
        """
        if self.is_bounded:
            if self.is_empty:
                return self
            keep, _ = self._facets
            return Polytope(self.planes[np.sort(keep)])
        rows = np.hstack([self.offsets[:, None], -self.normals])
        mat = cdd.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)
        redundant = cdd.redundant_rows(mat)
        keep = np.array([i for i in range(len(rows)) if i not in redundant], dtype=np.int64)
        return Polytope(self.planes[keep])

    def clipped(self, lo: np.ndarray, hi: np.ndarray) -> "Polytope":
        """Intersection with the box ``lo <= x <= hi`` (box planes appended after the own ones)."""
        return Polytope(np.vstack([self.planes, box_planes(lo, hi)]))

    def intersection(self, other: "Polytope") -> "Polytope":
        """The intersection of two polytopes (planes of both, this one's first)."""
        return Polytope(np.vstack([self.planes, other.planes]))

    def transformed(self, transform: np.ndarray) -> "Polytope":
        """The image under an invertible affine 4x4 transform (rigid or similarity typically).

        A point x maps to ``A x + t``; planes map by ``n' ∝ A^-T n``, ``d' = d + n'·t`` (renormalised).
        """
        mat = np.asarray(transform, dtype=np.float64)
        if mat.shape != (4, 4) or not np.all(np.isfinite(mat)) or not np.allclose(mat[3], [0, 0, 0, 1]):
            raise PolysimError(f"polytope: transform must be a finite affine 4x4 matrix, got shape {mat.shape}")
        lin, t = mat[:3, :3], mat[:3, 3]
        if abs(np.linalg.det(lin)) <= 1e-12 * max(1.0, float(np.abs(lin).max())) ** 3:
            raise PolysimError("polytope: transform is singular")
        n_new = self.normals @ np.linalg.inv(lin)  # rows: (A^-T n)^T = n^T A^-1
        scale = np.linalg.norm(n_new, axis=1)
        d_new = (self.offsets + n_new @ t) / scale
        return Polytope(np.hstack([n_new / scale[:, None], d_new[:, None]]))

    def contains_polytope(self, other: "Polytope", tol: float | None = None) -> bool:
        """True when ``other`` lies inside this polytope up to ``tol`` (input units).

        ``tol=None`` means ``INCIDENCE_TOLERANCE`` times the larger of the two diagonals. An empty
        ``other`` is contained in anything. Unbounded ``other``: its rays must also point inward.
        """
        ov = other._vrep
        if other.is_bounded and other.is_empty:
            return True
        if tol is None:
            sizes = [p.diagonal for p in (self, other) if p.is_bounded]
            tol = INCIDENCE_TOLERANCE * max(sizes) if sizes else 0.0
        if len(ov.vertices) and np.any(self.signed_distance(ov.vertices) < -tol):
            return False
        n = self.normals
        if len(ov.rays) and np.any(ov.rays @ n.T > 1e-9 * np.linalg.norm(ov.rays, axis=1)[:, None]):
            return False
        if len(ov.lines) and np.any(np.abs(ov.lines @ n.T) > 1e-9 * np.linalg.norm(ov.lines, axis=1)[:, None]):
            return False
        return True

    # ------------------------------------------------------------------ voxels
    def voxelize(self, origin: np.ndarray, spacing: float | np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
        """(nx, ny, nz) bool mask of the grid cells whose CENTRES are inside.

        The grid's cell (i, j, k) spans ``origin + [i, i+1] * spacing`` (so its centre is
        ``origin + (i + 0.5) * spacing``); ``spacing`` is a scalar or per-axis (3,), input units.
        Only the cells in the polytope's bounding box are tested.
        """
        org = np.asarray(origin, dtype=np.float64).reshape(3)
        step = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,)).copy()
        shp = tuple(int(s) for s in shape)
        if len(shp) != 3 or min(shp) < 0 or np.any(step <= 0) or not np.all(np.isfinite(np.r_[org, step])):
            raise PolysimError(f"polytope: voxelize needs positive spacing and a 3-d shape, got {spacing}, {shape}")
        mask = np.zeros(shp, dtype=bool)
        self._require_bounded("voxelize")
        if self.is_empty or min(shp) == 0:
            return mask
        lo, hi = self.bounds
        i0 = np.clip(np.floor((lo - org) / step - 0.5).astype(np.int64), 0, shp)
        i1 = np.clip(np.ceil((hi - org) / step - 0.5).astype(np.int64) + 1, 0, shp)
        if np.any(i1 <= i0):
            return mask
        axes = [org[a] + (np.arange(i0[a], i1[a]) + 0.5) * step[a] for a in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        inside = self.signed_distance(grid) >= 0.0
        mask[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]] = inside.reshape(tuple(i1 - i0))
        return mask

    def __repr__(self) -> str:
        return f"Polytope({len(self.planes)} planes)"


# ---------------------------------------------------------------------- helpers
def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.size == 3:
        pts = pts.reshape(1, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PolysimError(f"polytope: points must be an (n, 3) array, got shape {pts.shape}")
    return pts


def _dual_hull_vertices(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray | None:
    """Vertices of ``{x : n·x <= d}`` with the origin strictly inside (all ``d > 0``), by polarity.

    The polar set is the convex hull of the dual points ``n_i / d_i``; each of its triangles is a
    vertex, on the three planes of its corners. The vertex is solved from those three planes
    (exact even where Qhull merged nearly coplanar dual facets, which happens for far vertices of
    long, thin polytopes), or read off the facet ``a·y + b = 0`` as ``-a / b`` when that violates
    the planes less. Returns None when the origin is not strictly inside the dual hull (the
    polytope is unbounded, or reaches beyond 1e9 offsets) or the dual points are flat (the normals
    span no volume). A vertex where more than three planes meet comes out repeated; callers merge.
    """
    if len(offsets) < 4 or offsets.min() <= 0.0:
        return None
    dual = normals / offsets[:, None]
    try:
        hull = ConvexHull(dual)
    except QhullError:
        return None
    eq, tri = hull.equations, hull.simplices
    if not np.all(eq[:, 3] < -1e-9 * float(np.abs(dual).max())):
        return None
    polar = -eq[:, :3] / eq[:, 3:]
    mats = normals[tri]
    ok = np.abs(np.linalg.det(mats)) > 1e-12
    solved = polar.copy()
    solved[ok] = np.linalg.solve(mats[ok], offsets[tri[ok]][..., None])[..., 0]
    excess = [np.max(v @ normals.T - offsets[None, :], axis=1) for v in (solved, polar)]
    better = np.isfinite(solved).all(axis=1) & (excess[0] <= excess[1])
    return np.where(better[:, None], solved, polar)


def _inscribed_ball(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(4,) ``x, y, z, r`` maximising r subject to ``n·x + r <= d`` and ``r <= _RADIUS_CAP``.

    ``offsets`` are scaled to at most 1 in magnitude. The LP is always feasible (r is free
    below) and bounded (the cap), so a failure is numerical: HiGHS's own choice of method, then
    its interior point and dual simplex methods are tried before giving up.
    """
    a_ub = np.hstack([normals, np.ones((len(offsets), 1))])
    bounds = [(None, None)] * 3 + [(None, _RADIUS_CAP)]
    res = None
    for method in ("highs", "highs-ipm", "highs-ds"):
        res = linprog(c=[0.0, 0.0, 0.0, -1.0], A_ub=a_ub, b_ub=offsets, bounds=bounds, method=method)
        if res.status == 0 and res.x is not None:
            return np.asarray(res.x, dtype=np.float64)
    raise PolysimError(f"polytope: inscribed-ball LP failed on {len(offsets)} planes ({res.message})")


def _components(points: np.ndarray, radius: float) -> np.ndarray:
    """Label of each row's connected component, linking rows closer than ``radius``."""
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _component_means(rows: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean row of each component, components ordered by their first row."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    sums = np.zeros((len(first), rows.shape[1]))
    np.add.at(sums, inverse, rows)
    means = sums / np.bincount(inverse)[:, None]
    return means[np.argsort(first)]


def _merge_vertices(verts: np.ndarray) -> np.ndarray:
    """Merge vertices closer than ``MERGE_TOLERANCE`` of the diagonal (cluster means, stable order)."""
    if len(verts) < 2:
        return verts
    diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    return _component_means(verts, _components(verts, MERGE_TOLERANCE * max(diag, 1e-300)))


def merge_planes(planes: np.ndarray, diag: float, tol: float = 1e-6) -> np.ndarray:
    """(k', 4) the distinct planes of ``planes`` (unit-normal rows), in first-seen order.

    Rows whose normals differ by less than ``tol`` and offsets by less than ``tol * diag`` (chains
    included) are one plane, their mean renormalised. ``diag`` is the object's size, input units.
    """
    planes = np.asarray(planes, dtype=np.float64).reshape(-1, 4)
    if len(planes) < 2:
        return planes.copy()
    key = np.hstack([planes[:, :3], planes[:, 3:] / max(diag, 1e-300)])
    merged = _component_means(planes, _components(key, tol))
    merged /= np.linalg.norm(merged[:, :3], axis=1)[:, None]
    return merged


def _ordered_loop(points: np.ndarray, normal: np.ndarray, diag: float) -> np.ndarray | None:
    """Order of ``points`` (coplanar, convex position) counter-clockwise about ``normal``.

    Returns None when they do not span a polygon. Points collinear with their neighbours are
    dropped so the loop has no degenerate corners.
    """
    u = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.5:
        u = np.cross(normal, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    rel = points - points.mean(axis=0)
    xy = np.stack([rel @ u, rel @ v], axis=1)
    order = np.argsort(np.arctan2(xy[:, 1], xy[:, 0]), kind="stable")
    xy = xy[order]
    prev, nxt = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
    cross = (xy[:, 0] - prev[:, 0]) * (nxt[:, 1] - xy[:, 1]) - (xy[:, 1] - prev[:, 1]) * (nxt[:, 0] - xy[:, 0])
    keep = cross > (INCIDENCE_TOLERANCE * diag) ** 2
    if keep.sum() < 3:
        return None
    return order[keep]


# ---------------------------------------------------------------------- unions (manifold3d)
def to_manifold(part: Polytope | trimesh.Trimesh) -> manifold3d.Manifold:
    """A manifold3d solid (double precision) of a bounded polytope or a closed triangle mesh.

    Empty polytopes give an empty manifold; unbounded ones and open meshes raise PolysimError.
    """
    if isinstance(part, Polytope):
        if part.is_bounded and part.is_empty:
            return manifold3d.Manifold()
        verts, faces = part._mesh_arrays
    elif isinstance(part, trimesh.Trimesh):
        verts, faces = np.asarray(part.vertices), np.asarray(part.faces)
    else:
        raise PolysimError(f"union: expected a Polytope or trimesh.Trimesh, got {type(part).__name__}")
    try:
        return _manifold(verts, faces)
    except manifold3d.ManifoldError as exc:
        raise PolysimError(f"union: a part is not a closed manifold mesh ({exc})") from exc


def _manifold(verts: np.ndarray, faces: np.ndarray) -> manifold3d.Manifold:
    """Weld coincident vertices (``Mesh64.merge``: manifold3d 4 refuses triangle soups), then build.
    Fresh writable copies: nanobind refuses read-only arrays (trimesh's cached ones are)."""
    mesh = manifold3d.Mesh64(
        vert_properties=np.array(verts, dtype=np.float64, order="C"),
        tri_verts=np.array(faces, dtype=np.uint64, order="C"),
    )
    return manifold3d.Manifold(mesh.merge())


def union_manifold(parts: Sequence[Polytope | trimesh.Trimesh]) -> manifold3d.Manifold:
    """The boolean union of convex parts (or closed meshes) as one manifold3d solid."""
    solids = [to_manifold(p) for p in parts]
    if not solids:
        return manifold3d.Manifold()
    return manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add)


def manifold_to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """A manifold3d solid as an outward-wound trimesh (double precision vertices)."""
    mesh = solid.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    return trimesh.Trimesh(verts, np.asarray(mesh.tri_verts, dtype=np.int64), process=False)


def union_mesh(parts: Sequence[Polytope | trimesh.Trimesh]) -> trimesh.Trimesh:
    """The boundary of the union of ``parts`` (overlaps resolved by manifold3d) as a trimesh."""
    return manifold_to_trimesh(union_manifold(parts))
