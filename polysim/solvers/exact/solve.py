"""Exact polytope solver: plane arrangement + minimum set cover, no randomness.

The evolutionary search (``polysim.solvers.ea``) is stochastic and can miss the smallest decomposition.
This solver is deterministic: (1) an adaptive BSP of the problem box by the fitted planes, split only
where the target surface crosses a cell (``arrangement``); (2) each cell labelled inside/outside by
a quadrature of the target volume (``labelling``); (3) maximal convex unions of inside cells, each
an intersection of signed planes (``candidates``); (4) a minimum-cardinality then minimum-overlap
cover of the inside cells by them, an integer program solved by HiGHS (``selection``).

:func:`solve` is the solver seam's signature (``polysim.solvers``); ``rng`` is accepted for it and
not used, so the result is the same for any seed.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from polysim.solvers.problem import ClusterProblem, PolytopeCandidate, Solver
from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope
from polysim.geometry.frames import box_planes
from polysim.util.deadline import Deadline, expired, portion
from polysim.util.progress import Progress
from polysim.solvers.exact.arrangement import (N_BOX, ON_PLANE, Arrangement, arrangement_planes, box_cell,
                          build_arrangement, clip, facet_basis, quadrature, surface_band, tetrahedra)
from polysim.solvers.exact.candidates import Candidate, generate_candidates
from polysim.solvers.exact.config import TIE_BREAKS, ExactConfig
from polysim.solvers.exact.labelling import Labels, label_cells
from polysim.solvers.exact.selection import Selection, select_cover
from polysim.solvers.exact import partition

__all__ = ["SOLVER", "ExactConfig", "ExactResult", "TIE_BREAKS", "merge_problems", "solve", "solve_cluster",
           "solve_detailed"]

#: A face of a part carrying less than this fraction of the part's squared diagonal is no facet.
MIN_FACET_AREA = 1e-10
#: The convex shortcut needs this fraction of the surface points on the all-planes polytope (the
#: structured cloud keeps about 1 % stray points).
CONVEX_POINTS = 0.95
#: Distance (fraction of the box diagonal) within which pieces meet at a seam and planes coincide.
PARTITION_TOLERANCE = 1e-7
#: Under a time limit, the arrangement may spend this share of what is left and the candidate growth
#: this share of the rest, so a cut-short solve still selects a cover from coarser cells.
ARRANGEMENT_SHARE = 0.5
CANDIDATE_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class ExactResult:
    """What :func:`solve_detailed` found, for benchmarks and diagnostics.

    Attributes:
        parts: the selected parts (what :func:`solve_cluster` returns).
        arrangement, labels: the cells and their labels.
        candidates: the candidate pool the cover chose from.
        selection: the chosen candidate indices, uncovered cells and the method used
            (``"milp"``, ``"milp-time-limit"`` or ``"greedy"``; ``used_fallback`` says the latter).
        timings: seconds per step (arrangement, candidates, selection; or convex when the
            intersection of all planes was the answer and no arrangement was built).
    """

    parts: list[PolytopeCandidate]
    arrangement: Arrangement | None
    labels: Labels | None
    candidates: list[Candidate]
    selection: Selection | None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def used_fallback(self) -> bool:
        return self.selection is not None and self.selection.method == "greedy"

    @property
    def counts(self) -> dict[str, int]:
        """Cells (BSP leaves, after refinement, inside), candidates and parts."""
        arr, lab = self.arrangement, self.labels
        return {
            "bsp_cells": arr.bsp_leaves if arr else 0,
            "cells": len(arr.cells) if arr else 0,
            "inside_cells": int(lab.inside.sum()) if lab is not None else 0,
            "candidates": len(self.candidates),
            "parts": len(self.parts),
        }


def solve_cluster(problem: ClusterProblem, config: ExactConfig = ExactConfig(),
                  rng: np.random.Generator | None = None, progress: Progress | None = None) -> list[PolytopeCandidate]:
    """Parts for one cluster (``problem.index >= 0``) or the whole object (``index = -1``).

    A whole-object problem covers every inside cell; a cluster problem only the inside cells its
    surface points bound (the cells just inside them), so clusters do not claim each other's parts.
    A problem without planes has no parts.
    ``rng`` is unused (deterministic solver; kept for the shared solver signature).
    """
    return solve_detailed(problem, config, progress).parts


def solve(problem: ClusterProblem, config: ExactConfig, rng: np.random.Generator | None = None,
          progress: Progress | None = None, deadline: Deadline | None = None) -> list[PolytopeCandidate]:
    """:func:`solve_cluster` within ``deadline`` (see :func:`solve_detailed`); the solver seam's entry.
    A whole-object problem with more than ``config.leaf_planes`` planes is solved box by box
    (:func:`solve_partitioned`)."""
    if problem.index < 0 and 0 < config.leaf_planes < len(arrangement_planes(problem, config)):
        parts = solve_partitioned(problem, config, progress, deadline)
        if parts is not None:
            return parts
    return solve_detailed(problem, config, progress, deadline).parts


def solve_partitioned(problem: ClusterProblem, config: ExactConfig, progress: Progress | None = None,
                      deadline: Deadline | None = None) -> list[PolytopeCandidate] | None:
    """The whole object's parts from one exact solve per box of ``partition.split_tree`` (in the
    object's dominant frame), glued back across every seam and turned back; None when the problem
    does not split. Each box gets a share of the remaining time (``partition.leaf_deadline``)."""
    _check(problem)
    frame = partition.dominant_frame(problem)
    turned = partition.rotated(problem, frame)
    tree = partition.split_tree(turned, config.min_points, config.leaf_planes)
    leaves = tree.leaves()
    if len(leaves) < 2:
        return None
    if progress is not None:
        progress.message(f"exact: {len(arrangement_planes(problem, config))} planes: {len(leaves)} boxes of "
                         f"{', '.join(str(b.planes) for b in leaves)} planes")
    tol = PARTITION_TOLERANCE * float(np.linalg.norm(np.subtract(*turned.bounds[::-1])))
    solved: dict[int, list[PolytopeCandidate]] = {}
    for k, box in enumerate(leaves):
        sub = partition.sub_problem(turned, box.lo, box.hi, config.min_points)
        share = partition.leaf_deadline(deadline, box.planes, [b.planes for b in leaves[k:]])
        solved[id(box)] = solve_detailed(sub, config, progress, share).parts if len(sub.plane_ids) else []
        if share is not None:
            deadline.absorb(share)

    band = surface_band(turned, config)

    def fits(grown: Polytope, piece: Polytope) -> bool:
        return _fraction_inside(turned, grown, band, piece) >= 1.0 - config.max_outside

    def glued(box: partition.Box) -> list[PolytopeCandidate]:
        if box.halves is None:
            return solved[id(box)]
        both = glued(box.halves[0]) + glued(box.halves[1])
        if expired(deadline):  # out of time: the pieces as they are (the filter drops the contained)
            return both
        both = partition.extend_across(both, box.axis, box.cut, tol, box.lo, box.hi, fits)
        return partition.merge_across(both, box.axis, box.cut, tol)

    parts = [partition.back_to_frame(p, frame, turned.bounds, np.asarray(problem.bounds), tol) for p in glued(tree)]
    parts = [p for p in parts if p is not None]
    parts.sort(key=lambda p: (-p.polytope.volume, p.plane_ids, p.signs))
    return parts


def solve_detailed(problem: ClusterProblem, config: ExactConfig = ExactConfig(),
                   progress: Progress | None = None, deadline: Deadline | None = None) -> ExactResult:
    """:func:`solve_cluster` with the cells, candidates and selection it went through.

    Within ``deadline`` every step stops early: the arrangement stops splitting, the candidate
    growth stops, the integer program gets what is left (its own ``config.time_limit`` caps it
    further); ``deadline.hit`` then says so. A cut-short run that found no part returns the
    intersection of all planes, the one part that needs no arrangement."""
    _check(problem)
    timings: dict[str, float] = {}
    if not np.asarray(problem.plane_ids).size:  # no planes bound any part
        return ExactResult([], None, None, [], None, timings)
    t0 = time.perf_counter()
    convex = _convex_shortcut(problem, config)
    if convex is not None:
        timings["convex"] = time.perf_counter() - t0
        if progress is not None:
            progress.message(f"exact: problem {problem.index}: convex, the intersection of all planes is the part")
        return ExactResult([convex], None, None, [], None, timings)
    share = portion(deadline, ARRANGEMENT_SHARE)  # the later steps need time to turn cells into parts
    arr = build_arrangement(problem, config, progress, share)
    labels = label_cells(arr, config.inside_fraction, config.min_points)
    if share is not None:
        deadline.absorb(share)
    timings["arrangement"] = time.perf_counter() - t0
    required = _required_cells(problem, arr, labels)
    if not len(required):
        return ExactResult(_fallback(problem, config, deadline), arr, labels, [], None, timings)
    t0 = time.perf_counter()
    share = portion(deadline, CANDIDATE_SHARE)
    pool = generate_candidates(arr, labels, required, config.max_outside, share)
    if share is not None:
        deadline.absorb(share)
    timings["candidates"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    capped = deadline is not None and deadline.remaining() < config.time_limit
    if capped:  # the integer program needs a positive limit
        config = dataclasses.replace(config, time_limit=max(deadline.remaining(), 1e-3))
    selection = _select(pool, labels, required, config)
    if capped and selection.method != "milp":
        deadline.hit = True  # the cover is the MILP's best at the limit (or the greedy one)
    timings["selection"] = time.perf_counter() - t0
    if progress is not None:
        note = {"milp": "optimal cover", "milp-time-limit": "best cover at the MILP time limit",
                "greedy": "MILP found no cover in time: GREEDY FALLBACK used"}[selection.method]
        progress.message(f"exact: problem {problem.index}: {arr.bsp_leaves} BSP cells, {len(arr.cells)} cells "
                         f"({int(labels.inside.sum())} inside), {len(pool)} candidates, "
                         f"{len(selection.chosen)} parts, {note}")
    parts = [p for p in (_part(problem, arr, pool[j], config) for j in selection.chosen) if p is not None]
    parts.sort(key=lambda p: (-p.polytope.volume, p.plane_ids, p.signs))
    if deadline is not None:
        deadline.expired()
    return ExactResult(parts or _fallback(problem, config, deadline), arr, labels, pool, selection, timings)


def _fraction_inside(problem: ClusterProblem, poly: Polytope, band: float, without: Polytope, n: int = 16) -> float:
    """Share of the points of an n³ grid over ``poly``'s box that lie in ``poly`` but not in
    ``without`` (what a growth adds) and in the target dilated by ``band``."""
    lo, hi = poly.bounds
    s = (np.arange(n) + 0.5) / n
    grid = lo + np.stack(np.meshgrid(s, s, s, indexing="ij"), axis=-1).reshape(-1, 3) * (hi - lo)
    grid = grid[poly.contains(grid) & ~without.contains(grid)]
    if not len(grid):
        return 0.0
    return float(np.mean(np.asarray(problem.volume(grid)) < band))


def _fallback(problem: ClusterProblem, config: ExactConfig, deadline: Deadline | None) -> list[PolytopeCandidate]:
    """No parts; or, when ``deadline`` cut the run short, the intersection of all planes if it is a part."""
    if deadline is None or not deadline.hit:
        return []
    part = _convex_shortcut(problem, config, forced=True)
    return [] if part is None else [part]


def merge_problems(problems: Sequence[ClusterProblem]) -> ClusterProblem:
    """One whole-object problem (``index = -1``) from per-cluster problems sharing planes and volume:
    all their points and the union of their planes."""
    if not problems:
        raise PolysimError("exact: no cluster problems to merge")
    first = problems[0]
    return ClusterProblem(
        index=-1,
        points=np.vstack([p.points for p in problems]),
        normals=np.vstack([p.normals for p in problems]),
        plane_ids=np.unique(np.concatenate([np.asarray(p.plane_ids, dtype=np.int64) for p in problems])),
        planes=first.planes, adjacency=first.adjacency, volume=first.volume,
        epsilon=first.epsilon, bounds=first.bounds)


def _check(problem: ClusterProblem) -> None:
    bounds = np.asarray(problem.bounds, dtype=np.float64)
    if bounds.shape != (2, 3) or not np.all(np.isfinite(bounds)) or not np.all(bounds[1] > bounds[0]):
        raise PolysimError(f"exact: problem {problem.index} has invalid bounds (need finite lo < hi, shape (2, 3))")
    planes = np.asarray(problem.planes)
    ids = np.asarray(problem.plane_ids)
    if planes.ndim != 2 or planes.shape[1] != 4 or (ids.size and (ids.min() < 0 or ids.max() >= len(planes))):
        raise PolysimError(f"exact: problem {problem.index} has plane ids outside its (k, 4) planes")
    if not np.isfinite(problem.epsilon) or problem.epsilon <= 0:
        raise PolysimError(f"exact: problem {problem.index} needs a positive epsilon, got {problem.epsilon}")
    if np.shape(problem.points) != np.shape(problem.normals):
        raise PolysimError(f"exact: problem {problem.index} has points and normals of different shapes")


def _required_cells(problem: ClusterProblem, arr: Arrangement, labels: Labels) -> np.ndarray:
    """Inside cells the cover must account for: all of them for the whole object; for a cluster, the
    inside cells containing a point pushed epsilon inward from one of its surface points."""
    inside = np.flatnonzero(labels.inside)
    if problem.index < 0 or not len(inside):
        return inside
    pts = np.asarray(problem.points, dtype=np.float64).reshape(-1, 3)
    probe = pts - problem.epsilon * np.asarray(problem.normals, dtype=np.float64).reshape(-1, 3)
    keep = []
    for i in inside:  # each cell tests only the points tracked into it
        cell = arr.cells[i]
        if not len(cell.points):
            continue
        used = np.flatnonzero(cell.signs != 0)
        rows = arr.constraints[used] * cell.signs[used, None]
        q = probe[cell.points]
        if np.any(np.all(q @ rows[:, :3].T <= rows[:, 3] + arr.tolerance, axis=1)):
            keep.append(i)
    return np.array(keep, dtype=np.int64)


def _select(pool: list[Candidate], labels: Labels, required: np.ndarray, config: ExactConfig) -> Selection:
    """The cover program's costs in parts: one per part, the outside volume of a candidate that is
    not valid on its own and the penalty of an uncovered cell in units of ``negligible·V``, and a
    tie-breaker that weighs less than one part in total: overlap, then covered volume
    (``min_overlap``), or minus the parts' volume (``max_volume``)."""
    v_in = max(labels.inside_volume, 1e-300)
    unit = config.negligible_volume * v_in
    inside = np.flatnonzero(labels.inside)
    covers = np.zeros((len(labels.volume), len(pool)), dtype=bool)
    for j, cand in enumerate(pool):
        covers[cand.cells, j] = True
    vol = np.array([c.volume for c in pool])
    out = np.array([c.outside for c in pool])
    impure = out > config.max_outside * vol
    tie = (vol + out) / v_in
    cell_share = labels.volume[inside] / v_in
    weight = 0.4 / (tie.sum() + 1.01 * cell_share.sum() + 1.0)
    penalties = labels.inside_part[required] / unit
    if config.tie_break == "max_volume":
        costs = 1.0 + np.where(impure, out / unit, 0.0) + weight * (out - vol) / v_in
        return select_cover(covers[required], costs, penalties, config.time_limit)
    costs = 1.0 + np.where(impure, out / unit, 0.0) + weight * tie
    return select_cover(covers[required], costs, penalties, config.time_limit,
                        credit_cover=covers[inside], credits=weight * 1.01 * cell_share)


