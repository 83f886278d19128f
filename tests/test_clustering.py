"""Weakly convex clustering (LoS, WCSEG and the exact solver's parts) against the true convex parts of the test solids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from sklearn.metrics import adjusted_rand_score
from polysim.evaluation.structured import structured
from threadpoolctl import threadpool_limits

from polysim.stages.clustering import ClusterConfig, Clusters, cluster, plane_sets
from polysim.stages.clustering.los import (absorb_small, clustering_quality, farthest_point_sample,
                                    proportional_resample, spectral_embedding)
from polysim.stages.clustering.visibility import approximate_surface
from polysim.stages.clustering.wcseg import cone_directions, oversegment, shape_diameter
from polysim.errors import PolysimError
from polysim.stages.planes import extract_planes
from polysim.geometry.polytope import Polytope
from polysim.util.progress import Progress
from polysim.evaluation.shapes import get_solid, sample_surface
from polysim.stages.structure import StructuredCloud, structure

FAST = dict(n_samples=1000)  # tests run on 1000 samples; the benchmark uses the default 3000
CONFIGS = {
    "los-rw": ClusterConfig(method="los", laplacian="rw", **FAST),
    "los-sym": ClusterConfig(method="los", laplacian="sym", **FAST),
    "wcseg": ClusterConfig(method="wcseg", **FAST),
    "parts": ClusterConfig(method="parts"),
}


@pytest.fixture(autouse=True)
def _one_thread():
    """k-means and BLAS on one thread: these problems are small and the machine is shared."""
    with threadpool_limits(1):
        yield


def _ari(truth: np.ndarray, labels: np.ndarray) -> float:
    ok = truth >= 0  # points where parts overlap or touch belong to either
    return adjusted_rand_score(truth[ok], labels[ok])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["box", "two_boxes", "l_bracket", "t_shape", "u_channel", "table",
                                  "chair", "tilted_l_bracket", "hex_prism"])
@pytest.mark.parametrize("method", ["los-rw", "wcseg"])
def test_clusters_are_the_true_convex_parts(name, method):
    st, planes, truth, parts = structured(name, 0.03)
    clusters = cluster(st, planes, CONFIGS[method], random_state=0)
    assert clusters.count == parts
    assert _ari(truth, clusters.labels) >= 0.9  # the target


@pytest.mark.parametrize("name", ["stairs", "house", "ramp", "table", "chair", "u_channel"])
def test_parts_method_splits_faces_that_overlapping_parts_share(name):
    """Stairs, house and ramp defeat LoS and WCSEG (a shared planar face is all mutually visible);
    clustering by the exact solver's parts gets each of them, and every cluster is convex."""
    st, planes, truth, parts = structured(name, 0.03)
    clusters = cluster(st, planes, CONFIGS["parts"])
    assert clusters.count == parts
    assert _ari(truth, clusters.labels) >= 0.95
    for c in range(clusters.count):  # a convex cluster: its points lie on its own convex hull
        pts = st.points[clusters.labels == c]
        hull = Polytope.from_points(pts)
        assert np.all(hull.signed_distance(pts) <= 2 * st.epsilon)


@pytest.mark.parametrize("method", list(CONFIGS))
def test_box_is_one_cluster_with_all_its_planes(method):
    st, planes, _, _ = structured("box", 0.03)
    clusters = cluster(st, planes, CONFIGS[method])
    assert clusters.count == 1 and clusters.method == CONFIGS[method].method
    assert np.array_equal(clusters.labels, np.zeros(len(st)))
    assert np.array_equal(clusters.plane_sets[0], np.arange(6))


@pytest.mark.parametrize("method", list(CONFIGS))
def test_two_disjoint_boxes_are_two_clusters(method):
    st, planes, truth, _ = structured("two_boxes", 0.03)
    clusters = cluster(st, planes, CONFIGS[method])
    assert clusters.count == 2 and _ari(truth, clusters.labels) == 1.0
    # each cluster's planes are exactly those of its box's points (shared bottom/back included)
    for c in range(2):
        own = np.unique(st.plane_ids[clusters.labels == c])
        assert np.array_equal(clusters.plane_sets[c], own[own >= 0])
    assert set(clusters.plane_sets[0]) & set(clusters.plane_sets[1])  # coplanar bottoms


