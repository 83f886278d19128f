"""What a polytope solver returns for a cluster: candidate polytopes bounded by fitted planes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polysim.geometry.polytope import Polytope
from polysim.stages.volume import TargetVolume


@dataclass(frozen=True)
class PolytopeCandidate:
    """One convex part proposed by a solver (the EA in ``evolve`` or the exact one in ``exact``).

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
