"""Adaptive plane arrangement (step 1 of the exact solver): a BSP of the problem box by the fitted planes.

Only cells the target surface crosses ("mixed": surface points deep inside the cell, or target
samples clearly inside and clearly outside) are split, so the space outside the solid stays a few
big cells and the count follows the surface complexity, not the n³ of the full arrangement. Inside
cells are then refined by the planes that cut them, so that every convex part bounded by the planes
(a T's bar running through its stem, the overlap of two crossing boxes) is a union of cells.

A cell is kept as its vertices plus their constraint incidence (which of the box and fitted planes
each vertex lies on). Cutting a cell by a plane is then a vectorised clip: the vertices on each side
plus the crossing points of the edges, an edge being two vertices sharing two constraints (two
distinct supporting planes of a convex polytope meet it in at most an edge). No vertex enumeration
(cdd) runs per cell.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from polysim.solvers.problem import ClusterProblem
from polysim.geometry.frames import box_planes
from polysim.util.deadline import Deadline, expired
from polysim.util.progress import Progress
from polysim.solvers.exact.config import ExactConfig
from polysim.solvers.exact.labelling import cell_is_inside

#: Vertex-to-plane distance (fraction of the box diagonal) below which a vertex lies on a plane.
ON_PLANE = 1e-9
#: Cosine of the largest angle between a point normal and a plane normal for the point to support it.
SUPPORT_COS = np.cos(np.radians(45.0))
#: Cosine of the largest angle between a point normal and a cell facet's normal for the point to lie
#: on that facet (60°: crease and corner samples carry the mean normal of their planes, 45°-55° off).
ON_FACET_COS = 0.5
#: Facet votes conflict (the cell is mixed) when the minority is at least this share of them (and
#: at least ``min_points``): a few noisy votes near a big cell's edges are not a crossing surface.
CONFLICT_SHARE = 0.1
#: Number of box constraints (rows 0..5 of every constraint matrix: -x, +x, -y, +y, -z, +z).
N_BOX = 6


@dataclass(frozen=True, eq=False)
class Cell:
    """One convex cell of the arrangement.

    Attributes:
        vertices: (m, 3) corner coordinates, input units.
        incidence: (m, C) bool, vertex i lies on constraint c.
        signs: (C,) int8 per constraint: +1 the cell is on the inner side ``n·x <= d``, -1 on the
            outer side, 0 not one of its constraints (box rows are always +1).
        points: (k,) int64 indices of the problem points inside the cell or within epsilon of it.
        volume: input units cubed.
        samples: (s, 3) quadrature points (a fixed rule on a fan of tetrahedra).
        weights: (s,) their volumes (sum = ``volume``).
        values: (s,) target signed distance at the samples (negative inside).
        mixed: the target surface crosses the cell (see :func:`is_mixed`); a cell that is not
            mixed is all inside or all outside, whatever blur its samples show.
        votes: (inside, outside) counts of the surface points on the cell's facets whose outward
            normal points out of / into the cell (the side of the surface the cell is on).
    """

    vertices: np.ndarray
    incidence: np.ndarray
    signs: np.ndarray
    points: np.ndarray
    volume: float
    samples: np.ndarray
    weights: np.ndarray
    values: np.ndarray
    mixed: bool
    votes: tuple[int, int]


@dataclass(frozen=True, eq=False)
class Arrangement:
    """Leaf cells of the adaptive BSP (inside cells refined) and the constraints they use.

    Attributes:
        constraints: (C, 4) the 6 box planes then the problem's planes, rows ``nx ny nz d``.
        plane_ids: (C - 6,) global index of each fitted constraint into ``problem.planes``.
        cells: the leaf cells, in a deterministic order.
        bsp_leaves: number of leaves of the adaptive BSP before the inside refinement.
        budget_hit: True when ``max_cells`` stopped splitting somewhere.
        tolerance: distance below which a vertex lies on a plane (input units).
    """

    constraints: np.ndarray
    plane_ids: np.ndarray
    cells: tuple[Cell, ...]
    bsp_leaves: int
    budget_hit: bool
    tolerance: float


# ---------------------------------------------------------------------- cell geometry
def box_cell(lo: np.ndarray, hi: np.ndarray, n_constraints: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and incidence of the box ``[lo, hi]`` among ``n_constraints`` constraints."""
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    verts = lo + corners * (hi - lo)
    inc = np.zeros((8, n_constraints), dtype=bool)
    inc[np.arange(8)[:, None], 2 * np.arange(3)[None, :] + corners] = True
    return verts, inc


