"""Weakly convex segmentation, WCSEG (van Kaick et al. 2014, as paper §3.3.2 summarises).

1. Over-segmentation: region growing on normals over the k-NN graph of the planar structured
   points, each smooth region then cut into compact patches (Voronoi cells of farthest-point
   seeds, radius ``patch_size``·diagonal). Crease and corner points join their nearest patch.
2. Neighbour merging: adjacent segments merge, most mutually visible first, while the fraction of
   visible sample pairs between them is at least ``merge_visibility`` (same line-of-sight test as
   LoS, on samples spread over the patches); near-ties go to the largest pair, so faces and parts
   form before the patches at their junctions choose a side. Segments left with fewer than
   ``min_segment`` of the samples then join their most visible neighbour.
3. Volumetric merging: adjacent segments whose Shape Diameter Function medians are within
   ``sdf_similarity`` of each other merge when their mutual visibility is at least the laxer
   ``sdf_visibility``. The SDF of a point is the robust mean length of rays cast inward in a cone
   around its inward normal (Shapira et al. 2008), on the same surface approximation.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from polysim.util.deadline import Deadline
from polysim.util.progress import Progress
from polysim.stages.clustering.config import ClusterConfig
from polysim.stages.structure import PLANAR, StructuredCloud
from polysim.stages.clustering.los import proportional_resample
from polysim.stages.clustering.visibility import SurfaceApproximation, approximate_surface, view_points, visibility_matrix



def knn_edges(points: np.ndarray, k: int) -> np.ndarray:
    """(e, 2) undirected k-nearest-neighbour edges i < j."""
    k = min(k, len(points) - 1)
    if k < 1:
        return np.zeros((0, 2), dtype=np.int64)
    _, nbr = cKDTree(points).query(points, k=k + 1)
    i = np.repeat(np.arange(len(points)), k)
    j = nbr[:, 1:].ravel()
    return np.unique(np.sort(np.column_stack([i, j]), axis=1), axis=0)


def oversegment(structured: StructuredCloud, knn: int, max_angle: float, patch_radius: float) -> np.ndarray:
    """(m,) patch of every structured point (see module doc, step 1). Angles in degrees."""
    pts, nrm = structured.points, structured.normals
    planar = np.flatnonzero(structured.kinds == PLANAR)
    if len(planar) == 0:
        planar = np.arange(len(pts))
    e = knn_edges(pts[planar], knn)
    smooth = np.einsum("ij,ij->i", nrm[planar[e[:, 0]]], nrm[planar[e[:, 1]]]) >= np.cos(np.radians(max_angle))
    e = e[smooth]
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(planar), len(planar)))
    n_regions, region = connected_components(graph, directed=False)
    patch = np.empty(len(planar), dtype=np.int64)
    next_id = 0
    for r in range(n_regions):  # a few dozen smooth regions
        idx = np.flatnonzero(region == r)
        seeds = _covering_seeds(pts[planar[idx]], patch_radius)
        _, cell = cKDTree(pts[planar[idx]][seeds]).query(pts[planar[idx]])
        patch[idx] = next_id + cell
        next_id += len(seeds)
    labels = np.empty(len(pts), dtype=np.int64)
    labels[planar] = patch
    rest = np.setdiff1d(np.arange(len(pts)), planar)
    if len(rest):
        _, near = cKDTree(pts[planar]).query(pts[rest])
        labels[rest] = patch[near]
    return labels


def _covering_seeds(points: np.ndarray, radius: float) -> np.ndarray:
    """Farthest-point seeds until every point is within ``radius`` of one."""
    seeds = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    while dist.max() > radius:
        seeds.append(int(np.argmax(dist)))
        np.minimum(dist, np.linalg.norm(points - points[seeds[-1]], axis=1), out=dist)
    return np.asarray(seeds)


def cone_directions(count: int, half_angle: float) -> np.ndarray:
    """(count, 3) unit vectors spread evenly (Fibonacci spiral) in a cone about +z; degrees."""
    k = np.arange(count) + 0.5
    cos_t = 1.0 - (k / count) * (1.0 - np.cos(np.radians(half_angle)))
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    sin_t = np.sqrt(1.0 - cos_t**2)
    return np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])


def shape_diameter(surface: SurfaceApproximation, origins: np.ndarray, inward: np.ndarray,
                   rays: int, half_angle: float) -> np.ndarray:
    """(n,) SDF: mean length of the inward cone rays within one std of their median (inf: no hit)."""
    n = len(origins)
    helper = np.where(np.abs(inward[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(inward, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(inward, u)
    cone = cone_directions(rays, half_angle)
    dirs = (cone[None, :, 0:1] * u[:, None] + cone[None, :, 1:2] * v[:, None]
            + cone[None, :, 2:3] * inward[:, None]).reshape(-1, 3)
    dist = surface.first_hit(np.repeat(origins, rays, axis=0), dirs).reshape(n, rays)
    dist = np.where(np.isfinite(dist), dist, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan rows: no hit at all
        med = np.nanmedian(dist, axis=1, keepdims=True)
        std = np.nanstd(dist, axis=1, keepdims=True)
        close = np.where(np.abs(dist - med) <= std + 1e-12 * np.abs(med), dist, np.nan)
        sdf = np.nanmean(close, axis=1)
    return np.where(np.isfinite(sdf), sdf, np.inf)


class _Merger:
    """Greedy merging of adjacent groups of patches, in phases with different rules.

    Holds, per current group, the visible and total sample pairs to every other group (these
    just add up when two groups merge) and the adjacency. ``run(accept)`` merges the
    best-scoring adjacent pair until ``accept`` allows none; ``accept`` maps (visible fraction
    (g, g), pair counts (g, g), sizes (g,)) to scores, -inf where a merge is not allowed.
    """

    def __init__(self, vis: np.ndarray, pairs: np.ndarray, sizes: np.ndarray, adjacent: np.ndarray):
        self.vis, self.pairs = vis.astype(np.float64).copy(), pairs.astype(np.float64).copy()
        self.sizes, self.adjacent = sizes.astype(np.float64).copy(), adjacent.copy()
        self.group = np.arange(len(vis))  # current group (its representative) of every patch
        self.alive = np.ones(len(vis), dtype=bool)

    def run(self, accept) -> np.ndarray:
        g = len(self.vis)
        while True:
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.where(self.pairs > 0, self.vis / self.pairs, 0.0)
            live = self.adjacent & self.alive[:, None] & self.alive[None, :]
            score = np.where(live, accept(frac, self.pairs, self.sizes), -np.inf)
            np.fill_diagonal(score, -np.inf)
            a, b = divmod(int(np.argmax(score)), g)
            if not np.isfinite(score[a, b]):
                return self.group.copy()
            a, b = min(a, b), max(a, b)
            for mat in (self.vis, self.pairs):
                mat[a] += mat[b]
                mat[:, a] += mat[:, b]
            self.adjacent[a] |= self.adjacent[b]
            self.adjacent[:, a] |= self.adjacent[:, b]
            self.adjacent[a, a] = False
            self.sizes[a] += self.sizes[b]
            self.alive[b] = False
            self.group[self.group == b] = a


@dataclass(frozen=True)
class WcsegResult:
    """What WCSEG found, with its intermediate results.

    Attributes:
        labels: (m,) segment of every structured point.
        patches: (m,) the over-segmentation.
        after_visibility: (m,) segments after neighbour (visibility) merging.
        samples: (s,) indices of the visibility samples into O_s.
        sdf: (s,) shape diameter of each sample (input units).
    """

    labels: np.ndarray
    patches: np.ndarray
    after_visibility: np.ndarray
    samples: np.ndarray
    sdf: np.ndarray


def wcseg_clustering(structured: StructuredCloud, planes: np.ndarray, config: ClusterConfig,
                     rng: np.random.Generator, progress: Progress | None = None,
                     deadline: Deadline | None = None) -> WcsegResult:
    """WCSEG of O_s (see module doc); stages timed as clustering.oversegment/.visibility/.merge."""
    progress = progress or Progress(quiet=True)
    pts = structured.points
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    with progress.stage("clustering.oversegment"):
        patch = oversegment(structured, config.knn, config.patch_angle, config.patch_size * diag)
        n_patch = int(patch.max()) + 1
        e = knn_edges(pts, config.knn)
        e = e[patch[e[:, 0]] != patch[e[:, 1]]]
        adjacent = np.zeros((n_patch, n_patch), dtype=bool)
        adjacent[patch[e[:, 0]], patch[e[:, 1]]] = True
        adjacent |= adjacent.T
    with progress.stage("clustering.visibility"):
        samples = proportional_resample(pts, patch, config.n_samples, rng)
        surface = approximate_surface(structured, planes, config.shape_radius)
        views = view_points(structured, planes, samples, config.inset, config.margin)
        affinity = visibility_matrix(surface, views, config.normal_tol, deadline)
        onehot = np.zeros((len(samples), n_patch))
        onehot[np.arange(len(samples)), patch[samples]] = 1.0
        vis = onehot.T @ (affinity.astype(np.float64) @ onehot)
        size = onehot.sum(axis=0)
        pairs = np.outer(size, size)
        sdf = shape_diameter(surface, views.inner, -structured.normals[samples], config.sdf_rays,
                             config.sdf_cone)
    with progress.stage("clustering.merge"):
        merger = _Merger(vis, pairs, size, adjacent)
        # 2. most visible first; among (near) ties the largest pair first, so whole faces and
        # parts form before the small patches at their junctions choose a side
        biggest = pairs.max()

        def visible(frac: np.ndarray, npairs: np.ndarray, _) -> np.ndarray:
            score = np.floor(frac * 100.0) / 100.0 + 1e-3 * npairs / biggest
            return np.where(frac >= config.merge_visibility, score, -np.inf)

        merger.run(visible)
        # segments with under min_segment of the samples join their most visible neighbour
        small_limit = config.min_segment * len(samples)

        def small(frac: np.ndarray, _, sizes: np.ndarray) -> np.ndarray:
            tiny = sizes < small_limit
            return np.where(tiny[:, None] | tiny[None, :], frac, -np.inf)

        after_vis = merger.run(small)[patch]
        # 3. volumetric merging by the median SDF of each segment's samples
        sample_patch = patch[samples]

        def volumetric(frac: np.ndarray, _, __) -> np.ndarray:
            owner = merger.group[sample_patch]
            med = np.full(len(frac), np.inf)
            for r in np.unique(owner):  # a few segments
                med[r] = _finite_median(sdf[owner == r])
            with np.errstate(invalid="ignore"):
                rel = np.abs(med[:, None] - med[None, :]) / np.maximum(med[:, None], med[None, :])
            ok = np.isfinite(rel) & (rel <= config.sdf_similarity) & (frac >= config.sdf_visibility)
            return np.where(ok, -rel, -np.inf)

        final = merger.run(volumetric)
    return WcsegResult(final[patch], patch, after_vis, samples, sdf)


def _finite_median(x: np.ndarray) -> float:
    """Median of the finite values (inf when there are none: such a segment never SDF-merges)."""
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else np.inf
