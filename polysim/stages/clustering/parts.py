"""Clusters as the surface points of each part of the exact decomposition (not in the paper).

Why a third method: LoS and WCSEG see only visibility, and visibility cannot split a planar face
that several overlapping parts share. The house's front wall is one plane from the floor to the
gable, every pair of its points sees every other, so whether the band under the eaves belongs to
the walls or to the roof is invisible to both; the same holds for the stairs' side faces and the
ramp's (``benchmarks/bench_clustering.py`` measures it; numbers in CHANGELOG.md).

The exact solver (``polysim.solvers.exact``: plane arrangement, inside cells, minimum cover) decides the
parts from the planes and the target volume instead, deterministically; every structured point then joins the part whose boundary it lies on. Each cluster
is therefore the boundary of one convex polytope: convex, the strongest form of weakly convex.
Objects with more planes than ``Config.max_object_planes`` are first split by WCSEG and solved
per cluster, as the pipeline's ``scope="auto"`` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polysim.errors import PolysimError
from polysim.solvers.exact import ExactConfig, solve
from polysim.solvers.problem import MARGIN, MAX_OBJECT_PLANES, build_problems
from polysim.stages.clustering.config import ClusterConfig, canonical_labels, plane_sets
from polysim.stages.clustering.wcseg import wcseg_clustering
from polysim.stages.structure import StructuredCloud
from polysim.stages.volume import VolumeConfig
from polysim.util.deadline import Deadline
from polysim.util.progress import Progress


@dataclass(frozen=True)
class PartsResult:
    """What the parts method found.

    Attributes:
        labels: (m,) part of every structured point (parts that no point lies on are dropped).
        parts: the exact solver's parts (``PolytopeCandidate``), in solver order.
        distance: (m,) each point's distance to its part's boundary (input units; a lower bound
            outside the part, see ``Polytope.signed_distance``).
    """

    labels: np.ndarray
    parts: list
    distance: np.ndarray


def parts_clustering(structured: StructuredCloud, planes: np.ndarray, config: ClusterConfig,
                     rng: np.random.Generator, progress: Progress | None = None,
                     volume: VolumeConfig = VolumeConfig(), margin: float = MARGIN,
                     max_object_planes: int = MAX_OBJECT_PLANES, deadline: Deadline | None = None) -> PartsResult:
    """Parts clustering of O_s (see module doc); stages timed as clustering.volume/.solve/.assign.
    ``config`` is taken for the shared signature of the methods: none of its settings apply;
    ``volume``, ``margin`` and ``max_object_planes`` are the pipeline's (``Config``), so the problems
    are the ones it would build: the whole object up to that many planes, else WCSEG clusters.
    Within ``deadline`` WCSEG and the exact solver stop early; a run cut short before any part
    was found takes the problems' groups as the clusters."""
    progress = progress or Progress(quiet=True)
    pts = structured.points
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    exact = ExactConfig(tie_break="min_overlap")  # parts that only touch share few surface points
    if len(planes) <= max_object_planes:
        groups = [(-1, np.ones(len(pts), dtype=bool), np.arange(len(planes), dtype=np.int64))]
    else:
        with progress.stage("clustering.split"):
            split = canonical_labels(wcseg_clustering(structured, planes, ClusterConfig(method="wcseg"), rng,
                                                       deadline=deadline).labels)
            sets = plane_sets(structured, split, int(split.max()) + 1)
        groups = [(c, split == c, sets[c]) for c in range(len(sets))]
    with progress.stage("clustering.volume"):
        problems = build_problems(structured, planes, groups, volume, margin, diag)
    with progress.stage("clustering.solve"):
        parts = [part for problem in problems for part in solve(problem, exact, deadline=deadline)]
    if not parts and deadline is not None and deadline.hit:  # cut short: the problems' groups are the clusters
        labels = np.zeros(len(pts), dtype=np.int64)
        for k, (_, mask, _) in enumerate(groups):
            labels[mask] = k
        return PartsResult(np.unique(labels, return_inverse=True)[1].astype(np.int64), [], np.zeros(len(pts)))
    if not parts:
        raise PolysimError("clustering: the exact solver found no part to cluster by")
    with progress.stage("clustering.assign"):
        distance = np.stack([np.abs(p.polytope.signed_distance(pts)) for p in parts], axis=1)
        labels = np.argmin(distance, axis=1)  # ties (faces two parts share) go to the first part
    return PartsResult(np.unique(labels, return_inverse=True)[1].astype(np.int64), parts,
                       distance[np.arange(len(pts)), labels])