def split(verts: np.ndarray, inc: np.ndarray, values: np.ndarray, j: int, tol: float):
    """Cut a cell by constraint ``j`` with ``values = n·v - d`` at its vertices.

    Returns ``((V, I) inner, (V, I) outer)`` or None when the plane does not cut the cell.
    """
    neg = values < -tol
    pos = values > tol
    if not (neg.any() and pos.any()):
        return None
    on = ~(neg | pos)
    incn = inc.astype(np.int32)
    edge = (incn @ incn.T) >= 2
    a, b = np.nonzero(edge & neg[:, None] & pos[None, :])
    t = values[a] / (values[a] - values[b])
    cross_v = verts[a] + t[:, None] * (verts[b] - verts[a])
    cross_i = inc[a] & inc[b]
    cross_i[:, j] = True
    on_i = inc[on].copy()
    on_i[:, j] = True
    inner = (np.vstack([verts[neg], verts[on], cross_v]), np.vstack([inc[neg], on_i, cross_i]))
    outer = (np.vstack([verts[pos], verts[on], cross_v]), np.vstack([inc[pos], on_i, cross_i]))
    return inner, outer


def clip(verts: np.ndarray, inc: np.ndarray, rows: np.ndarray, index: np.ndarray, tol: float):
    """Intersect a cell with the half-spaces ``rows[i]·(x, -1) <= 0`` (rows already signed).

    ``index[i]`` is the incidence column of row i. Returns (V, I) or None when empty.
    """
    for row, j in zip(rows, index):
        values = verts @ row[:3] - row[3]
        if np.all(values >= -tol):
            return None
        if np.all(values <= tol):
            continue
        (verts, inc), _ = split(verts, inc, values, int(j), tol)
    return verts, inc


def _radical_inverse(index: np.ndarray, base: int) -> np.ndarray:
    """Van der Corput radical inverse of integer ``index`` in ``base`` (one Halton coordinate)."""
    out = np.zeros(len(index))
    scale = 1.0 / base
    i = index.copy()
    while np.any(i > 0):  # one pass per digit (a handful)
        out += (i % base) * scale
        i //= base
        scale /= base
    return out


@lru_cache(maxsize=8)
def tet_rule(n: int) -> np.ndarray:
    """(n, 4) barycentric coordinates of ``n`` Halton points mapped uniformly into a tetrahedron
    (the cube's points sorted per row give a uniform point of the simplex)."""
    index = np.arange(1, n + 1)
    cube = np.stack([_radical_inverse(index, b) for b in (2, 3, 5)], axis=1)
    s = np.sort(cube, axis=1)
    rule = np.stack([s[:, 0], s[:, 1] - s[:, 0], s[:, 2] - s[:, 1], 1.0 - s[:, 2]], axis=1)
    rule.setflags(write=False)
    return rule


def facet_basis(normals: np.ndarray) -> np.ndarray:
    """(C, 2, 3) two unit vectors spanning each constraint plane (to order and measure facets)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normals, helper)
    u /= np.linalg.norm(u, axis=1)[:, None]
    return np.stack([u, np.cross(normals, u)], axis=1)


def facet_loops(verts: np.ndarray, inc: np.ndarray, basis: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(constraint, ordered vertex indices) for every constraint carrying >= 3 vertices."""
    loops = []
    for c in np.flatnonzero(inc.sum(axis=0) >= 3):  # a cell has few facets: loop over them
        idx = np.flatnonzero(inc[:, c])
        rel = verts[idx] - verts[idx].mean(axis=0)
        ang = np.arctan2(rel @ basis[c, 1], rel @ basis[c, 0])
        loops.append((int(c), idx[np.argsort(ang, kind="stable")]))
    return loops


def tetrahedra(verts: np.ndarray, inc: np.ndarray, basis: np.ndarray):
    """Fan of tetrahedra (apex = vertex mean) over the facets: (apex, (t, 3, 3) triangles,
    (t,) volumes, (t,) facet constraint of each triangle)."""
    apex = verts.mean(axis=0)
    tris, owner = [], []
    for c, loop in facet_loops(verts, inc, basis):
        p = verts[loop]
        tris.append(np.stack([np.repeat(p[:1], len(p) - 2, axis=0), p[1:-1], p[2:]], axis=1))
        owner.append(np.full(len(p) - 2, c))
    if not tris:
        return apex, np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
    tri = np.concatenate(tris)
    rel = tri - apex
    vol = np.abs(np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2]))) / 6.0
    return apex, tri, vol, np.concatenate(owner)


