"""Line-of-sight spectral clustering (paper §3.3.1, after Asafi et al. 2013).

Resample O_s per plane by farthest points, build the visibility graph of the samples, embed it
with the first eigenvectors of a normalised graph Laplacian, run k-means for every k in a range
and keep the clustering with the best quality Q(C_k); every structured point then takes the
cluster of its nearest sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.linalg import ArpackNoConvergence, eigsh
from scipy.spatial import cKDTree

from polysim.util.deadline import Deadline
from polysim.util.progress import Progress
from polysim.stages.clustering.config import ClusterConfig
from polysim.stages.structure import StructuredCloud
from polysim.stages.clustering.visibility import approximate_surface, view_points, visibility_matrix



def farthest_point_sample(points: np.ndarray, k: int, start: int) -> np.ndarray:
    """Indices of ``k`` points picked greedily farthest from those already picked."""
    k = min(k, len(points))
    picked = np.empty(k, dtype=np.int64)
    picked[0] = start
    pts = np.ascontiguousarray(points, dtype=np.float64)
    diff = np.empty_like(pts)
    dist = np.full(len(pts), np.inf)  # squared distance to the nearest picked point
    for s in range(k):  # one vectorised update per picked point
        if s:
            picked[s] = int(np.argmax(dist))
        np.subtract(pts, pts[picked[s]], out=diff)
        np.minimum(dist, np.einsum("ij,ij->i", diff, diff), out=dist)
    return picked


def proportional_resample(points: np.ndarray, groups: np.ndarray, n_samples: int,
                          rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of about ``n_samples`` points, FPS within each group.

    Group g keeps ``k_g = n_samples·|g|/n`` points (at least one), so the relative density that
    structuring established is kept (paper eq. for k_i). All points when n <= n_samples.
    """
    n = len(points)
    if n <= n_samples:
        return np.arange(n)
    keep = []
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        k_g = max(1, int(round(n_samples * len(idx) / n)))
        keep.append(idx[farthest_point_sample(points[idx], k_g, int(rng.integers(len(idx))))])
    return np.sort(np.concatenate(keep))


def spectral_embedding(affinity: np.ndarray, dims: int, laplacian: str,
                       rng: np.random.Generator) -> np.ndarray:
    """(n, dims) the eigenvectors of the ``dims`` smallest eigenvalues of L_sym or L_rw.

    Both come from one symmetric solve: L_sym = I - D^-1/2 A D^-1/2 (its smallest eigenvectors
    are the largest of D^-1/2 A D^-1/2, which Lanczos finds fast), and L_rw's eigenvectors are
    D^-1/2 times L_sym's.
    """
    n = len(affinity)
    degree = affinity.sum(axis=1).astype(np.float64)
    inv_sqrt = 1.0 / np.sqrt(np.maximum(degree, 1e-12))
    # float32 halves the cost of every Lanczos product; k-means needs no more precision
    scale = inv_sqrt.astype(np.float32)
    m = affinity.astype(np.float32)
    m *= scale[:, None]
    m *= scale[None, :]
    dims = min(dims, n)
    if n <= max(64, 3 * dims):
        _, vec = np.linalg.eigh(m.astype(np.float64))
        vec = vec[:, ::-1][:, :dims]
    else:
        v0 = rng.uniform(0.5, 1.5, n)
        try:
            val, vec = eigsh(m, k=dims, which="LA", v0=v0, tol=1e-5)
        except ArpackNoConvergence as exc:  # keep what converged rather than fail the stage
            val, vec = exc.eigenvalues, exc.eigenvectors
        order = np.argsort(-val)
        vec = vec[:, order].astype(np.float64)
    vec = vec * np.sign(vec[np.argmax(np.abs(vec), axis=0), np.arange(vec.shape[1])])
    return vec * inv_sqrt[:, None] if laplacian == "rw" else vec


def kmeans_features(embedding: np.ndarray, k: int, laplacian: str) -> np.ndarray:
    """The first k eigenvectors as k-means input; rows normalised for L_sym (Ng, Jordan & Weiss)."""
    u = embedding[:, :k]
    if laplacian == "sym":
        u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    return u