def _convex_shortcut(problem: ClusterProblem, config: ExactConfig, forced: bool = False) -> PolytopeCandidate | None:
    """The one part of a convex object, found without an arrangement: the intersection of all its
    planes (inner sides), when ``CONVEX_POINTS`` of the surface points lie within epsilon of its
    boundary and it lies in the target (score >= 1 - max_outside). Whole-object problems only (a
    cluster's target also holds other clusters' parts). ``forced``: that intersection whatever
    its fit, for any problem (the fallback of a run cut short)."""
    pts = np.asarray(problem.points, dtype=np.float64).reshape(-1, 3)
    if not len(pts) or (problem.index >= 0 and not forced):
        return None
    lo, hi = np.asarray(problem.bounds, dtype=np.float64)
    ids = arrangement_planes(problem, config)
    planes = np.asarray(problem.planes, dtype=np.float64)[ids]
    depth = np.min(planes[:, 3][None, :] - pts @ planes[:, :3].T, axis=1)  # polytope signed distance
    if not forced and np.mean(np.abs(depth) <= problem.epsilon) < CONVEX_POINTS:
        return None
    constraints = np.vstack([box_planes(lo, hi), planes])
    arr = Arrangement(constraints=constraints, plane_ids=ids, cells=(), bsp_leaves=0, budget_hit=False,
                      tolerance=ON_PLANE * float(np.linalg.norm(hi - lo)))
    everything = Candidate(planes=np.arange(len(ids)), signs=np.ones(len(ids), dtype=np.int8),
                           cells=np.zeros(0, dtype=np.int64), volume=0.0, outside=0.0)
    part = _part(problem, arr, everything, config)
    return part if part is not None and (forced or part.score >= 1.0 - config.max_outside) else None