def cell_volume(verts: np.ndarray, inc: np.ndarray, basis: np.ndarray) -> float:
    """Volume of a cell (input units cubed)."""
    return float(tetrahedra(verts, inc, basis)[2].sum())


def quadrature(verts: np.ndarray, inc: np.ndarray, basis: np.ndarray, n: int):
    """(volume, (s, 3) sample points, (s,) weights) of a cell with ``n`` points per tetrahedron."""
    apex, tri, vol, _ = tetrahedra(verts, inc, basis)
    rule = tet_rule(n)
    pts = (rule[None, :, :1] * apex + rule[None, :, 1:2] * tri[:, None, 0]
           + rule[None, :, 2:3] * tri[:, None, 1] + rule[None, :, 3:4] * tri[:, None, 2])
    weights = np.repeat(vol / n, n)
    return float(vol.sum()), pts.reshape(-1, 3), weights


# ---------------------------------------------------------------------- the arrangement
@dataclass(frozen=True, eq=False)
class _Context:
    """Per-problem arrays shared by every cell."""

    constraints: np.ndarray
    basis: np.ndarray
    points: np.ndarray  # (N, 3) the problem's surface points
    normals: np.ndarray  # (N, 3) their outward normals
    depth: np.ndarray  # (N, C) d - n·x of every point for every constraint
    support: np.ndarray  # (N, C) bool point supports the constraint (box columns False)
    tol: float
    eps: float
    band: float
    min_volume: float
    sliver: float
    quadrature: int
    min_points: int


def arrangement_planes(problem: ClusterProblem, config: ExactConfig) -> np.ndarray:
    """Sorted global ids of the planes cutting the arrangement: the problem's planes, plus their
    G_N neighbours for a cluster problem when ``config.neighbour_planes``."""
    ids = np.unique(np.asarray(problem.plane_ids, dtype=np.int64))
    adj = np.asarray(problem.adjacency, dtype=bool)
    if problem.index >= 0 and config.neighbour_planes and adj.size and len(ids):
        ids = np.unique(np.r_[ids, np.flatnonzero(adj[ids].any(axis=0))])
    return ids


def surface_band(problem: ClusterProblem, config: ExactConfig) -> float:
    """Half-width of the band around the target surface (input units): target samples closer to
    the surface than this are neither clearly inside nor clearly outside."""
    spacing = float(getattr(problem.volume, "spacing", 0.0))
    return config.surface_band * max(float(problem.epsilon), spacing)


