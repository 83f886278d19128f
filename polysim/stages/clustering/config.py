"""The clustering stage's data: its config and its result (``Clusters``), shared by the methods."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polysim.errors import PolysimError
from polysim.stages.structure import StructuredCloud


@dataclass(frozen=True)
class Clusters:
    """A partition of the structured cloud into weakly convex clusters.

    Attributes:
        labels: (m,) int64 cluster index of every structured point (0..count-1).
        plane_sets: per cluster, the sorted int64 array of plane indices P_c it uses.
        method: "parts", "wcseg" or "los".
    """

    labels: np.ndarray
    plane_sets: tuple[np.ndarray, ...]
    method: str

    @property
    def count(self) -> int:
        return len(self.plane_sets)


METHODS = ("los", "wcseg", "parts")
LAPLACIANS = ("sym", "rw")


@dataclass(frozen=True)
class ClusterConfig:
    """Parameters of the weakly convex clustering; every length is relative to the object.

    Shared (both methods):
        method: "parts" (the default: the surface points of each part of the exact solver's
            decomposition, ``clustering/parts.py``; the only one that finds the true parts of every
            test solid in ``benchmarks/bench_clustering.py``), "wcseg" (van Kaick et al. 2014) or "los" (line-of-sight spectral
            clustering); the last two are the paper's. "parts" uses none of the settings below.
        n_samples: number of resampled points the visibility graph is built on (paper: 3000).
        shape_radius: alpha-shape circumradius limit of the surface approximation, in units of
            each plane's median structured-point spacing.
        inset: how far segment endpoints are moved inside before ray casting, in units of ε.
        margin: surface hits within this distance of a segment's ends are ignored, units of ε.
        normal_tol: cosine slack of the "leaves each endpoint into the solid" test
            (dimensionless; 0.02 ≈ 1.1°).
        min_segment: clusters (LoS, for every k before scoring) and segments (WCSEG, after
            visibility merging) with fewer samples than this fraction of all samples join the
            cluster they see most: slivers at junctions or behind approximation flaws are not
            parts.
    LoS:
        laplacian: "rw" (L_rw; the default, measured slightly better) or "sym" (L_sym,
            row-normalised eigenvectors).
        k_min, k_max: range of cluster counts searched with Q(C_k) (paper: 1..15).
        alpha: weight of the inter-cluster invisible pairs in Q(C_k) (paper: 1).
        kmeans_init: k-means restarts per k.
    WCSEG:
        knn: neighbours in the k-NN graph of O_s used for region growing and patch adjacency.
        patch_angle: max angle between neighbouring normals inside a patch, degrees.
        patch_size: over-segmentation patch radius, fraction of the bounding-box diagonal.
        merge_visibility: neighbouring segments merge while the fraction of mutually visible
            sample pairs between them is at least this (dimensionless, 0..1).
        sdf_rays: rays per point for the Shape Diameter Function.
        sdf_cone: half-angle of the SDF ray cone around the inward normal, degrees.
        sdf_similarity: adjacent segments whose median SDFs differ by at most this fraction
            (of the larger) are volumetric-merge candidates.
        sdf_visibility: ... and merge when their mutual visibility fraction is at least this.
    """

    method: str = "parts"
    n_samples: int = 3000
    shape_radius: float = 2.0
    inset: float = 0.5
    margin: float = 1.0
    normal_tol: float = 0.02
    laplacian: str = "rw"
    k_min: int = 1
    k_max: int = 15
    alpha: float = 1.0
    kmeans_init: int = 4
    knn: int = 10
    patch_angle: float = 10.0
    patch_size: float = 0.08
    merge_visibility: float = 0.85
    min_segment: float = 0.03
    sdf_rays: int = 24
    sdf_cone: float = 30.0
    sdf_similarity: float = 0.15
    sdf_visibility: float = 0.5

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise PolysimError(f"clustering: method must be one of {METHODS}, got {self.method!r}")
        if self.laplacian not in LAPLACIANS:
            raise PolysimError(f"clustering: laplacian must be one of {LAPLACIANS}, got {self.laplacian!r}")
        if not 1 <= self.k_min <= self.k_max:
            raise PolysimError(f"clustering: need 1 <= k_min <= k_max, got {self.k_min}..{self.k_max}")
        if self.n_samples < 2 or self.knn < 2 or self.sdf_rays < 1 or self.kmeans_init < 1:
            raise PolysimError("clustering: n_samples, knn, sdf_rays and kmeans_init must be positive counts")
        if not self.margin >= 0:
            raise PolysimError(f"clustering: margin must be >= 0, got {self.margin}")
        for name in ("shape_radius", "inset", "patch_size", "sdf_cone", "patch_angle"):
            if not getattr(self, name) > 0:
                raise PolysimError(f"clustering: {name} must be positive, got {getattr(self, name)}")
        for name in ("merge_visibility", "min_segment", "sdf_similarity", "sdf_visibility", "normal_tol"):
            if not 0 <= getattr(self, name) <= 1:
                raise PolysimError(f"clustering: {name} must be in [0, 1], got {getattr(self, name)}")


def plane_sets(structured: StructuredCloud, labels: np.ndarray, count: int) -> tuple[np.ndarray, ...]:
    """Per cluster, the sorted planes of its points (crease and corner points add all theirs)."""
    ids = structured.plane_ids
    lab = np.repeat(labels, ids.shape[1])
    flat = ids.ravel()
    used = flat >= 0
    pairs = np.unique(np.column_stack([lab[used], flat[used]]), axis=0)
    split = np.searchsorted(pairs[:, 0], np.arange(1, count))
    return tuple(np.asarray(p, dtype=np.int64) for p in np.split(pairs[:, 1], split))


def canonical_labels(labels: np.ndarray) -> np.ndarray:
    """Relabel to 0..count-1 in order of first appearance (so equal partitions get equal labels)."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[inverse]
