"""Weakly convex clustering (paper §3.3): LoS spectral clustering and WCSEG, and clusters taken from
the exact solver's parts (``parts``, the default; see ``parts.py`` for why)."""

from __future__ import annotations

import numpy as np

from polysim.errors import PolysimError
from polysim.solvers.problem import MARGIN, MAX_OBJECT_PLANES
from polysim.stages.clustering.config import LAPLACIANS, METHODS, ClusterConfig, Clusters, canonical_labels, plane_sets
from polysim.stages.clustering.los import los_clustering
from polysim.stages.clustering.parts import parts_clustering
from polysim.stages.clustering.wcseg import wcseg_clustering
from polysim.stages.structure import StructuredCloud
from polysim.stages.volume import VolumeConfig
from polysim.util.deadline import Deadline
from polysim.util.progress import Progress

__all__ = ["LAPLACIANS", "METHODS", "ClusterConfig", "Clusters", "canonical_labels", "cluster", "plane_sets"]


def cluster(structured: StructuredCloud, planes: np.ndarray, config: ClusterConfig = ClusterConfig(),
            random_state: int | np.random.Generator | None = 0,
            progress: Progress | None = None, *, volume: VolumeConfig = VolumeConfig(),
            margin: float = MARGIN, max_object_planes: int = MAX_OBJECT_PLANES,
            deadline: Deadline | None = None) -> Clusters:
    """Partition O_s into weakly convex clusters with parts, LoS or WCSEG (``config.method``).

    Args:
        structured: the structured cloud O_s with its plane graph.
        planes: (k, 4) the fitted planes ``n·x = d`` (n outward) that ``structured.plane_ids`` index.
        config: method and parameters.
        random_state: seed or Generator for resampling starts, Lanczos start and k-means.
        progress: optional reporter; records clustering.affinity / .eigen / .k_search (LoS) or
            clustering.oversegment / .visibility / .merge (WCSEG) or clustering.split / .volume /
            .solve / .assign (parts) timings.
        volume, margin, max_object_planes: the pipeline's (``Config``); only ``parts`` uses them,
            to build the solver problems the pipeline would.
        deadline: the run's time budget: once it is spent the visibility of LoS and WCSEG stops
            (pairs not reached count as not visible) and ``parts`` stops its exact solve early.

    Returns:
        Clusters with a label for every structured point and each cluster's plane set.
    """
    planes = np.asarray(planes, dtype=np.float64)
    if planes.ndim != 2 or planes.shape[1] != 4:
        raise PolysimError(f"clustering: planes must be a (k, 4) array, got shape {planes.shape}")
    m = len(structured)
    if m == 0:
        raise PolysimError("clustering: the structured cloud has no points")
    ids = structured.plane_ids
    if ids.ndim != 2 or len(ids) != m or ids[:, 0].min() < 0 or ids.max() >= len(planes):
        raise PolysimError(f"clustering: plane_ids must index the {len(planes)} planes (first column >= 0)")
    if structured.adjacency.shape != (len(planes), len(planes)):
        raise PolysimError(f"clustering: adjacency is {structured.adjacency.shape}, expected "
                           f"({len(planes)}, {len(planes)}) for {len(planes)} planes")
    if structured.normals.shape != structured.points.shape:
        raise PolysimError("clustering: structured normals and points differ in shape")
    if not np.all(np.isfinite(structured.points)) or not structured.epsilon > 0:
        raise PolysimError("clustering: structured points must be finite and epsilon positive")
    rng = np.random.default_rng(random_state)
    if config.method == "los":
        labels = los_clustering(structured, planes, config, rng, progress, deadline).labels
    elif config.method == "wcseg":
        labels = wcseg_clustering(structured, planes, config, rng, progress, deadline).labels
    else:
        labels = parts_clustering(structured, planes, config, rng, progress, volume, margin,
                                  max_object_planes, deadline).labels
    labels = canonical_labels(labels)
    count = int(labels.max()) + 1
    return Clusters(labels, plane_sets(structured, labels, count), config.method)