def build_arrangement(problem: ClusterProblem, config: ExactConfig,
                      progress: Progress | None = None, deadline: Deadline | None = None) -> Arrangement:
    """The leaf cells of the adaptive BSP of ``problem.bounds`` by the problem's planes.

    Once ``deadline`` is spent no cell is split any more (the cells so far are the leaves, coarse
    where the splitting had not reached), as when the ``max_cells`` budget runs out."""
    lo, hi = np.asarray(problem.bounds, dtype=np.float64)
    plane_ids = arrangement_planes(problem, config)
    planes = np.asarray(problem.planes, dtype=np.float64)[plane_ids].reshape(-1, 4)
    constraints = np.vstack([box_planes(lo, hi), planes])
    diag = float(np.linalg.norm(hi - lo))
    pts = np.asarray(problem.points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(problem.normals, dtype=np.float64).reshape(-1, 3)
    depth = constraints[:, 3][None, :] - pts @ constraints[:, :3].T
    support = (np.abs(depth) <= problem.epsilon) & (nrm @ constraints[:, :3].T >= SUPPORT_COS)
    support[:, :N_BOX] = False
    box_volume = float(np.prod(hi - lo))
    ctx = _Context(
        constraints=constraints, basis=facet_basis(constraints[:, :3]), points=pts, normals=nrm,
        depth=depth, support=support,
        tol=ON_PLANE * diag, eps=float(problem.epsilon),
        band=surface_band(problem, config),
        min_volume=config.min_cell_volume * box_volume, sliver=0.1 * config.min_cell_volume * box_volume,
        quadrature=config.quadrature, min_points=config.min_points)
    verts, inc = box_cell(lo, hi, len(constraints))
    signs = np.zeros(len(constraints), dtype=np.int8)
    signs[:N_BOX] = 1
    root = _make_cell(ctx, problem, verts, inc, signs, np.arange(len(pts)))
    leaves, budget_hit = _adaptive_bsp(ctx, problem, config, root, deadline)
    bsp_leaves = len(leaves)
    if config.refine_inside:
        leaves, hit = _refine_inside(ctx, problem, config, leaves, deadline)
        budget_hit |= hit
    if budget_hit and progress is not None:
        why = "the time limit" if deadline is not None and deadline.hit else f"the cell budget of {config.max_cells}"
        progress.message(f"exact: some cells stay coarse: {why} stopped the splitting")
    return Arrangement(constraints=constraints, plane_ids=plane_ids, cells=tuple(leaves),
                       bsp_leaves=bsp_leaves, budget_hit=budget_hit, tolerance=ctx.tol)


def _make_cell(ctx: _Context, problem: ClusterProblem, verts, inc, signs, points) -> Cell:
    volume, samples, weights = quadrature(verts, inc, ctx.basis, ctx.quadrature)
    values = np.asarray(problem.volume(samples), dtype=np.float64) if len(samples) else np.zeros(0)
    evidence = _point_evidence(ctx, signs, points)
    return Cell(vertices=verts, incidence=inc, signs=signs, points=points, volume=volume,
                samples=samples, weights=weights, values=values,
                mixed=is_mixed(ctx, evidence, values), votes=evidence[:2])


def _children(ctx: _Context, problem: ClusterProblem, cell: Cell, j: int):
    """The two cells of ``cell`` cut by constraint ``j`` (inner first), or None (no cut / sliver)."""
    row = ctx.constraints[j]
    parts = split(cell.vertices, cell.incidence, cell.vertices @ row[:3] - row[3], j, ctx.tol)
    if parts is None:
        return None
    vols = [cell_volume(v, i, ctx.basis) for v, i in parts]
    if min(vols) < ctx.sliver:
        return None
    out = []
    side = ctx.depth[cell.points, j]  # d - n·x: positive on the inner side
    for (v, i), sgn in zip(parts, (1, -1)):
        signs = cell.signs.copy()
        signs[j] = sgn
        keep = cell.points[sgn * side >= -ctx.eps]
        out.append(_make_cell(ctx, problem, v, i, signs, keep))
    return out


def _cutting(ctx: _Context, cell: Cell) -> np.ndarray:
    """Fitted constraints (not yet used) whose plane passes through the cell's interior."""
    free = np.flatnonzero(cell.signs == 0)
    vals = cell.vertices @ ctx.constraints[free, :3].T - ctx.constraints[free, 3]
    cuts = (vals.max(axis=0) > ctx.tol) & (vals.min(axis=0) < -ctx.tol)
    return free[cuts]


def _point_evidence(ctx: _Context, signs: np.ndarray, points: np.ndarray) -> tuple[int, int, int]:
    """What the surface points tracked into a cell say: (inside votes, outside votes, crossings).

    A point within epsilon of one of the cell's fitted facet planes, with its normal within 60° of
    that facet's, lies on the facet: if it lies on exactly one (not on an edge of the cell, where
    crease and corner normals mislead) it votes "inside" when its outward normal agrees with the
    facet's outward direction (see ``Cell.votes``). A point strictly
    inside the cell that lies on none of its facets is a piece of surface crossing the cell.
    """
    used = np.flatnonzero(signs[N_BOX:] != 0) + N_BOX
    if not len(points):
        return 0, 0, 0
    all_used = np.flatnonzero(signs != 0)
    viol = (ctx.depth[np.ix_(points, all_used)] * signs[all_used] < -ctx.tol).sum(axis=1)
    if not len(used):
        return 0, 0, int(np.count_nonzero(viol == 0))
    inner = ctx.depth[np.ix_(points, used)] * signs[used]  # >= 0 inside each fitted constraint
    along = (ctx.normals[points] @ ctx.constraints[used, :3].T) * signs[used]
    on = (np.abs(inner) <= ctx.eps) & (np.abs(along) >= ON_FACET_COS)
    near = np.argmin(np.where(on, np.abs(inner), np.inf), axis=1)
    rows = np.arange(len(points))
    own = inner[rows, near] < -ctx.tol  # the point may lie just outside its own facet
    voting = (on.sum(axis=1) == 1) & on[rows, near] & (viol - own == 0)
    facing = along[rows, near]
    crossing = (viol == 0) & ~on.any(axis=1)
    return (int(np.count_nonzero(voting & (facing > 0))), int(np.count_nonzero(voting & (facing < 0))),
            int(np.count_nonzero(crossing)))


def is_mixed(ctx: _Context, evidence: tuple[int, int, int], values: np.ndarray) -> bool:
    """The target surface crosses the cell: its facets' surface points vote both ways (the minority
    at least ``CONFLICT_SHARE`` of the votes), surface points lie inside it off its facets, or
    quadrature samples are clearly inside and clearly outside (beyond the surface band)."""
    vin, vout, crossing = evidence
    if min(vin, vout) >= max(ctx.min_points, CONFLICT_SHARE * (vin + vout)) or crossing >= ctx.min_points:
        return True
    return bool((values < -ctx.band).any() and (values > ctx.band).any())


def _gini_gain(ctx: _Context, cell: Cell, cand: np.ndarray) -> np.ndarray:
    """Drop of the volume-weighted inside/outside Gini impurity of the samples per candidate cut."""
    w = cell.weights
    ins = (cell.values < 0.0).astype(np.float64)

    def gini(weight, inside):  # the complement side's sums can round to 0 weight, ~1e-17 inside
        f = np.clip(inside / np.maximum(weight, 1e-300), 0.0, 1.0)
        return 2.0 * weight * f * (1.0 - f)

    side = (cell.samples @ ctx.constraints[cand, :3].T - ctx.constraints[cand, 3]) <= 0.0
    w_in, i_in = w @ side, (w * ins) @ side
    w_all, i_all = w.sum(), (w * ins).sum()
    return gini(w_all, i_all) - gini(w_in, i_in) - gini(w_all - w_in, i_all - i_in)


def _split_order(ctx: _Context, cell: Cell, config: ExactConfig) -> np.ndarray:
    """Cutting planes to try, best first: most supporting surface points in the cell (planes that
    really bound the surface here), then the largest impurity drop; weak planes are left out."""
    cand = _cutting(ctx, cell)
    if not len(cand):
        return cand
    sup = ctx.support[np.ix_(cell.points, cand)].sum(axis=0) if len(cell.points) else np.zeros(len(cand))
    gain = _gini_gain(ctx, cell, cand)
    useful = (sup >= config.min_points) | (gain >= config.min_gain * max(cell.volume, 1e-300))
    order = np.lexsort((cand, -gain, -sup))
    return cand[order][useful[order]]


def _first_split(ctx: _Context, problem: ClusterProblem, cell: Cell, order: np.ndarray):
    """The children of the first plane of ``order`` that cuts the cell without a sliver, or None."""
    for j in order:
        kids = _children(ctx, problem, cell, int(j))
        if kids is not None:
            return kids
    return None


def _adaptive_bsp(ctx: _Context, problem: ClusterProblem, config: ExactConfig, root: Cell,
                  deadline: Deadline | None = None):
    stack, leaves, hit = [root], [], False
    while stack:
        cell = stack.pop()
        kids = None
        if cell.volume >= ctx.min_volume and cell.mixed:
            if len(leaves) + len(stack) + 2 > config.max_cells or expired(deadline):
                hit = True
            else:
                kids = _first_split(ctx, problem, cell, _split_order(ctx, cell, config))
        if kids is None:
            leaves.append(cell)
        else:
            stack.extend(kids[::-1])  # inner child processed first
    return leaves, hit


def _refine_inside(ctx: _Context, problem: ClusterProblem, config: ExactConfig, leaves: list[Cell],
                   deadline: Deadline | None = None):
    """Split every inside leaf (labelled as ``labelling`` will) by all planes that cut it, in plane
    order, within the cell budget and the deadline."""
    out, hit = [], False
    count = len(leaves)
    for leaf in leaves:
        if not cell_is_inside(leaf, config.inside_fraction, config.min_points):
            out.append(leaf)
            continue
        stack = [leaf]
        while stack:
            cell = stack.pop()
            kids = None
            if count + 1 > config.max_cells or expired(deadline):
                hit = True
            else:
                kids = _first_split(ctx, problem, cell, _cutting(ctx, cell))
            if kids is None:
                out.append(cell)
            else:
                count += 1
                stack.extend(kids[::-1])
    return out, hit
