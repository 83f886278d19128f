"""The solver seam's data: a ``ClusterProblem`` in (built by :func:`build_problems`), ``PolytopeCandidate``s out."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from polysim.geometry.polytope import Polytope
from polysim.stages.volume import TargetVolume, VolumeConfig, build_target_volume
from polysim.util.deadline import Deadline

#: The box every polytope is clipped to is the points' bounding box grown by this fraction of the
#: object's diagonal (``Config.margin``'s default).
MARGIN = 0.05
#: ``scope="auto"`` solves the whole object as one problem up to this many planes, else one problem
#: per cluster (``Config.max_object_planes``'s default).
MAX_OBJECT_PLANES = 24


@dataclass(frozen=True)
class PolytopeCandidate:
    """One convex part proposed by a solver (``polysim.solvers``).

    Attributes:
        plane_ids: indices into ``Planes.equations`` of the planes bounding the part.
        signs: per plane, +1 when the part lies on the plane's inner side (``n·x <= d``) and -1
            when the plane is used flipped.
        polytope: the part itself (its ``planes`` rows are the signed, possibly clipped planes).
        score: the part's own fit in [0, 1] (per-polytope term F_p: fraction of its volume inside
            the target volume).
        cluster: index of the cluster it was made for (-1 for a whole-object solve).
    """

    plane_ids: tuple[int, ...]
    signs: tuple[int, ...]
    polytope: Polytope
    score: float
    cluster: int = -1


@dataclass(frozen=True)
class ClusterProblem:
    """Everything a polytope solver needs for one cluster (or the whole object, ``index = -1``).

    Attributes:
        index: the cluster index, -1 for a whole-object solve.
        points: (n, 3) the cluster's structured points O_c.
        normals: (n, 3) their outward normals.
        plane_ids: (p,) int64 indices of the cluster's planes P_c into ``planes``.
        planes: (k, 4) all fitted plane equations (``n·x = d``, n outward).
        adjacency: (k, k) bool plane adjacency graph G_N.
        volume: the target volume (signed distance, negative inside).
        epsilon: distance tolerance in input units (points within it of a part's surface fit).
        bounds: (2, 3) box every polytope is clipped to (the object's bbox, slightly enlarged).
        samples: the input cloud's points (n, 3) and outward normals (n, 3), noise and all, in the
            frame of ``points``; None when the solver is given the structured points only.
    """

    index: int
    points: np.ndarray
    normals: np.ndarray
    plane_ids: np.ndarray
    planes: np.ndarray
    adjacency: np.ndarray
    volume: "TargetVolume"
    epsilon: float
    bounds: np.ndarray
    samples: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Solver:
    """One entry of ``polysim.solvers.SOLVERS``: how the pipeline runs a solver.

    Attributes:
        solve: ``solve(problem, settings, rng, progress, deadline) -> list[PolytopeCandidate]``;
            ``settings`` is the ``Config`` field named by ``settings`` (None when it has none), the
            deadline is the run's remaining time limit (``polysim.util.deadline.Deadline`` or None).
        settings: the name of the ``Config`` field holding this solver's settings, or None.
        scope: the solver's default ``Config.scope``: "object", "cluster" or "auto".
        seeded: False when the result is the same for every seed (the run then draws from seed 0).
    """

    solve: Callable[..., list[PolytopeCandidate]]
    settings: str | None
    scope: str
    seeded: bool = True

    def run(self, problem: ClusterProblem, config: Any, rng: np.random.Generator, progress=None,
            deadline=None) -> list[PolytopeCandidate]:
        """Candidates for ``problem`` with this solver's settings taken from the pipeline ``config``."""
        settings = getattr(config, self.settings) if self.settings else None
        return self.solve(problem, settings, rng, progress, deadline)


def object_target(structured, extra: tuple[np.ndarray, np.ndarray] | None, volume: VolumeConfig,
                  diagonal: float, deadline: Deadline | None = None) -> TargetVolume:
    """The whole object's target volume: from the structured cloud and ``extra`` oriented samples
    (``projected_inliers``), within the time limit ``deadline`` (``build_target_volume``)."""
    pts, nrm = structured.points, structured.normals
    more = (pts, nrm) if extra is None else (np.vstack([pts, extra[0]]), np.vstack([nrm, extra[1]]))
    return build_target_volume(*more, volume, scale=diagonal, deadline=deadline)


def build_problems(structured, planes: np.ndarray, groups: Iterable[tuple[int, np.ndarray, np.ndarray]],
                   volume: VolumeConfig, margin: float, diagonal: float,
                   extra: tuple[np.ndarray, np.ndarray] | None = None,
                   deadline: Deadline | None = None,
                   samples: tuple[np.ndarray, np.ndarray] | None = None) -> list[ClusterProblem]:
    """One solver input per group ``(index, point mask, plane ids)`` of the structured cloud.

    The clipping box is the structured points' box grown by ``margin × diagonal``; the target volume
    is shared (``volume.source == "object"``, built with ``extra`` oriented samples too) or built per
    group, within the time limit ``deadline``. Every problem carries the input cloud's oriented
    ``samples`` (``ClusterProblem.samples``). Groups without points or planes are skipped.
    """
    pts, nrm = structured.points, structured.normals
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    grow = margin * diagonal
    bounds = np.stack([lo - grow, hi + grow])
    shared = object_target(structured, extra, volume, diagonal, deadline) if volume.source == "object" else None
    problems = []
    for index, mask, plane_ids in groups:
        if not mask.any() or len(plane_ids) == 0:
            continue
        target = shared
        if target is None:
            target = build_target_volume(pts[mask], nrm[mask], volume, scale=diagonal, deadline=deadline)
        problems.append(ClusterProblem(
            index=index, points=pts[mask], normals=nrm[mask], plane_ids=np.asarray(plane_ids), planes=planes,
            adjacency=structured.adjacency, volume=target, epsilon=float(structured.epsilon), bounds=bounds,
            samples=samples,
        ))
    return problems