def test_real_pipeline_output():
    solid = get_solid("l_bracket")
    cloud = sample_surface(solid, 12000, noise=0.003, random_state=1)
    planes = extract_planes(cloud)
    st = structure(cloud, planes)
    sd = np.stack([p.signed_distance(st.points) for p in solid.parts], axis=1)
    on = sd > -0.5 * st.epsilon
    truth = np.where(on.sum(axis=1) == 1, np.argmax(on, axis=1), -1)
    for method in ("los-rw", "wcseg"):
        clusters = cluster(st, planes.equations, CONFIGS[method])
        assert clusters.count == 2, method
        assert _ari(truth, clusters.labels) >= 0.9, method


def test_labels_and_plane_sets_contract():
    st, planes, _, _ = structured("u_channel", 0.03)
    clusters = cluster(st, planes, CONFIGS["wcseg"])
    assert isinstance(clusters, Clusters)
    assert clusters.labels.shape == (len(st),) and clusters.labels.dtype == np.int64
    assert set(np.unique(clusters.labels)) == set(range(clusters.count))
    # labels numbered in order of first appearance
    first = [int(np.flatnonzero(clusters.labels == c)[0]) for c in range(clusters.count)]
    assert first == sorted(first)
    crease = (st.plane_ids >= 0).sum(axis=1) >= 2
    for c, ps in enumerate(clusters.plane_sets):
        assert np.array_equal(ps, np.unique(ps)) and ps.dtype == np.int64
        for row in st.plane_ids[(clusters.labels == c) & crease]:  # crease/corner planes included
            assert set(row[row >= 0]) <= set(ps)


def _moved(st: StructuredCloud, planes: np.ndarray, scale: float):
    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    shift = np.array([120.0, -35.0, 8.0])
    pts = scale * st.points @ q.T + shift
    n = planes[:, :3] @ q.T
    moved_planes = np.column_stack([n, scale * planes[:, 3] + n @ shift])
    moved = StructuredCloud(pts, st.normals @ q.T, st.plane_ids, st.kinds, st.adjacency, scale * st.epsilon)
    return moved, moved_planes


@pytest.mark.slow
@pytest.mark.parametrize("method", ["los-rw", "wcseg", "parts"])
def test_deterministic_and_invariant_to_placement_and_scale(method):
    st, planes, truth, _ = structured("l_bracket", 0.03)
    a = cluster(st, planes, CONFIGS[method], random_state=3)
    b = cluster(st, planes, CONFIGS[method], random_state=3)
    assert np.array_equal(a.labels, b.labels)
    # moved and scaled, the grid's distance ties break differently, so only the answer must hold
    moved, moved_planes = _moved(st, planes, 250.0)
    c = cluster(moved, moved_planes, CONFIGS[method], random_state=3)
    assert c.count == a.count == 2
    assert _ari(truth, a.labels) >= 0.95 and _ari(truth, c.labels) >= 0.95


def test_progress_records_stage_timings():
    st, planes, _, _ = structured("box", 0.04)
    for method, stages in (("los-rw", {"affinity", "eigen", "k_search"}),
                           ("wcseg", {"oversegment", "visibility", "merge"}),
                           ("parts", {"volume", "solve", "assign"})):
        progress = Progress(quiet=True)
        cluster(st, planes, CONFIGS[method], progress=progress)
        assert {k.split(".", 1)[1] for k in progress.timings} == stages


def test_bad_input_raises_polysim_error():
    st, planes, _, _ = structured("box", 0.04)
    with pytest.raises(PolysimError, match="method"):
        ClusterConfig(method="dbscan")
    with pytest.raises(PolysimError, match="laplacian"):
        ClusterConfig(laplacian="unnormalised")
    with pytest.raises(PolysimError, match="k_min"):
        ClusterConfig(k_min=5, k_max=2)
    with pytest.raises(PolysimError, match="planes"):
        cluster(st, planes[:, :3])
    with pytest.raises(PolysimError, match="plane_ids"):
        cluster(st, planes[:3])
    bad = StructuredCloud(st.points, st.normals, st.plane_ids, st.kinds, st.adjacency[:5, :5], st.epsilon)
    with pytest.raises(PolysimError, match="adjacency"):
        cluster(bad, planes)
    flat = StructuredCloud(st.points, st.normals, st.plane_ids, st.kinds, st.adjacency, 0.0)
    with pytest.raises(PolysimError, match="epsilon"):
        cluster(flat, planes)


