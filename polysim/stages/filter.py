"""Polytope filtering (paper §3.4.3): drop poor, duplicate and contained polytopes, and (beyond the
paper) parts that are only a thin skin on the others."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from polysim.solvers.problem import PolytopeCandidate
from polysim.errors import PolysimError
from polysim.geometry.polytope import manifold_to_trimesh, to_manifold, union_manifold
from polysim.util.deadline import Deadline, expired


@dataclass(frozen=True)
class FilterConfig:
    """Which candidates survive.

    Attributes:
        min_score: candidates whose own score (F_p, fraction of the polytope inside the target
            volume, dimensionless) is below this are dropped.
        containment_tolerance: a polytope counts as contained in another when none of its vertices
            is more than this far outside it; fraction of the object's bounding-box diagonal.
        min_reach: beyond the paper, a part is dropped (the one that reaches least first, measured
            again after each drop) when everything it adds to the union of the other parts lies
            within this distance of them: it is a skin on them (a chamfer's wedge, a low ridge), not
            a feature a collision shape needs. Fraction of the bounding-box diagonal; 0 keeps all.
            A house's eaves reach 5.3% of its diagonal and stay; the 1.5%-high ridges on
            ``test_points.vg``'s three boxes go (6 parts -> 3).
    """

    min_score: float = 0.8
    containment_tolerance: float = 0.005
    min_reach: float = 0.02

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_score <= 1.0) or self.containment_tolerance < 0.0 or not self.min_reach >= 0.0:
            raise PolysimError("filter: min_score must be in [0, 1], containment_tolerance and min_reach >= 0")


def filter_candidates(candidates: list[PolytopeCandidate], config: FilterConfig = FilterConfig(),
                      scale: float | None = None, deadline: Deadline | None = None) -> list[PolytopeCandidate]:
    """The candidates without low scores, duplicates (same oriented planes), contained ones and skins.

    Args:
        candidates: polytopes from every cluster.
        config: thresholds.
        scale: the object's bounding-box diagonal (input units) for the containment tolerance;
            defaults to the diagonal of all candidates' vertices.
        deadline: the run's time limit: once it is spent no more skins are dropped (the parts
            stay; a skin is redundant, not wrong).

    Returns the survivors, largest first (ties broken by planes, so the order is deterministic).
    """
    good = [c for c in candidates if c.score >= config.min_score and not c.polytope.is_empty]
    best: dict[tuple, PolytopeCandidate] = {}
    for c in good:  # duplicates: keep the best-scoring copy
        key = tuple(sorted(zip(c.plane_ids, c.signs)))
        if key not in best or c.score > best[key].score:
            best[key] = c
    unique = sorted(best.values(), key=lambda c: (-c.polytope.volume, -c.score, c.cluster,
                                                  tuple(sorted(zip(c.plane_ids, c.signs)))))
    if not unique:
        return []
    if scale is None:
        verts = np.vstack([c.polytope.vertices for c in unique])
        scale = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    tol = config.containment_tolerance * float(scale)
    kept: list[PolytopeCandidate] = []
    for c in unique:  # larger ones first: a polytope can only be contained in a larger one
        if not any(k.polytope.contains_polytope(c.polytope, tol) for k in kept):
            kept.append(c)
    return drop_skins(kept, config.min_reach * float(scale), deadline)


def drop_skins(parts: list[PolytopeCandidate], min_reach: float,
               deadline: Deadline | None = None) -> list[PolytopeCandidate]:
    """``parts`` without those that add only a layer thinner than ``min_reach`` (input units) to
    the others (see ``FilterConfig.min_reach``), until ``deadline`` is spent; order kept."""
    kept = list(parts)
    if len(kept) < 2 or not min_reach > 0.0 or expired(deadline):
        return kept
    boxes = [c.polytope.bounds for c in kept]
    reach = [_reach(c, _near(kept, boxes, i, min_reach)) for i, c in enumerate(kept)]
    while len(kept) > 1 and not expired(deadline):
        i = int(np.argmin(reach))
        if reach[i] >= min_reach:
            break
        gone = boxes[i]
        del kept[i], reach[i], boxes[i]
        for j, c in enumerate(kept):  # only parts within reach of the dropped one can change
            if _meet(boxes[j], gone, min_reach):
                reach[j] = _reach(c, _near(kept, boxes, j, min_reach))
    return kept


def _meet(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Two (2, 3) boxes overlap or lie within ``gap`` of each other."""
    return bool(np.all(a[0] <= b[1] + gap) and np.all(b[0] <= a[1] + gap))


def _near(parts: list[PolytopeCandidate], boxes: list[np.ndarray], i: int, gap: float) -> list[PolytopeCandidate]:
    """The parts other than ``i`` whose boxes come within ``gap`` of part ``i``'s: the only ones
    that can make its reach smaller than ``gap``."""
    return [p for j, p in enumerate(parts) if j != i and _meet(boxes[j], boxes[i], gap)]


#: (15, 3) barycentric coordinates of a grid of step 1/4 on a triangle: where ``_reach`` samples each face.
_BARYCENTRIC = np.array([(i, j, 4 - i - j) for i in range(5) for j in range(5 - i)], dtype=np.float64) / 4.0


def _reach(c: PolytopeCandidate, others: list[PolytopeCandidate]) -> float:
    """How far the part of ``c`` outside the union of ``others`` gets from them (input units):
    the largest distance from a vertex or a point of a barycentric grid on each face of that
    region to their union's surface. Its farthest point often lies inside a face (the middle of a
    bar bridging a slot between two parts), where vertices and face centres miss it."""
    rest = union_manifold([o.polytope for o in others])
    if rest.is_empty():
        return np.inf
    extra = to_manifold(c.polytope) - rest
    if extra.is_empty():
        return 0.0
    region = manifold_to_trimesh(extra)
    samples = np.vstack([region.vertices, np.einsum("bk,tkd->tbd", _BARYCENTRIC, region.triangles).reshape(-1, 3)])
    _, dist, _ = trimesh.proximity.closest_point_naive(manifold_to_trimesh(rest), samples)
    return float(dist.max())