def clustering_quality(affinity: np.ndarray, labels: np.ndarray, alpha: float = 1.0) -> float:
    """Q(C_k): (visible pairs inside clusters + alpha·invisible pairs across clusters) / n².

    Pairs are ordered and include i = j, so a perfect clustering of a visibility graph made of
    cliques scores 1.
    """
    n = len(labels)
    k = int(labels.max()) + 1
    onehot = np.zeros((n, k))
    onehot[np.arange(n), labels] = 1.0
    between = onehot.T @ (affinity @ onehot)  # visible pairs between clusters a and b
    sizes = onehot.sum(axis=0)
    intra = float(np.trace(between))
    inter_pairs = float(n * n - sizes @ sizes)
    inter_visible = float(between.sum()) - intra
    return (intra + alpha * (inter_pairs - inter_visible)) / float(n * n)


def absorb_small(affinity: np.ndarray, labels: np.ndarray, min_size: float) -> np.ndarray:
    """Labels with every cluster smaller than ``min_size`` merged, smallest first, into the
    cluster its points see the largest fraction of; relabelled 0..k-1.

    A handful of points that see little (behind a surface-approximation flaw) would otherwise
    earn their own cluster in Q(C_k).
    """
    labels = labels.copy()
    while True:
        ids, sizes = np.unique(labels, return_counts=True)
        if len(ids) < 2 or sizes.min() >= min_size:
            break
        small = int(np.argmin(sizes))
        members = labels == ids[small]
        seen = np.bincount(np.searchsorted(ids, labels), weights=affinity[members].sum(axis=0),
                           minlength=len(ids)) / sizes
        seen[small] = -1.0
        labels[members] = ids[int(np.argmax(seen))]
    return np.unique(labels, return_inverse=True)[1]


@dataclass(frozen=True)
class LosResult:
    """What LoS found, with the intermediate results a benchmark or a debugger wants.

    Attributes:
        labels: (m,) cluster of every structured point.
        samples: (s,) indices of the resampled points O_sr into O_s.
        sample_labels: (s,) their clusters.
        affinity: (s, s) bool visibility graph of the samples.
        quality: {k: Q(C_k)} for every k tried.
    """

    labels: np.ndarray
    samples: np.ndarray
    sample_labels: np.ndarray
    affinity: np.ndarray
    quality: dict[int, float]


def los_clustering(structured: StructuredCloud, planes: np.ndarray, config: ClusterConfig,
                   rng: np.random.Generator, progress: Progress | None = None,
                   deadline: Deadline | None = None) -> LosResult:
    """LoS clustering of O_s (see module doc); stages timed as clustering.affinity/eigen/k_search."""
    progress = progress or Progress(quiet=True)
    with progress.stage("clustering.affinity"):
        samples = proportional_resample(structured.points, structured.primary_plane,
                                        config.n_samples, rng)
        surface = approximate_surface(structured, planes, config.shape_radius)
        views = view_points(structured, planes, samples, config.inset, config.margin)
        affinity = visibility_matrix(surface, views, config.normal_tol, deadline)
    with progress.stage("clustering.eigen"):
        k_max = min(config.k_max, len(samples))
        embedding = spectral_embedding(affinity, k_max, config.laplacian, rng)
    with progress.stage("clustering.k_search"):
        from sklearn.cluster import KMeans  # here: its import costs a second every mesh run would pay

        a = affinity.astype(np.float64)
        seed = int(rng.integers(2**31 - 1))
        best, best_q, quality = None, -np.inf, {}
        for k in range(config.k_min, k_max + 1):
            if k == 1:
                lab = np.zeros(len(samples), dtype=np.int64)
            else:
                km = KMeans(n_clusters=k, n_init=config.kmeans_init, random_state=seed)
                lab = km.fit_predict(kmeans_features(embedding, k, config.laplacian)).astype(np.int64)
                lab = absorb_small(affinity, lab, config.min_segment * len(samples))
            quality[k] = clustering_quality(a, lab, config.alpha)
            if quality[k] > best_q + 1e-12:  # ties keep the smaller k
                best, best_q = lab, quality[k]
            if best_q >= 1.0 - 1e-12 and config.alpha <= 1.0:
                break  # a perfect score (e.g. a convex object: all pairs visible) cannot be beaten
    _, nearest = cKDTree(structured.points[samples]).query(structured.points)
    return LosResult(best[nearest], samples, best, affinity, quality)