# ---------------------------------------------------------------- the pieces
def test_quality_prefers_the_block_partition():
    blocks = np.zeros((30, 30), dtype=bool)
    blocks[:20, :20] = blocks[20:, 20:] = True
    a = blocks.astype(float)
    truth = np.r_[np.zeros(20, int), np.ones(10, int)]
    assert clustering_quality(a, truth) == pytest.approx(1.0)
    assert clustering_quality(a, np.zeros(30, int)) == pytest.approx(a.mean())
    split = np.r_[np.zeros(10, int), np.ones(10, int), np.full(10, 2)]
    assert clustering_quality(a, split) < 1.0
    # alpha weighs the invisible pairs across clusters
    assert clustering_quality(a, truth, alpha=0.0) == pytest.approx((400 + 100) / 900)


@pytest.mark.parametrize("laplacian", ["sym", "rw"])
def test_spectral_embedding_separates_components(laplacian):
    rng = np.random.default_rng(0)
    a = np.zeros((300, 300), dtype=bool)
    a[:200, :200] = a[200:, 200:] = True
    emb = spectral_embedding(a, 4, laplacian, rng)
    assert emb.shape == (300, 4)
    # the two leading eigenvectors span the components' indicators: rows differ only across
    key = emb[:, :2] / np.abs(emb[:, :2]).max()
    first, second = key[:200].mean(axis=0), key[200:].mean(axis=0)
    assert np.abs(key[:200] - first).max() < 1e-3 and np.abs(key[200:] - second).max() < 1e-3
    assert np.linalg.norm(first - second) > 0.1


def test_proportional_farthest_point_resampling():
    rng = np.random.default_rng(0)
    pts = rng.random((4000, 3))
    groups = np.r_[np.zeros(3000, int), np.ones(1000, int)]
    idx = proportional_resample(pts, groups, 400, np.random.default_rng(1))
    assert np.all(np.diff(idx) > 0)
    assert abs((groups[idx] == 0).sum() - 300) <= 1 and abs((groups[idx] == 1).sum() - 100) <= 1
    fps = farthest_point_sample(pts, 50, 0)
    rand = rng.choice(4000, 50, replace=False)

    def min_gap(ix):
        d = np.linalg.norm(pts[ix, None] - pts[None, ix], axis=2)
        return d[np.triu_indices(len(ix), 1)].min()

    assert len(np.unique(fps)) == 50 and min_gap(fps) > 2 * min_gap(rand)
    assert np.array_equal(proportional_resample(pts[:10], groups[:10], 400, rng), np.arange(10))


def test_absorb_small_moves_slivers_to_the_cluster_they_see():
    a = np.zeros((40, 40), dtype=bool)
    a[:20, :20] = a[20:, 20:] = True
    a[36:, :20] = a[:20, 36:] = True  # points 36..39 see the first block
    labels = np.r_[np.zeros(20, int), np.ones(16, int), np.full(4, 2)]
    out = absorb_small(a, labels, 5)
    assert np.array_equal(out, np.r_[np.zeros(20, int), np.ones(16, int), np.zeros(4, int)])


def test_oversegmentation_respects_normals_and_patch_size():
    st, _, _, _ = structured("l_bracket", 0.03)
    diag = float(np.linalg.norm(np.ptp(st.points, axis=0)))
    patch = oversegment(st, 10, 10.0, 0.1 * diag)
    planar = st.kinds == 0
    for p in np.unique(patch[planar]):
        members = planar & (patch == p)
        assert len(np.unique(st.primary_plane[members])) == 1  # never across a crease
        assert pdist(st.points[members]).max(initial=0.0) <= 2 * 0.1 * diag + 1e-9  # Voronoi cell


def test_shape_diameter_of_a_slab_is_its_thickness():
    st, planes, _, _ = structured("box", 0.03)  # 0.6 x 0.4 x 0.25
    surface = approximate_surface(st, planes)
    top = np.flatnonzero((st.points[:, 2] > 0.249) & (np.abs(st.points[:, 0] - 0.3) < 0.1)
                         & (np.abs(st.points[:, 1] - 0.2) < 0.1))
    inner = st.points[top] - 0.01 * st.normals[top]
    sdf = shape_diameter(surface, inner, -st.normals[top], 24, 30.0)
    # rays in a 30° cone travel 0.24 / cos(θ); the robust mean stays within that range
    assert np.all((sdf > 0.24) & (sdf < 0.24 / np.cos(np.radians(30.0))))
    dirs = cone_directions(24, 30.0)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1) and dirs[:, 2].min() >= np.cos(np.radians(30.0)) - 1e-12


def test_plane_sets_helper_counts_every_plane_of_a_point():
    st, _, _, _ = structured("box", 0.05)
    labels = (st.points[:, 0] > 0.3).astype(np.int64)
    sets = plane_sets(st, labels, 2)
    assert len(sets) == 2 and all(len(s) == 5 for s in sets)  # each half misses one end face
