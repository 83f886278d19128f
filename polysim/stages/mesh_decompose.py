"""A mesh's solid split into convex parts that each agree with it within a tolerance.

Approximate convex decomposition on the winding-number solid (``polysim.io.mesh_solid``): the
piece whose hull disagrees most with the solid is cut by a plane, repeatedly, until every piece's
hull is within ``tolerance`` of the solid (or ``max_parts`` is reached); on a closed mesh a hull
must also hold at most ``gap_share`` of its volume over concave stretches of the surface. Cut
candidates are the mesh's own coplanar face groups (so flat-faced meshes split exactly along their faces) and
axis-aligned planes through the piece; the cut that minimises the two hulls' total volume wins.
Each part is the convex hull of its piece's surface points and its cut sections, reduced to at most
``max_hull_vertices`` vertices by greedy farthest-point selection (each added vertex is the one
farthest outside the hull so far), so a budget yields the best-fitting hull of that size rather
than a truncation; its planes are the hull's facets. Finally neighbouring parts whose joint hull
is still within the tolerance are merged.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from polysim.errors import PolysimError
from polysim.geometry.polytope import merge_planes
from polysim.io.mesh_solid import MeshSolid
from polysim.util.deadline import Deadline, expired

#: Surface points this close to a cut plane (fraction of the diagonal) go to their solid's side.
ON_PLANE = 1e-6
#: Points may lie this far (fraction of the tolerance) outside a fitted hull (``fit_hull``'s stop).
FIT_SLACK = 0.1
#: The merge fits pairs in screen order until the best fitted pair's badness is this much below the
#: next pair's screen (a fitted joint hull may rank up to about this much better than its screen).
RANK_SLACK = 0.1
#: Physics engines' limit on triangles per convex hull (PhysX); 2·V − 4 triangles for V vertices.
MAX_HULL_FACES = 255


@dataclass(frozen=True)
class DecomposeConfig:
    """Settings of :func:`decompose`.

    Attributes:
        tolerance: largest distance a part may reach outside the solid, or a surface point may
            lie outside its part (fraction of the bounding-box diagonal); smaller gives more parts.
        max_hull_vertices: vertices per part at most (count); 64 is PhysX's GPU limit.
        max_hull_faces: polygon faces (coplanar triangles merged) per part at most (count, at
            most 255, PhysX's limit; 64 vertices make at most 124 triangles, so it binds only
            when set lower).
        max_parts: parts at most (count), None for no limit.
        axis_cuts: axis-aligned cut positions tried per axis at each split (count).
        plane_cuts: the mesh's own planes tried at each split, largest first (count).
        score_points: surface points used to score a cut (count; a fixed stride subsample).
        merge: merge neighbouring parts whose joint hull stays within the tolerance.
        gap_share: on a closed (watertight) mesh, largest share of a part's volume that may lie
            between it and concave stretches of the mesh's surface (fraction; None: not limited).
            A thin part bridging a wide shallow concavity is within the distance tolerance yet
            holds much empty volume; open meshes' solids are a winding-number guess whose volume
            is no measure, so there only the tolerance applies.
    """

    tolerance: float = 0.02
    max_hull_vertices: int = 64
    max_hull_faces: int = MAX_HULL_FACES
    max_parts: int | None = None
    axis_cuts: int = 7
    plane_cuts: int = 12
    score_points: int = 1500
    merge: bool = True
    gap_share: float | None = 0.015

    def __post_init__(self) -> None:
        if not (isinstance(self.tolerance, (int, float)) and 0.0 < self.tolerance < 1.0):
            raise PolysimError(f"config: tolerance must be a fraction of the diagonal in (0, 1), got {self.tolerance!r}")
        if not (isinstance(self.max_hull_vertices, int) and self.max_hull_vertices >= 4):
            raise PolysimError(f"config: max_hull_vertices must be an integer >= 4, got {self.max_hull_vertices!r}")
        if not (isinstance(self.max_hull_faces, int) and 4 <= self.max_hull_faces <= MAX_HULL_FACES):
            raise PolysimError(f"config: max_hull_faces must be an integer in [4, {MAX_HULL_FACES}], got {self.max_hull_faces!r}")
        if self.gap_share is not None and not (isinstance(self.gap_share, (int, float)) and 0.0 < self.gap_share < 1.0):
            raise PolysimError(f"config: gap_share must be a fraction in (0, 1) or None, got {self.gap_share!r}")
        if self.max_parts is not None and not (isinstance(self.max_parts, int) and self.max_parts >= 1):
            raise PolysimError(f"config: max_parts must be a positive integer or None, got {self.max_parts!r}")


@dataclass(frozen=True)
class Hull:
    """One convex part: (m, 3) vertices, (f, 3) outward triangles, (k, 4) facet planes
    ``n·x <= d``; ``error`` its disagreement with the solid (input units), found at ``worst``;
    ``budget_cost`` the largest distance of a hull point outside the reduced hull (0 when the
    vertex budget did not bind); ``gap`` the volume it holds over concave stretches of the
    solid's boundary (``_Decomposer.gap_volume``, input units cubed; 0 when not measured)."""

    vertices: np.ndarray
    faces: np.ndarray
    planes: np.ndarray
    error: float
    budget_cost: float
    volume: float
    worst: np.ndarray | None = None
    gap: float = 0.0