def _part(problem: ClusterProblem, arr: Arrangement, cand: Candidate, config: ExactConfig) -> PolytopeCandidate | None:
    """The candidate as a part: its facet planes only (signed), the polytope and its score (the
    fraction of its volume inside the target dilated by the surface band, as the EA's τ: a grid
    signed distance blurs thin parts)."""
    lo, hi = np.asarray(problem.bounds, dtype=np.float64)
    verts, inc = box_cell(lo, hi, len(arr.constraints))
    cols = N_BOX + cand.planes
    rows = arr.constraints[cols] * cand.signs[:, None]
    clipped = clip(verts, inc, rows, cols, arr.tolerance)
    if clipped is None:
        return None
    verts, inc = clipped
    basis = facet_basis(arr.constraints[:, :3])
    _, tri, _, owner = tetrahedra(verts, inc, basis)
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / 2.0
    facet_area = np.bincount(owner, weights=area, minlength=len(arr.constraints))
    diag = float(np.linalg.norm(verts.max(0) - verts.min(0)))
    facets = np.flatnonzero(facet_area > MIN_FACET_AREA * diag**2)
    sign_of = np.ones(len(arr.constraints), dtype=np.int64)
    sign_of[cols] = cand.signs
    fitted = facets[facets >= N_BOX]
    ids = arr.plane_ids[fitted - N_BOX]
    order = np.argsort(ids, kind="stable")
    fitted, ids = fitted[order], ids[order]
    box = facets[facets < N_BOX]
    planes = np.vstack([arr.constraints[fitted] * sign_of[fitted, None], arr.constraints[box]])
    _, samples, weights = quadrature(verts, inc, basis, config.quadrature)
    inside = np.asarray(problem.volume(samples)) < surface_band(problem, config)
    score = float(weights[inside].sum() / weights.sum()) if weights.sum() > 0 else 0.0
    return PolytopeCandidate(plane_ids=tuple(int(i) for i in ids), signs=tuple(int(s) for s in sign_of[fitted]),
                             polytope=Polytope(planes), score=score, cluster=int(problem.index))


#: The exact solver behind the solver seam: settings ``Config.exact``, the whole object by default
#: (split into boxes beyond ``ExactConfig.leaf_planes`` planes), the same parts for every seed.
SOLVER = Solver(solve=solve, settings="exact", scope="object", seeded=False)
