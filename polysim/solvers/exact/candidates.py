"""Candidates (step 3 of the exact solver): maximal convex unions of inside cells, each an intersection of planes.

For a set S of cells, its *plane hull* PH(S) is the intersection of the half-spaces of every plane
that all cells of S lie on the same side of (the box bounds it). It is the smallest polytope bounded
by the arrangement's planes that contains S, so the union of S is convex exactly when PH(S) adds no
volume to it. Growing from each inside cell, a neighbouring inside cell c is taken when PH(S ∪ {c})
keeps its outside volume (outside cells and outside parts of cells it covers) under
``max_outside`` of its volume; S then becomes every cell PH covers. Each candidate is therefore
directly a signed plane subset (H-representation), so exported parts are exact.

Classifying a cell against PH needs no geometry in the common case: from the cell-by-plane side
matrix it is fully inside PH (same side of all its planes), separated (opposite side of one), or
ambiguous (straddles some); only ambiguous cells are clipped to measure their share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from polysim.solvers.exact.arrangement import N_BOX, Arrangement, facet_basis, cell_volume, clip, facet_loops
from polysim.solvers.exact.labelling import Labels
from polysim.util.deadline import Deadline, expired

#: Facets of two cells overlapping by less than this fraction of the squared box diagonal touch
#: along an edge only (not adjacent).
MIN_SHARED_AREA = 1e-9


@dataclass(frozen=True, eq=False)
class Candidate:
    """One convex union of cells.

    Attributes:
        planes: (q,) fitted-constraint columns (0-based, excluding the box) of PH.
        signs: (q,) int8 +1 inner side / -1 outer side of each plane.
        cells: (k,) sorted indices of the cells fully inside PH.
        volume: volume of PH (input units cubed).
        outside: volume of PH outside the target (integrated over the cells).
    """

    planes: np.ndarray
    signs: np.ndarray
    cells: np.ndarray
    volume: float
    outside: float

    @property
    def key(self) -> bytes:
        return self.planes.astype(np.int64).tobytes() + b"|" + self.signs.astype(np.int8).tobytes()


def cell_sides(arrangement: Arrangement) -> np.ndarray:
    """(L, p) int8: +1 the cell lies on the inner side of fitted plane j, -1 outer, 0 straddles."""
    planes = arrangement.constraints[N_BOX:]
    tol = arrangement.tolerance
    out = np.zeros((len(arrangement.cells), len(planes)), dtype=np.int8)
    if not len(planes):
        return out
    for i, cell in enumerate(arrangement.cells):  # one small matrix product per cell
        vals = cell.vertices @ planes[:, :3].T - planes[:, 3]
        out[i] = np.where(vals.max(axis=0) <= tol, 1, np.where(vals.min(axis=0) >= -tol, -1, 0))
    return out


def adjacency(arrangement: Arrangement, subset: np.ndarray) -> list[np.ndarray]:
    """Per cell, the sorted cells of ``subset`` sharing a facet (positive area) with it."""
    basis = facet_basis(arrangement.constraints[:, :3])
    corners = np.vstack([c.vertices for c in arrangement.cells])
    min_area = MIN_SHARED_AREA * float(np.sum((corners.max(axis=0) - corners.min(axis=0)) ** 2))
    by_plane: dict[int, list[tuple[int, int, np.ndarray]]] = {}
    for i in subset:
        cell = arrangement.cells[i]
        for c, loop in facet_loops(cell.vertices, cell.incidence, basis):
            if c >= N_BOX:
                by_plane.setdefault(c, []).append((int(i), int(cell.signs[c]), cell.vertices[loop] @ basis[c].T))
    neighbours: list[set[int]] = [set() for _ in arrangement.cells]
    for c in sorted(by_plane):
        inner = [f for f in by_plane[c] if f[1] > 0]
        outer = [f for f in by_plane[c] if f[1] < 0]
        if not inner or not outer:
            continue
        box_in = np.array([np.r_[f[2].min(0), f[2].max(0)] for f in inner])
        box_out = np.array([np.r_[f[2].min(0), f[2].max(0)] for f in outer])
        overlap = ((box_in[:, None, 0] < box_out[None, :, 2]) & (box_out[None, :, 0] < box_in[:, None, 2])
                   & (box_in[:, None, 1] < box_out[None, :, 3]) & (box_out[None, :, 1] < box_in[:, None, 3]))
        a, b = np.nonzero(overlap)
        if not len(a):
            continue
        poly_in = np.array([shapely.Polygon(f[2]) for f in inner], dtype=object)
        poly_out = np.array([shapely.Polygon(f[2]) for f in outer], dtype=object)
        area = shapely.area(shapely.intersection(poly_in[a], poly_out[b]))
        for ia, ib in zip(a[area > min_area], b[area > min_area]):
            neighbours[inner[ia][0]].add(outer[ib][0])
            neighbours[outer[ib][0]].add(inner[ia][0])
    return [np.array(sorted(n), dtype=np.int64) for n in neighbours]


class _Evaluator:
    """Plane hulls of cell sets, cached by their signed plane subset."""

    def __init__(self, arrangement: Arrangement, labels: Labels, max_outside: float):
        self.arr = arrangement
        self.sides = cell_sides(arrangement)
        self.volume = labels.volume
        self.outside_volume = labels.outside_part
        self.outside_share = labels.outside_part / np.maximum(labels.volume, 1e-300)
        self.max_outside = max_outside
        self.cache: dict[bytes, Candidate] = {}

    def hull(self, members: np.ndarray) -> Candidate:
        sub = self.sides[members]
        first = sub[0]
        planes = np.flatnonzero((first != 0) & np.all(sub == first, axis=0))
        signs = first[planes]
        key = planes.astype(np.int64).tobytes() + b"|" + signs.tobytes()
        hit = self.cache.get(key)
        if hit is None:
            hit = self._classify(planes, signs)
            self.cache[key] = hit
        return hit

    def _classify(self, planes: np.ndarray, signs: np.ndarray) -> Candidate:
        sides = self.sides[:, planes]
        full = np.all(sides == signs, axis=1)
        ambiguous = np.flatnonzero(~full & ~np.any(sides == -signs, axis=1))
        volume = float(self.volume[full].sum())
        outside = float(self.outside_volume[full].sum())
        rows = self.arr.constraints[N_BOX + planes] * signs[:, None]
        basis = None
        for i in ambiguous:  # cells straddling PH's planes: clip them (rare, few)
            cut = sides[i] == 0
            cell = self.arr.cells[i]
            part = clip(cell.vertices, cell.incidence, rows[cut], N_BOX + planes[cut], self.arr.tolerance)
            if part is None:
                continue
            if basis is None:
                basis = facet_basis(self.arr.constraints[:, :3])
            share = cell_volume(part[0], part[1], basis)
            volume += share
            outside += share * self.outside_share[i]
        return Candidate(planes=planes, signs=signs, cells=np.flatnonzero(full), volume=volume,
                         outside=outside)

    def valid(self, cand: Candidate) -> bool:
        return cand.outside <= self.max_outside * cand.volume


def generate_candidates(arrangement: Arrangement, labels: Labels, seeds: np.ndarray,
                        max_outside: float, deadline: Deadline | None = None) -> list[Candidate]:
    """Convex unions grown from every seed cell through adjacent inside cells.

    From each seed, one greedy growth per valid first neighbour plus the plain greedy one (so a
    corner cell shared by two maximal parts yields both); a step takes the neighbour whose plane
    hull covers the most inside volume. Every valid state on the way is kept (smaller parts let the
    selection avoid overlap); a seed that is not valid on its own is kept as a single-cell candidate
    (the selection then weighs its outside volume). Deterministic; states are memoised. Once
    ``deadline`` is spent growth stops, within a step: the pool is what was grown so far.
    """
    ev = _Evaluator(arrangement, labels, max_outside)
    inside = labels.inside
    neigh = adjacency(arrangement, np.flatnonzero(inside))
    inside_volume = labels.inside_part
    pool: dict[bytes, Candidate] = {}
    final: dict[bytes, Candidate] = {}

    def frontier(cand: Candidate) -> np.ndarray:
        if not len(cand.cells):
            return np.zeros(0, dtype=np.int64)
        near = np.unique(np.concatenate([neigh[i] for i in cand.cells]))
        near = near[inside[near] & ~np.isin(near, cand.cells)]
        return near[np.lexsort((near, -labels.volume[near]))]

    def grow(cand: Candidate) -> Candidate:
        path = []
        while cand.key not in final:
            path.append(cand.key)
            pool.setdefault(cand.key, cand)
            best, best_gain = None, -1.0
            for c in frontier(cand):
                if expired(deadline):  # a hull over straddling cells is costly: stop within a growth
                    break
                nxt = ev.hull(np.r_[cand.cells, c])
                if not ev.valid(nxt):
                    continue
                gain = float(inside_volume[nxt.cells].sum())
                if gain > best_gain * (1.0 + 1e-12):
                    best, best_gain = nxt, gain
            if best is None or best.key == cand.key:
                final[cand.key] = cand
                break
            cand = best
        end = final[cand.key]
        for k in path:
            final[k] = end
        return end

    for s in seeds:
        if expired(deadline):
            break
        start = ev.hull(np.array([s]))
        if not ev.valid(start):
            pool.setdefault(start.key, start)
            continue
        grow(start)
        for c in frontier(start):
            if expired(deadline):
                break
            nxt = ev.hull(np.r_[start.cells, c])
            if ev.valid(nxt):
                grow(nxt)
    return [pool[k] for k in sorted(pool)]