@dataclass
class _Piece:
    surface: np.ndarray  # (n, 3) mesh surface points of this piece
    outward: np.ndarray  # (n, 3) their normals away from the solid
    boundary: np.ndarray  # (n,) bool, on the solid's boundary (not an internal face)
    section: np.ndarray  # (s, 3) points on its cut faces
    cells: np.ndarray  # (c, 3) centres of the solid's inside cells in this piece
    hull: Hull | None = None


@dataclass(frozen=True)
class Decomposition:
    """The parts and what bound them: ``bound`` is "tolerance", "max_parts" or "max_hull_vertices"
    (a list of the budgets that bound), ``error`` the largest part error (fraction of diagonal)."""

    hulls: list[Hull]
    info: dict = field(default_factory=dict)


def fit_hull(points: np.ndarray, max_vertices: int, stop: float,
             max_faces: int = MAX_HULL_FACES) -> tuple[np.ndarray, float]:
    """(vertex rows of ``points``, cost): the convex hull of ``points`` with at most ``max_vertices``
    vertices and ``max_faces`` polygons, vertices chosen greedily (farthest outside first) until
    every point is within ``stop`` of it; ``cost`` is the largest distance of a point outside the
    chosen hull (input units)."""
    hull = ConvexHull(points)
    cand = points[hull.vertices]
    diag = float(np.linalg.norm(np.ptp(cand, axis=0)))
    limit = min(max_vertices, (MAX_HULL_FACES + 4) // 2)  # triangles 2V - 4 stay within 255 too
    start = [int(np.argmin(cand[:, 0])), int(np.argmax(cand[:, 0]))]
    line = cand[start[1]] - cand[start[0]]
    off = np.linalg.norm(np.cross(cand - cand[start[0]], line), axis=1)
    start.append(int(np.argmax(off)))
    normal = np.cross(cand[start[1]] - cand[start[0]], cand[start[2]] - cand[start[0]])
    start.append(int(np.argmax(np.abs((cand - cand[start[0]]) @ normal))))
    chosen = list(dict.fromkeys(start))
    previous, single = None, False
    while True:
        try:
            h = ConvexHull(cand[chosen])
        except QhullError:  # degenerate seed: fall back to the full hull's first vertices
            chosen = list(range(min(limit, len(cand), 4)))
            h = ConvexHull(cand[chosen])
        planes = h.equations.copy()
        planes[:, 3] *= -1.0
        if previous is not None and _polygons_exceed(planes, diag, min(max_faces, MAX_HULL_FACES)):
            chosen = previous  # the face budget binds: back to the last hull within it, then one at a time
            if single:
                break
            single = True
            continue
        previous = list(chosen)
        dist = cand @ h.equations[:, :3].T + h.equations[:, 3]
        far = dist.max(axis=1)
        cost = max(float(far.max()), 0.0)
        if cost <= stop or len(chosen) >= limit:
            break
        # the farthest point of each facet that still misses one, farthest first (a quickhull
        # step); at most a quarter of the remaining budget per round keeps the choice greedy
        owner = np.argmax(dist, axis=0)
        best = np.unique(owner[dist[owner, np.arange(dist.shape[1])] > stop])
        best = best[np.argsort(-far[best], kind="stable")]
        chosen.extend(best[: 1 if single else max(1, (limit - len(chosen)) // 4)].tolist())
    h = ConvexHull(cand[chosen])
    cost = max(float((cand @ h.equations[:, :3].T + h.equations[:, 3]).max()), 0.0)
    return cand[sorted(chosen)], cost


def _polygons_exceed(planes: np.ndarray, diag: float, limit: int) -> bool:
    """True when the facet planes form more than ``limit`` polygons (``merge_planes``' count). The
    triangles, then the planes' distinct cells of a quarter of its tolerance (at least as many as
    it merges them into), are cheaper upper bounds tried first."""
    if len(planes) <= limit:
        return False
    key = np.hstack([planes[:, :3], planes[:, 3:] / max(diag, 1e-300)])
    if len(np.unique(np.floor(key / 2.5e-7).astype(np.int64), axis=0)) <= limit:
        return False
    return len(merge_planes(planes, diag)) > limit


def _hull_mesh(vertices: np.ndarray, diag: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(vertices, outward faces, merged facet planes, volume) of the convex hull of ``vertices``."""
    h = ConvexHull(vertices)
    used = np.unique(h.simplices)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    verts = vertices[used]
    faces = remap[h.simplices]
    tri = verts[faces]
    wrong = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), h.equations[:, :3]) < 0
    faces[wrong] = faces[wrong][:, ::-1]
    planes = h.equations.copy()
    planes[:, 3] *= -1.0
    return verts, faces.astype(np.int64), merge_planes(planes, diag), float(h.volume)


def _sections(centres: np.ndarray, signed: np.ndarray, normal: np.ndarray, half: float, eps: float):
    """Each side's cut face: its own cells next to the plane, projected onto it (a cell of one side
    says nothing about the other side's section where the piece is not convex). Cells centred on
    the plane (within ``eps``) may be on either side of the solid's boundary and are left out."""
    out = []
    for mask in ((signed < -eps) & (signed >= -half), (signed > eps) & (signed <= half)):
        out.append(centres[mask] - signed[mask][:, None] * normal)
    return out


class _Decomposer:
    def __init__(self, solid: MeshSolid, config: DecomposeConfig, deadline: Deadline | None = None):
        self.solid, self.config, self.deadline = solid, config, deadline
        self.tol = config.tolerance * solid.diagonal
        self.planar = bool(solid.info.get("planar"))
        shape = np.array(solid.inside.shape)
        self.shape = shape
        self.inside_flat = solid.inside.reshape(-1)
        # over-reach is judged on the cells that could matter: farther than a quarter of the
        # tolerance beyond a cell's slack, on every other cell along each axis
        coarse = np.zeros(solid.inside.shape, dtype=bool)
        coarse[::2, ::2, ::2] = True
        dist = solid.outside_distance.reshape(-1)
        far = np.flatnonzero((dist > solid.spacing + 0.25 * self.tol) & coarse.reshape(-1))
        # farthest first (ties in grid order), so the first cell a hull holds is its over-reach
        order = np.argsort(-dist[far], kind="stable")
        self.far_index = np.column_stack(np.unravel_index(far[order], solid.inside.shape)).astype(np.int32)
        self.far_dist = dist[far[order]]
        # closed meshes: their volume is what fidelity measures, so a part's gap counts too
        self.gap_share = config.gap_share if solid.info.get("watertight") else None
        self.point_area = float(solid.info.get("area", 0.0)) / max(len(solid.surface), 1)

    def gap_volume(self, piece: _Piece, planes: np.ndarray, stride: int = 1) -> float:
        """Volume between the part and the piece's true boundary where that dips inside it: each
        (``stride``-th) boundary point's depth beyond the hull fit's own slack times the surface
        area it stands for (the mesh's area shared equally by its surface points; input units
        cubed). Exact where the grid is not: a shallow gap over a
        wide concave stretch holds a large share of a thin part's volume."""
        if not len(piece.surface):
            return 0.0
        surface = piece.surface[::stride][piece.boundary[::stride]]
        return self.gap_depth(-(surface @ planes[:, :3].T - planes[:, 3]).max(axis=1)) * self.point_area * stride

    def gap_depth(self, inner: np.ndarray) -> float:
        """Summed depth of boundary points beyond the hull fit's slack (``inner``: their depths
        inside the hull, input units)."""
        return float(np.clip(inner - FIT_SLACK * self.tol, 0.0, None).sum())

    def badness(self, hull: Hull) -> float:
        """How far a part is from acceptable: over 1 when its error exceeds the tolerance or its
        empty volume exceeds its share of the part's volume."""
        bad = hull.error / self.tol
        if self.gap_share is not None:
            bad = max(bad, hull.gap / (self.gap_share * max(hull.volume, 1e-300)))
        return bad

    def centres(self, flat: np.ndarray) -> np.ndarray:
        return self.solid.cell_centres(np.column_stack(np.unravel_index(flat, tuple(self.shape))))

    def hull_of(self, piece: _Piece, points: np.ndarray | None = None, stride: int = 1) -> Hull:
        """The piece's part and its error against the solid: the hull of ``points`` (default: the
        piece's surface and section points), judged on every ``stride``-th surface point."""
        s = self.solid
        pts = points
        if pts is None:
            pts = np.vstack([piece.surface, piece.section]) if len(piece.section) else piece.surface
        if len(pts) < 4:
            pts = np.vstack([pts, piece.cells])
        chosen, cost = fit_hull(pts, self.config.max_hull_vertices, FIT_SLACK * self.tol, self.config.max_hull_faces)
        verts, faces, planes, volume = _hull_mesh(chosen, s.diagonal)
        error, worst = self.error(piece, planes, verts.min(axis=0), verts.max(axis=0), stride)
        gap = self.gap_volume(piece, planes, stride) if self.gap_share is not None else 0.0
        return Hull(verts, faces, planes, error, cost, volume, worst, gap)

    def error(self, piece: _Piece, planes: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              stride: int = 1) -> tuple[float, np.ndarray | None]:
        """(error, where) of a hull (``planes``, bounding box ``lo``-``hi``) against the piece: the
        worst of how far it reaches outside the solid, how far the piece's surface points (every
        ``stride``-th) lie outside it and how deep its true-boundary points lie inside it."""
        s = self.solid
        # over-reach: cells outside the solid but inside the hull, by their distance to the solid;
        # the far cells are sorted farthest first, so the first chunk with a hit holds the maximum
        over, worst = 0.0, None
        if not self.planar:  # exact: a polyhedral piece's hull covers empty space only where its boundary dips
            over, worst = self.over_reach(planes, lo, hi)
        # under-reach: the piece's surface points outside the hull
        worst = None if over == 0.0 else worst
        under = depth = 0.0
        surface, boundary = piece.surface[::stride], piece.boundary[::stride]
        if len(surface):
            miss = (surface @ planes[:, :3].T - planes[:, 3]).max(axis=1)  # > 0: outside the hull
            if miss.max() > max(over, 0.0):
                under, worst = float(miss.max()), surface[int(np.argmax(miss))]
            # concavity: boundary points deep inside the hull mean the piece is not convex there
            inner = np.where(boundary, -miss, 0.0)
            if inner.max() > max(over, under):
                depth, worst = float(inner.max()), surface[int(np.argmax(inner))]
        return max(over, under, depth), worst

    def over_reach(self, planes: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   beyond: float = 0.0) -> tuple[float, np.ndarray | None]:
        """(distance, where) of the farthest far cell inside the hull (``planes``, bounding box
        ``lo``-``hi``) less a cell's slack, (0, None) when it holds none; only cells whose
        over-reach exceeds ``beyond`` are looked at (a screen needs no smaller answer)."""
        s = self.solid
        count = int(np.searchsorted(-self.far_dist, -(beyond + s.spacing), side="left"))
        first = np.ceil((lo - s.origin) / s.spacing)
        last = np.floor((hi - s.origin) / s.spacing)
        index = self.far_index[:count]
        inbox = np.flatnonzero(np.all((index >= first) & (index <= last), axis=1))
        for start in range(0, len(inbox), 4096):
            rows = inbox[start:start + 4096]
            cen = s.cell_centres(index[rows])
            hit = (cen @ planes[:, :3].T <= planes[:, 3]).all(axis=1)
            if hit.any():
                return float(self.far_dist[rows[np.argmax(hit)]]) - s.spacing, cen[np.argmax(hit)]
        return 0.0, None

    def _surface_side(self, surface: np.ndarray, outward: np.ndarray, normal: np.ndarray, offset: float):
        """(n,) signed side of surface points; points on the plane go to the side their solid is on."""
        return surface @ normal - offset - ON_PLANE * self.solid.diagonal * (outward @ normal)

    def _side_points(self, piece: _Piece, normal: np.ndarray, offset: float, stride: int):
        """Both sides' hull points of a cut (surface subsample, old sections, new section)."""
        half = self.solid.spacing * float(np.abs(normal).sum())
        sp = piece.surface[::stride]
        s_sp = self._surface_side(sp, piece.outward[::stride], normal, offset)
        sec = piece.section[::stride]
        s_sec = sec @ normal - offset if len(sec) else np.zeros(0)
        cen = piece.cells
        s_cen = cen @ normal - offset
        cut_a, cut_b = _sections(cen, s_cen, normal, half, ON_PLANE * self.solid.diagonal)
        return ([np.vstack([sp[s_sp < 0], sec[s_sec < 0], cut_a]), np.vstack([sp[s_sp >= 0], sec[s_sec >= 0], cut_b])],
                s_cen)

    def candidates(self, piece: _Piece) -> list[tuple[np.ndarray, float]]:
        """Cut planes to try: the mesh's own planes through the piece (only those on a flat-faced
        mesh) and axis-aligned planes at even steps across it."""
        cen = piece.cells
        span = cen if len(cen) else piece.surface
        lo, hi = span.min(axis=0), span.max(axis=0)
        planar = self.planar
        out = [] if planar else self._axis_cuts(lo, hi)
        if not planar and piece.hull is not None and piece.hull.worst is not None:
            out += [(np.eye(3)[axis], float(piece.hull.worst[axis])) for axis in range(3)]  # through the worst spot
        tried = 0
        for plane in self.solid.planes:
            if tried >= self.config.plane_cuts and not planar:
                break
            s = (piece.surface if planar else cen) @ plane[:3] - plane[3]  # thin walls have few cells
            eps = ON_PLANE * self.solid.diagonal
            below, above = np.count_nonzero(s < -eps), np.count_nonzero(s > eps)
            if min(below, above) >= max(8, 0.02 * len(s)):
                out.append((plane[:3].copy(), float(plane[3])))
                tried += 1
        return out if out else self._axis_cuts(lo, hi)

    def _axis_cuts(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, float]]:
        out = []
        for axis in range(3):
            if hi[axis] - lo[axis] < 2 * self.solid.spacing:
                continue
            n = np.eye(3)[axis]
            for t in (np.arange(self.config.axis_cuts) + 1) / (self.config.axis_cuts + 1):
                out.append((n, float(lo[axis] + t * (hi[axis] - lo[axis]))))
        return out

    def split(self, piece: _Piece) -> tuple[_Piece, _Piece] | None:
        """The piece's best cut into two, None when no cut divides it or the deadline passes
        while the cuts are scored (one reading per cut)."""
        stride = max(1, len(piece.surface) // self.config.score_points)
        best = None
        for normal, offset in self.candidates(piece):
            if expired(self.deadline):
                return None
            sides, s_cen = self._side_points(piece, normal, offset, stride)
            n_below = np.count_nonzero(s_cen < 0)
            if (not self.planar and (n_below == 0 or n_below == len(s_cen))) or min(len(sides[0]), len(sides[1])) < 4:
                continue
            try:
                score = sum(ConvexHull(p).volume for p in sides)
            except QhullError:
                continue
            if best is None or score < best[0] - 1e-12 * self.solid.diagonal**3:
                best = (score, normal, offset)
        if best is None:
            return None
        _, normal, offset = best
        half = self.solid.spacing * float(np.abs(normal).sum())
        cen = piece.cells
        s_cen = cen @ normal - offset
        cut_a, cut_b = _sections(cen, s_cen, normal, half, ON_PLANE * self.solid.diagonal)
        below_sp = self._surface_side(piece.surface, piece.outward, normal, offset) < 0
        below_sec = piece.section @ normal - offset < 0
        eps = ON_PLANE * self.solid.diagonal
        return (_Piece(piece.surface[below_sp], piece.outward[below_sp], piece.boundary[below_sp], np.vstack([piece.section[below_sec], cut_a]),
                       piece.cells[s_cen < -eps]),
                _Piece(piece.surface[~below_sp], piece.outward[~below_sp], piece.boundary[~below_sp], np.vstack([piece.section[~below_sec], cut_b]),
                       piece.cells[s_cen > eps]))

    def run(self) -> Decomposition:
        cells = self.centres(np.flatnonzero(self.inside_flat))
        root = _Piece(self.solid.surface, self.solid.surface_normals, self.solid.boundary, np.zeros((0, 3)), cells)
        root.hull = self.hull_of(root)
        done: list[_Piece] = []
        heap = [(-self.badness(root.hull), 0, root)]
        counter = 1
        max_parts = self.config.max_parts
        bound = "tolerance"
        while heap:
            err, _, piece = heap[0]
            if -err <= 1.0:
                break
            if max_parts is not None and len(heap) + len(done) >= max_parts:
                bound = "max_parts"
                break
            if expired(self.deadline):  # the worst piece is split first, so the pieces so far are the best cut
                bound = "time_limit"
                break
            heapq.heappop(heap)
            pair = self.split(piece) if len(piece.cells) >= 16 or (self.planar and len(piece.surface) >= 16) else None
            if pair is None and expired(self.deadline):  # cut short while scoring cuts: the piece stays whole
                done.append(piece)
                bound = "time_limit"
                break
            if pair is None:
                done.append(piece)
                continue
            for child in pair:
                if len(child.cells) == 0 and len(child.surface) < 4:
                    continue
                child.hull = self.hull_of(child)
                heapq.heappush(heap, (-self.badness(child.hull), counter, child))
                counter += 1
        pieces = done + [p for _, _, p in sorted(heap, key=lambda t: t[1])]
        if self.config.merge and not expired(self.deadline):
            pieces = self.merge(pieces)
        hulls = sorted((p.hull for p in pieces), key=lambda h: -h.volume)
        error = max(h.error for h in hulls) / self.solid.diagonal
        budget = max(h.budget_cost for h in hulls) / self.solid.diagonal
        bounds = [bound] if bound != "tolerance" or error <= self.config.tolerance else ["resolution"]
        limit = min(self.config.max_hull_vertices, (MAX_HULL_FACES + 4) // 2)
        bound_hulls = [h for h in hulls if h.budget_cost > 0.1 * self.tol]
        budget_bound = len(bound_hulls)
        if any(len(h.vertices) >= limit for h in bound_hulls):
            bounds.append("max_hull_vertices")
        if any(len(h.vertices) < limit for h in bound_hulls):
            bounds.append("max_hull_faces")
        return Decomposition(hulls, {"bound": bounds, "error": error, "budget_cost": budget,
                                     "budget_bound_hulls": budget_bound, "parts": len(hulls)})

    @staticmethod
    def _joint(a: _Piece, b: _Piece) -> _Piece:
        """The union of two pieces (its hull not yet fitted)."""
        return _Piece(np.vstack([a.surface, b.surface]), np.vstack([a.outward, b.outward]),
                      np.concatenate([a.boundary, b.boundary]), np.vstack([a.section, b.section]),
                      np.vstack([a.cells, b.cells]))

    def merge(self, pieces: list[_Piece]) -> list[_Piece]:
        """Greedily merge touching pieces whose joint hull stays within the tolerance, the pair with
        the least badness first: pairs are screened by the hull of their two parts' vertices
        (judged on a surface subsample) and fitted in screen order only as far as the choice of
        the best needs; the pair taken is fitted and judged in full."""
        gap = 2.0 * self.solid.spacing
        alive = dict(enumerate(pieces))
        box = {k: (p.hull.vertices.min(0), p.hull.vertices.max(0)) for k, p in alive.items()}
        ranked: list[tuple[float, int, int]] = []  # (screen badness, i, j), a heap

        def consider(i: int, j: int) -> None:
            if np.any(box[i][0] > box[j][1] + gap) or np.any(box[j][0] > box[i][1] + gap):
                return
            a, b = alive[i], alive[j]
            # the fitted part lies within a tenth of the tolerance of the full hull, so a full
            # hull far over the tolerance cannot pass; the surface tests go before the grid's
            stride = max(1, (len(a.surface) + len(b.surface)) // self.config.score_points)
            skip = (-len(a.surface)) % stride  # b's rows of the joint's every stride-th
            surface = np.vstack([a.surface[::stride], b.surface[skip::stride]])
            boundary = np.concatenate([a.boundary[::stride], b.boundary[skip::stride]])
            points = np.vstack([a.hull.vertices, b.hull.vertices])
            try:
                full = ConvexHull(points)
            except QhullError:
                return
            planes = np.column_stack([full.equations[:, :3], -full.equations[:, 3]])
            limit = 1.25
            miss = (surface @ planes[:, :3].T - planes[:, 3]).max(axis=1)  # > 0: outside the hull
            bad = max(float(miss.max()), float(np.where(boundary, -miss, 0.0).max()), 0.0) / self.tol if len(miss) else 0.0
            if bad > limit:
                return
            if self.gap_share is not None:
                gap_volume = self.gap_depth(-miss[boundary]) * self.point_area * stride
                bad = max(bad, gap_volume / (self.gap_share * max(full.volume, 1e-300)))
                if bad > limit:
                    return
            if not self.planar:
                bad = max(bad, self.over_reach(planes, points.min(axis=0), points.max(axis=0), bad * self.tol)[0] / self.tol)
                if bad > limit:
                    return
            heapq.heappush(ranked, (bad, i, j))

        keys = sorted(alive)
        for x, i in enumerate(keys):
            if expired(self.deadline):  # no pair is taken past it
                return pieces
            for j in keys[x + 1:]:
                consider(i, j)
        next_key = len(pieces)
        fitted: list[tuple[float, int, int, _Piece]] = []  # (badness of the fitted joint on the subsample, i, j, joint)
        while not expired(self.deadline):
            # fit pairs in screen order until the best fitted one ranks before every pair not yet fitted
            while True:
                while fitted and not (fitted[0][1] in alive and fitted[0][2] in alive):
                    heapq.heappop(fitted)
                if not ranked or (fitted and fitted[0][0] + RANK_SLACK <= ranked[0][0]):
                    break
                _, i, j = heapq.heappop(ranked)
                if i in alive and j in alive:
                    joint = self._joint(alive[i], alive[j])
                    stride = max(1, len(joint.surface) // self.config.score_points)
                    joint.hull = self.hull_of(joint, np.vstack([alive[i].hull.vertices, alive[j].hull.vertices]), stride)
                    if self.badness(joint.hull) <= 1.0:
                        heapq.heappush(fitted, (self.badness(joint.hull), i, j, joint))
            if not fitted:
                break
            _, i, j, joint = heapq.heappop(fitted)
            joint.hull = self.hull_of(joint)
            if self.badness(joint.hull) > 1.0:  # the screen was optimistic: keep the two parts
                fitted = [e for e in fitted if not {e[1], e[2]} & {i, j}]  # nor do they merge with the others
                ranked = [e for e in ranked if not {e[1], e[2]} & {i, j}]
                heapq.heapify(fitted)
                heapq.heapify(ranked)
                continue
            del alive[i], alive[j]
            alive[next_key] = joint
            box[next_key] = (joint.hull.vertices.min(0), joint.hull.vertices.max(0))
            for k in sorted(alive):
                if k != next_key:
                    consider(k, next_key)
            next_key += 1
        return [alive[k] for k in sorted(alive)]


def inside_fractions(solid: MeshSolid, hulls: list[Hull], block: int = 4) -> list[float]:
    """Fraction of each hull's volume inside the solid: the solid's cells inside the hull over the
    hull's volume in cells (1 for a hull thinner than a cell). Cells are grouped in blocks of
    ``block`` cells a side: a block whose bounding sphere lies inside (outside) the hull counts
    whole (not at all), only the cells of the blocks it crosses are tested one by one."""
    cells = np.argwhere(solid.inside)
    key = cells // block
    order = np.lexsort(key.T[::-1])
    cells, key = cells[order], key[order]
    starts = np.flatnonzero(np.concatenate([[True], np.any(key[1:] != key[:-1], axis=1)]))
    counts = np.diff(np.append(starts, len(cells)))
    blocks = key[starts]
    centre = solid.origin + (blocks * block + 0.5 * (block - 1)) * solid.spacing
    radius = 0.5 * np.sqrt(3.0) * (block - 1) * solid.spacing
    out = []
    for hull in hulls:
        n, d = hull.planes[:, :3], hull.planes[:, 3]
        lo = (hull.vertices.min(axis=0) - solid.origin) / solid.spacing
        hi = (hull.vertices.max(axis=0) - solid.origin) / solid.spacing
        near = np.flatnonzero(np.all((blocks * block <= hi + 1) & (blocks * block + block >= lo - 1), axis=1))
        value = (centre[near] @ n.T - d).max(axis=1)
        count = int(counts[near[value <= -radius]].sum())
        cross = near[np.abs(value) < radius]
        rows = np.concatenate([np.arange(starts[b], starts[b] + counts[b]) for b in cross]) if len(cross) else np.zeros(0, int)
        for first in range(0, len(rows), 65536):  # blocks bound memory
            cen = solid.cell_centres(cells[rows[first:first + 65536]])
            count += int(np.count_nonzero((cen @ n.T <= d).all(axis=1)))
        cells_in_hull = hull.volume / solid.spacing**3
        out.append(1.0 if cells_in_hull < 1.0 else float(min(1.0, count / cells_in_hull)))
    return out


def decompose(solid: MeshSolid, config: DecomposeConfig | None = None,
              deadline: Deadline | None = None) -> Decomposition:
    """Convex parts of ``solid`` within ``config.tolerance`` and its budgets (see the module); once
    ``deadline`` is spent no piece is split or merged any more ("time_limit" in ``info["bound"]``)."""
    return _Decomposer(solid, DecomposeConfig() if config is None else config, deadline).run()
