"""Large problems solved piecewise: a spatial split into boxes, one exact solve per box, then the
pieces that a seam cut out of one convex part glued back together.

The whole-object arrangement grows with the planes that cross each inside cell, so an object with a
hundred planes spends minutes refining cells that no part needs apart. Splitting the box keeps
every sub-problem small, and nothing is lost at a seam: both sides see the same target volume and
every plane supported on their side, so a part the seam crosses comes out as two pieces whose union
is convex again, and :func:`merge_across` replaces them by that union (the intersection of their
fitted planes). The split works in a frame turned to the object's dominant planes, so seams run
parallel to its main faces and between them (midway between two parallel planes, through the
thinnest cross-section of the target), not diagonally through its parts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from polysim.geometry.frames import box_planes
from polysim.geometry.polytope import Polytope
from polysim.solvers.problem import ClusterProblem, PolytopeCandidate
from polysim.util.deadline import Deadline

#: A seam lies within this middle share of its box's extent, so both sides shrink.
SEAM_RANGE = (0.25, 0.75)
#: Cosine above which a plane counts as parallel to a seam (or to a frame axis).
PARALLEL_COS = 0.98
#: The second frame axis is taken among plane normals more than 60 deg off the first.
ACROSS_COS = 0.5
#: Grid per side on which a seam's cross-section through the target is measured.
SECTION_GRID = 24
#: Relative slack on volumes when deciding that two pieces' union is convex.
CONVEX_SLACK = 2e-3
#: A box keeps a plane whose supporting points in it are at least this share of the plane's own
#: (and at least ``min_points``): stray and outlier points near a plane elsewhere do not bring it in.
SUPPORT_SHARE = 0.02
#: Splits at most this deep (2^depth boxes).
MAX_DEPTH = 5


@dataclass(frozen=True)
class Box:
    """One box of the split: its corners and, for an inner node, the seam and the two halves."""

    lo: np.ndarray
    hi: np.ndarray
    planes: int
    axis: int = -1
    cut: float = 0.0
    halves: tuple["Box", "Box"] | None = None

    def leaves(self) -> list["Box"]:
        return [self] if self.halves is None else [b for h in self.halves for b in h.leaves()]


def dominant_frame(problem: ClusterProblem) -> np.ndarray:
    """(3, 3) rotation whose rows are the object's main directions: the normal of the plane with
    most surface points, then the best-supported plane normal across it, then their cross product."""
    ids = np.asarray(problem.plane_ids, dtype=np.int64)
    planes = np.asarray(problem.planes, dtype=np.float64)[ids]
    support = _support(problem, planes).sum(axis=0).astype(np.float64)
    normals = planes[:, :3]
    first = normals[int(np.argmax(support))]
    across = np.abs(normals @ first) < ACROSS_COS
    if not across.any():
        helper = np.eye(3)[int(np.argmin(np.abs(first)))]
        second = helper - (helper @ first) * first
    else:
        pick = np.flatnonzero(across)[int(np.argmax(support[across]))]
        second = normals[pick] - (normals[pick] @ first) * first
    second /= np.linalg.norm(second)
    return np.stack([first, second, np.cross(first, second)])


def _support(problem: ClusterProblem, planes: np.ndarray) -> np.ndarray:
    """(n, p) bool: point i lies within epsilon of plane j with its normal within 45 deg of it."""
    pts = np.asarray(problem.points, dtype=np.float64)
    nrm = np.asarray(problem.normals, dtype=np.float64)
    near = np.abs(pts @ planes[:, :3].T - planes[:, 3]) <= problem.epsilon
    return near & (nrm @ planes[:, :3].T >= np.cos(np.radians(45.0)))


def rotated(problem: ClusterProblem, frame: np.ndarray) -> ClusterProblem:
    """``problem`` in the frame ``q = frame @ p``: points, normals, planes, volume; the box is the
    rotated points' box grown by the original box's margin."""
    pts = np.asarray(problem.points, dtype=np.float64) @ frame.T
    planes = np.asarray(problem.planes, dtype=np.float64)
    planes = np.column_stack([planes[:, :3] @ frame.T, planes[:, 3]])
    bounds = np.asarray(problem.bounds, dtype=np.float64)
    original = np.asarray(problem.points, dtype=np.float64)
    grow = float(np.min(np.r_[original.min(axis=0) - bounds[0], bounds[1] - original.max(axis=0)])) if len(pts) else 0.0
    return dataclasses.replace(problem, points=pts, normals=np.asarray(problem.normals) @ frame.T, planes=planes,
                               volume=TurnedVolume(problem.volume, frame),
                               bounds=np.stack([pts.min(axis=0) - grow, pts.max(axis=0) + grow]))


@dataclass(frozen=True, eq=False)
class TurnedVolume:
    """A target volume read in the frame ``q = frame @ p`` (same grid spacing, so the same surface band)."""

    volume: object
    frame: np.ndarray

    @property
    def spacing(self) -> float:
        return float(getattr(self.volume, "spacing", 0.0))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return self.volume(np.asarray(q, dtype=np.float64) @ self.frame)


def sub_problem(problem: ClusterProblem, lo: np.ndarray, hi: np.ndarray, min_points: int) -> ClusterProblem:
    """The whole-object problem restricted to the box ``[lo, hi]``: its points (within epsilon) and
    the planes they support (``SUPPORT_SHARE`` of each plane's points, at least ``min_points``)."""
    pts = np.asarray(problem.points, dtype=np.float64)
    eps = float(problem.epsilon)
    inside = np.all((pts >= lo - eps) & (pts <= hi + eps), axis=1)
    ids = np.asarray(problem.plane_ids, dtype=np.int64)
    support = _support(problem, np.asarray(problem.planes, dtype=np.float64)[ids])
    count, total = support[inside].sum(axis=0), support.sum(axis=0)
    sub = dataclasses.replace(problem, points=pts[inside], normals=np.asarray(problem.normals)[inside],
                              bounds=np.stack([lo, hi]))
    return dataclasses.replace(sub, plane_ids=ids[count >= np.maximum(min_points, SUPPORT_SHARE * total)])


def split_tree(problem: ClusterProblem, min_points: int, leaf_planes: int,
               lo: np.ndarray | None = None, hi: np.ndarray | None = None, depth: int = 0) -> Box:
    """The boxes to solve: ``problem.bounds`` halved at :func:`seam` until each has at most
    ``leaf_planes`` planes (or ``MAX_DEPTH`` is reached, or no seam is left)."""
    bounds = np.asarray(problem.bounds, dtype=np.float64)
    lo = bounds[0] if lo is None else lo
    hi = bounds[1] if hi is None else hi
    sub = sub_problem(problem, lo, hi, min_points)
    n = len(sub.plane_ids)
    if n <= leaf_planes or depth >= MAX_DEPTH or len(sub.points) < 2 * min_points:
        return Box(lo, hi, n)
    found = seam(sub, lo, hi)
    if found is None:
        return Box(lo, hi, n)
    axis, cut = found
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[axis] = right_lo[axis] = cut
    halves = (split_tree(problem, min_points, leaf_planes, lo, left_hi, depth + 1),
              split_tree(problem, min_points, leaf_planes, right_lo, hi, depth + 1))
    return Box(lo, hi, n, axis, cut, halves)


def seam(problem: ClusterProblem, lo: np.ndarray, hi: np.ndarray) -> tuple[int, float] | None:
    """(axis, position) of the cut through ``[lo, hi]``: midway between two consecutive planes
    parallel to it, in the middle half of the box, with the smallest cross-section of the target;
    axes from the longest extent down. None when no axis has such a gap."""
    planes = np.asarray(problem.planes, dtype=np.float64)[np.asarray(problem.plane_ids, dtype=np.int64)]
    pts = np.asarray(problem.points, dtype=np.float64)
    p_lo, p_hi = np.maximum(pts.min(axis=0), lo), np.minimum(pts.max(axis=0), hi)
    best = None
    for axis in np.argsort(-(p_hi - p_lo), kind="stable"):
        parallel = np.abs(planes[:, axis]) >= PARALLEL_COS
        offsets = np.unique(np.r_[p_lo[axis], p_hi[axis], planes[parallel, 3] * np.sign(planes[parallel, axis])])
        mids = 0.5 * (offsets[1:] + offsets[:-1])
        gaps = offsets[1:] - offsets[:-1]
        a, b = p_lo[axis] + np.array(SEAM_RANGE) * (p_hi[axis] - p_lo[axis])
        ok = (mids >= a) & (mids <= b) & (gaps > 4.0 * problem.epsilon)
        for m in mids[ok]:
            section = cross_section(problem, p_lo, p_hi, int(axis), float(m))
            centre = abs(m - 0.5 * (p_lo[axis] + p_hi[axis])) / max(p_hi[axis] - p_lo[axis], 1e-300)
            key = (round(section, 2), round(centre, 3))
            if best is None or key < best[0]:
                best = (key, int(axis), float(m))
        if best is not None:
            break
    return None if best is None else (best[1], best[2])


def cross_section(problem: ClusterProblem, lo: np.ndarray, hi: np.ndarray, axis: int, at: float) -> float:
    """Fraction of the box's face at ``at`` along ``axis`` that lies inside the target volume."""
    u, v = [k for k in range(3) if k != axis]
    s = (np.arange(SECTION_GRID) + 0.5) / SECTION_GRID
    gu, gv = np.meshgrid(lo[u] + s * (hi[u] - lo[u]), lo[v] + s * (hi[v] - lo[v]), indexing="ij")
    q = np.empty((gu.size, 3))
    q[:, axis], q[:, u], q[:, v] = at, gu.ravel(), gv.ravel()
    return float(np.mean(np.asarray(problem.volume(q)) < 0.0))


def merge_across(parts: list[PolytopeCandidate], axis: int, cut: float, tol: float) -> list[PolytopeCandidate]:
    """``parts`` with every two that touch the seam ``x[axis] = cut`` and whose union is convex
    replaced by that union, until no such pair is left (largest unions first)."""
    parts = list(parts)
    while True:
        touching = [i for i, p in enumerate(parts) if _touches(p.polytope, axis, cut, tol)]
        best = None
        for ia, i in enumerate(touching):
            for j in touching[ia + 1:]:
                if not _boxes_meet(parts[i].polytope, parts[j].polytope, tol):
                    continue
                merged = glued(parts[i], parts[j], axis, cut, tol)
                if merged is not None and (best is None or merged.polytope.volume > best[0].polytope.volume):
                    best = (merged, i, j)
        if best is None:
            return parts
        merged, i, j = best
        parts = [p for k, p in enumerate(parts) if k not in (i, j)] + [merged]


def extend_across(parts: list[PolytopeCandidate], axis: int, cut: float, tol: float, lo: np.ndarray,
                  hi: np.ndarray, fits) -> list[PolytopeCandidate]:
    """``parts`` with each piece the seam ``x[axis] = cut`` bounds grown across it: into each part
    it meets there, up to that part's planes that do not cut the piece, when what it gains
    ``fits`` the target (``fits(grown, piece)``) in the box ``[lo, hi]`` (the largest such growth is taken);
    pieces then inside another part are dropped (the larger kept)."""
    seams = [_seam_rows(p, axis, cut, tol) for p in parts]
    grown = []
    for p, seam_p in zip(parts, seams):
        if not seam_p.any():
            grown.append(p)
            continue
        own = np.asarray(p.polytope.planes, dtype=np.float64)
        verts = p.polytope.vertices
        low = p.polytope.bounds[1][axis] <= cut + tol  # p lies below the seam: grow into parts above
        best = None
        for q, seam_q in zip(parts, seams):
            q_lo, q_hi = q.polytope.bounds
            across = q_lo[axis] >= cut - tol if low else q_hi[axis] <= cut + tol
            if q is p or not seam_q.any() or not across or not _boxes_meet(p.polytope, q.polytope, tol):
                continue
            theirs = np.asarray(q.polytope.planes, dtype=np.float64)[~seam_q]
            theirs = theirs[np.all(verts @ theirs[:, :3].T <= theirs[:, 3] + tol, axis=0)]
            n_fit = len(p.plane_ids)
            poly = Polytope(np.vstack([own[:n_fit], own[n_fit:][~seam_p[n_fit:]], theirs, box_planes(lo, hi)]))
            if poly.is_empty or not poly.is_bounded:
                continue
            reach = poly.bounds[1][axis] - cut if low else cut - poly.bounds[0][axis]
            if reach <= tol or (best is not None and poly.volume <= best.volume) or not fits(poly, p.polytope):
                continue
            best = poly
        grown.append(p if best is None else _with_polytope(p, best, tol))
    grown.sort(key=lambda c: -c.polytope.volume)
    kept: list[PolytopeCandidate] = []
    for c in grown:
        if not any(_boxes_meet(k.polytope, c.polytope, tol) and k.polytope.contains_polytope(c.polytope, 10 * tol)
                   for k in kept):
            kept.append(c)
    return kept


def _seam_rows(part: PolytopeCandidate, axis: int, cut: float, tol: float) -> np.ndarray:
    """Which of the part's rows are the seam ``x[axis] = cut`` (never one of its fitted planes)."""
    planes = np.asarray(part.polytope.planes, dtype=np.float64)
    rows = (np.abs(np.abs(planes[:, axis]) - 1.0) <= 1e-9) & (np.abs(planes[:, 3] - np.sign(planes[:, axis]) * cut) <= tol)
    rows[:len(part.plane_ids)] = False
    return rows


def _with_polytope(part: PolytopeCandidate, poly: Polytope, tol: float) -> PolytopeCandidate:
    """``part`` grown to ``poly``: its fitted planes kept (first, as ``plane_ids`` says), the other
    rows of ``poly`` that touch it after them."""
    n_fit = len(part.plane_ids)
    rows = np.asarray(poly.planes, dtype=np.float64)
    return dataclasses.replace(part, polytope=Polytope(np.vstack([rows[:n_fit], _box_facets(poly, rows[n_fit:], tol)])))


def _box_facets(poly: Polytope, rows: np.ndarray, tol: float) -> np.ndarray:
    """The rows of ``rows`` that touch ``poly`` (the others are redundant)."""
    verts = poly.vertices
    touching = np.any(np.abs(verts @ rows[:, :3].T - rows[:, 3]) <= tol, axis=0)
    return rows[touching]


def _touches(poly: Polytope, axis: int, cut: float, tol: float) -> bool:
    lo, hi = poly.bounds
    return lo[axis] <= cut + tol and hi[axis] >= cut - tol


def _boxes_meet(a: Polytope, b: Polytope, tol: float) -> bool:
    (alo, ahi), (blo, bhi) = a.bounds, b.bounds
    return bool(np.all(alo <= bhi + tol) and np.all(blo <= ahi + tol))


def glued(a: PolytopeCandidate, b: PolytopeCandidate, axis: int, cut: float, tol: float) -> PolytopeCandidate | None:
    """The union of two parts as one part when it is convex: the intersection of those of their
    planes (the seam's excepted) that both parts lie inside; None when that is larger than the union."""
    rows, ids, signs = [], [], []
    for c in (a, b):
        planes = np.asarray(c.polytope.planes, dtype=np.float64)
        tagged = list(zip(c.plane_ids, c.signs)) + [(-1, 1)] * (len(planes) - len(c.plane_ids))
        for row, (pid, sgn) in zip(planes, tagged):
            if abs(abs(row[axis]) - 1.0) <= 1e-9 and abs(row[3] - np.sign(row[axis]) * cut) <= tol:
                continue  # the seam itself
            rows.append(row)
            ids.append(int(pid))
            signs.append(int(sgn))
    rows_arr = np.asarray(rows)
    verts = np.vstack([a.polytope.vertices, b.polytope.vertices])
    valid = np.all(verts @ rows_arr[:, :3].T <= rows_arr[:, 3] + tol, axis=0)
    if not valid.any():
        return None
    keep = np.flatnonzero(valid)
    _, first = np.unique(np.round(rows_arr[keep], 12), axis=0, return_index=True)
    keep = keep[np.sort(first)]
    fitted = [k for k in keep if ids[k] >= 0]
    fitted.sort(key=lambda k: ids[k])
    boxes = [k for k in keep if ids[k] < 0]
    merged = Polytope(rows_arr[fitted + boxes])
    if merged.is_empty or not merged.is_bounded:
        return None
    va, vb = a.polytope.volume, b.polytope.volume
    both = a.polytope.intersection(b.polytope)
    union = va + vb - (0.0 if both.is_empty else both.volume)
    if merged.volume > union * (1.0 + CONVEX_SLACK) + tol**3:
        return None
    score = (a.score * va + b.score * vb) / max(va + vb, 1e-300)
    return PolytopeCandidate(plane_ids=tuple(ids[k] for k in fitted), signs=tuple(signs[k] for k in fitted),
                             polytope=merged, score=float(score), cluster=a.cluster)


def back_to_frame(part: PolytopeCandidate, frame: np.ndarray, outer: np.ndarray, bounds: np.ndarray,
                  tol: float) -> PolytopeCandidate | None:
    """A part found in the rotated frame, in the problem's own: its planes turned back, the faces it
    had on the rotated outer box ``outer`` (no fitted plane there) replaced by the problem's box."""
    planes = np.asarray(part.polytope.planes, dtype=np.float64)
    box = box_planes(outer[0], outer[1])
    on_box = np.zeros(len(planes), dtype=bool)
    on_box[len(part.plane_ids):] = [np.any((np.abs(box[:, :3] - r[:3]).max(axis=1) <= 1e-9)
                                           & (np.abs(box[:, 3] - r[3]) <= tol)) for r in planes[len(part.plane_ids):]]
    kept = planes[~on_box]
    turned = np.column_stack([kept[:, :3] @ frame, kept[:, 3]])
    n_fit = len(part.plane_ids)
    rows = np.vstack([turned[:n_fit], turned[n_fit:], box_planes(bounds[0], bounds[1])])
    poly = Polytope(rows)
    if poly.is_empty or not poly.is_bounded:
        return None
    return dataclasses.replace(part, polytope=poly)


def leaf_deadline(deadline: Deadline | None, planes: int, boxes_left: list[int]) -> Deadline | None:
    """The share of what is left of ``deadline`` for one box of ``planes`` planes, given the plane
    counts of the boxes not yet solved (itself included): by squared plane count, since the cells
    to split grow faster than the planes."""
    if deadline is None:
        return None
    return deadline.portion(planes**2 / max(sum(n**2 for n in boxes_left), 1))
