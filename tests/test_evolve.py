"""The EA on ground-truth fixtures (true planes, clusters = true parts) and the candidate filter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from polysim.solvers.problem import ClusterProblem, PolytopeCandidate
from polysim.util.deadline import Deadline
from polysim.solvers.ea import ClusterFitness, EvolveConfig, Operators, evolve_cluster, polish, polytope_of
from polysim.stages.filter import FilterConfig, filter_candidates
from polysim.geometry.polytope import Polytope
from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface
from polysim.stages.volume import build_target_volume


def ground_truth_problems(name: str, n: int = 12000, transform: bool = False):
    """Cluster problems built from a test solid's true planes and true parts (no other stage)."""
    solid = get_solid(name)
    if transform:
        solid = solid.transformed(random_rigid_transform(3, size=solid.diagonal))
    cloud = sample_surface(solid, n, random_state=0)
    pts, lab, planes = cloud.points, cloud.plane_labels, cloud.plane_equations
    part = cloud.meta["part_labels"]
    nrm = planes[lab, :3]
    diag = cloud.diagonal
    pairs = cKDTree(pts).query_pairs(0.02 * diag, output_type="ndarray")
    adj = np.zeros((len(planes), len(planes)), dtype=bool)
    adj[lab[pairs[:, 0]], lab[pairs[:, 1]]] = True
    adj |= adj.T
    np.fill_diagonal(adj, False)
    volume = build_target_volume(pts, nrm)
    bounds = np.stack([pts.min(0) - 0.05 * diag, pts.max(0) + 0.05 * diag])
    problems = [
        ClusterProblem(c, pts[part == c], nrm[part == c], np.unique(lab[part == c]), planes, adj, volume,
                       0.003 * diag, bounds)
        for c in range(len(solid.parts))
    ]
    whole = ClusterProblem(-1, pts, nrm, np.arange(len(planes)), planes, adj, volume, 0.003 * diag, bounds)
    return solid, problems, whole


def volume_iou(polys, solid, n=100_000):
    lo, hi = solid.bounds
    q = np.random.default_rng(1).uniform(lo, hi, (n, 3))
    truth = np.any([p.contains(q) for p in solid.parts], axis=0)
    got = np.any([p.contains(q) for p in polys], axis=0)
    return (truth & got).sum() / (truth | got).sum()


class Bars:
    def __init__(self):
        self.calls = []

    def bar(self, done, total, label=""):
        self.calls.append((done, total, label))


@pytest.fixture(scope="module")
def tilted_l():
    return ground_truth_problems("tilted_l_bracket", transform=True)


def test_true_part_clusters_give_the_true_parts(tilted_l):
    solid, problems, _ = tilted_l
    cands = [c for p in problems for c in evolve_cluster(p, EvolveConfig(), np.random.default_rng(0))]
    kept = filter_candidates(cands)
    assert len(kept) == 2
    assert volume_iou([c.polytope for c in kept], solid) > 0.99
    assert all(c.score > 0.99 for c in kept)
    assert sorted(c.cluster for c in kept) == [0, 1]


def test_one_cluster_for_the_whole_object_is_split_into_its_convex_parts():
    solid, _, whole = ground_truth_problems("u_channel")
    cands = evolve_cluster(whole, EvolveConfig(), np.random.default_rng(1))
    kept = filter_candidates(cands)
    assert len(kept) == 3
    assert volume_iou([c.polytope for c in kept], solid) > 0.98


def test_same_rng_state_gives_the_same_polytopes(tilted_l):
    _, _, whole = tilted_l
    runs = [evolve_cluster(whole, EvolveConfig(), np.random.default_rng(7)) for _ in range(2)]
    assert [(c.plane_ids, c.signs, c.score) for c in runs[0]] == [(c.plane_ids, c.signs, c.score) for c in runs[1]]
    for a, b in zip(*runs):
        assert np.array_equal(a.polytope.planes, b.polytope.planes)


def test_a_convex_cluster_is_accepted_without_search():
    _, problems, _ = ground_truth_problems("box")
    bars = Bars()
    cands = evolve_cluster(problems[0], EvolveConfig(), np.random.default_rng(0), progress=bars)
    assert len(cands) == 1 and cands[0].score > 0.99
    assert bars.calls == [(1, 1, "cluster 0")]  # no generation ran


def test_generations_are_reported_and_capped(tilted_l):
    _, _, whole = tilted_l
    bars = Bars()
    config = EvolveConfig(max_iterations=5, stall_iterations=100, restarts=2)
    evolve_cluster(whole, config, np.random.default_rng(0), progress=bars)
    assert [d for d, _, _ in bars.calls] == list(range(11))  # both runs' generations on one bar
    assert all(t == 10 and lab == "object" for _, t, lab in bars.calls)



def test_restarts_keep_the_fittest_run(tilted_l):
    """The first of several runs draws what a single run draws; the result kept is never less fit
    than it, and more runs cost more generations."""
    _, _, whole = tilted_l
    config = EvolveConfig(max_iterations=8, stall_iterations=100, population=12)
    fitness = ClusterFitness(whole, config, np.random.default_rng(3))  # the sample evolve_cluster draws first

    def score(cands):
        return fitness(tuple(tuple(sorted(zip(c.plane_ids, c.signs))) for c in cands))

    one = evolve_cluster(whole, dataclasses.replace(config, restarts=1), np.random.default_rng(3))
    bars = Bars()
    three = evolve_cluster(whole, dataclasses.replace(config, restarts=3), np.random.default_rng(3), progress=bars)
    assert score(three) >= score(one) - 1e-12
    assert max(d for d, _, _ in bars.calls) == 24 and len(bars.calls) == 25


def test_a_spent_deadline_stops_the_generations_and_returns_the_best_so_far(tilted_l):
    _, _, whole = tilted_l
    bars = Bars()
    config = EvolveConfig(max_iterations=50, stall_iterations=100)
    spent = Deadline(1e-9)
    cands = evolve_cluster(whole, config, np.random.default_rng(0), progress=bars, deadline=spent)
    assert spent.hit and len(cands) >= 1  # the initial population's best, unpolished
    assert [d for d, _, _ in bars.calls] == [config.restarts * 50]  # no generation ran, the bar is closed
    unlimited = Deadline(None)
    runs = [evolve_cluster(whole, config, np.random.default_rng(0), deadline=d) for d in (None, unlimited)]
    assert not unlimited.hit
    assert [(c.plane_ids, c.signs) for c in runs[0]] == [(c.plane_ids, c.signs) for c in runs[1]]

def test_mean_per_polytope_term_does_not_reward_extra_polytopes(tilted_l):
    _, problems, _ = tilted_l
    fit = ClusterFitness(problems[0], EvolveConfig(), np.random.default_rng(0))
    full = fit.all_planes_key()
    assert fit.terms(full).fp > 0.99
    # a second, equally perfect polytope that covers no new point: with the paper's sum F_p would
    # rise from 1 to 2 and outweigh the size penalty; with the mean the fitness must drop
    fg1, fp1 = fit.parts((full,))
    fg2, fp2 = fit.parts((full, full))
    assert fg2 == fg1 and fp2 == pytest.approx(fp1)
    assert fit((full, full)) < fit((full,))


def test_planes_are_oriented_around_a_seed_inside_the_part(tilted_l):
    _, _, whole = tilted_l
    fit = ClusterFitness(whole, EvolveConfig(), np.random.default_rng(0))
    assert len(fit.oriented) == 2 * len(fit.pool)  # both signs are available to the search
    # outward planes: the whole solid is inside the six outer ones (the two notch planes may flip)
    assert sum(fit.primary[p] == 1 for p in fit.pool) >= 6
    ops = Operators(fit, EvolveConfig(), np.random.default_rng(0))
    for _ in range(20):
        key = ops.random_polytope()
        centre = fit.interior_point(key)
        assert all(fit.sign_for(p, centre) == s for p, s in key)


@pytest.mark.slow
def test_many_planes_do_not_stall_the_search():
    solid, _, whole = ground_truth_problems("table")
    rng = np.random.default_rng(0)
    extra = rng.normal(size=(60, 3))
    extra /= np.linalg.norm(extra, axis=1)[:, None]
    centre = whole.points.mean(axis=0)
    extra_planes = np.hstack([extra, (extra @ centre + rng.uniform(0.05, 0.5, 60))[:, None]])
    planes = np.vstack([whole.planes, extra_planes])
    k = len(planes)
    adj = np.ones((k, k), dtype=bool)
    np.fill_diagonal(adj, False)
    problem = dataclasses.replace(whole, planes=planes, plane_ids=np.arange(k), adjacency=adj)
    config = EvolveConfig(max_iterations=20, stall_iterations=100)
    fit = ClusterFitness(problem, config, np.random.default_rng(0))
    assert len(fit.oriented) >= k
    cands = evolve_cluster(problem, config, np.random.default_rng(0))
    assert 1 <= len(cands) <= config.max_polytopes


def _cand(poly, score=1.0, ids=(0,), signs=(1,)):
    return PolytopeCandidate(plane_ids=ids, signs=signs, polytope=poly, score=score, cluster=0)


def test_filter_drops_low_scores_duplicates_and_contained_polytopes():
    big = Polytope.box([0, 0, 0], [2, 1, 1])
    other = Polytope.box([0, 0, 0], [1, 3, 1])
    inside = Polytope.box([0.2, 0.2, 0.2], [1.0, 0.8, 0.8])
    cands = [
        _cand(big, 0.95, (0, 1), (1, 1)),
        _cand(big, 0.99, (0, 1), (1, 1)),  # duplicate planes: the better copy stays
        _cand(other, 0.9, (2, 3), (1, -1)),
        _cand(inside, 1.0, (4, 5), (1, 1)),  # inside `big`
        _cand(Polytope.box([5, 5, 5], [6, 6, 6]), 0.2, (6,), (1,)),  # poor fit
    ]
    kept = filter_candidates(cands, FilterConfig(min_score=0.5))
    assert [(c.plane_ids, c.score) for c in kept] == [((2, 3), 0.9), ((0, 1), 0.99)]


def test_filter_drops_skins_but_keeps_features():
    base = Polytope.box([0, 0, 0], [1, 1, 1])  # diagonal of the scene ~1.8
    skin = Polytope.box([0.1, 0.1, 0.5], [0.9, 0.9, 1.01])  # adds a 1%-high layer on top
    ledge = Polytope.box([0.2, 0.2, 0.5], [0.8, 0.8, 1.1])  # adds a 10%-high block: a feature
    eave = Polytope.box([-0.1, 0.0, 0.9], [0.5, 1.0, 1.0])  # overhangs by 0.1 beside the base
    pole = Polytope.box([1.2, 0.0, 0.0], [1.22, 0.02, 1.0])  # thin, but standing apart
    parts = [_cand(p, 1.0, (i,), (1,)) for i, p in enumerate((base, skin, ledge, eave, pole))]
    kept = filter_candidates(parts, FilterConfig(min_reach=0.02), scale=1.8)
    assert sorted(c.plane_ids for c in kept) == [(0,), (2,), (3,), (4,)]
    assert len(filter_candidates(parts, FilterConfig(min_reach=0.0), scale=1.8)) == 5
    spent = Deadline(1.0, iter(range(0, 100, 5)).__next__)  # created at 0, read at 5: spent
    assert len(filter_candidates(parts, FilterConfig(min_reach=0.02), scale=1.8, deadline=spent)) == 5
    assert spent.hit
    # two near-copies of one block: each alone adds only a 0.01 sliver beside the other, but once one
    # is gone the other is measured again and is the whole block
    a, b = Polytope.box([0.2, 0.2, 0.5], [0.8, 0.8, 1.3]), Polytope.box([0.21, 0.2, 0.5], [0.81, 0.8, 1.3])
    kept = filter_candidates([_cand(base, 1.0, (0,), (1,)), _cand(a, 1.0, (1,), (1,)),
                              _cand(b, 1.0, (2,), (1,))], FilterConfig(min_reach=0.02), scale=1.8)
    assert len(kept) == 2 and kept[0].plane_ids == (0,)


def test_polytope_of_clips_to_the_bounds():
    planes = np.array([[1.0, 0, 0, 1.0], [0, 1.0, 0, 1.0]])
    bounds = np.array([[-2.0, -2, -2], [2.0, 2, 2]])
    poly = polytope_of(planes, ((0, 1), (1, -1)), bounds)
    assert poly.is_bounded
    assert poly.volume == pytest.approx(3.0 * 1.0 * 4.0)  # x in [-2,1], y in [1,2], z in [-2,2]


def test_polish_removes_redundant_polytopes_and_never_lowers_fitness(tilted_l):
    _, problems, whole = tilted_l
    config = EvolveConfig()
    fit = ClusterFitness(whole, config, np.random.default_rng(0))
    parts = [tuple(zip(c.plane_ids, c.signs)) for p in problems
             for c in evolve_cluster(p, config, np.random.default_rng(0))]
    # each true part, plus a piece of the first one cut by an extra plane of the pool
    first = parts[0]
    extra = next(q for q in fit.pool if int(q) not in {p for p, _ in first})
    piece = tuple(sorted(first + ((int(extra), -fit.sign_for(int(extra), fit.interior_point(first))),)))
    if not fit.valid(piece):
        piece = tuple(sorted(first + ((int(extra), fit.sign_for(int(extra), fit.interior_point(first))),)))
    start = (parts[0], piece, parts[1])
    result = polish(fit, start)
    assert fit(result) >= fit(start)
    assert len(result) == 2 and fit.parts(result)[0] > 0.95


def test_whole_object_table_finds_its_four_thin_legs():
    """Regression (benchmark case ``table/n0.003/o0.01/30k``): a leg is six planes, four of them in
    parallel pairs, so the G_N walk rarely draws one whole, and a leg missing one plane leaks far
    out of the target and is never kept. Random polytopes are closed with the seed-side planes
    that raise F_p; without that the EA returned 2-4 parts here (IoU 0.85-0.95)."""
    import polysim
    from benchmarks.cases import build_case, synthetic_case
    from polysim.evaluation.metrics import volume_iou as mesh_iou

    built = build_case(synthetic_case("table", 30_000, 0.003, 0.01, "base"))
    rec = polysim.reconstruct(built.cloud, seed=0)
    assert len(rec.polytopes) == 5
    assert mesh_iou(rec.meshes(), built.reference) >= 0.95


def test_filter_keeps_bars_bridging_slots():
    """What a bar adds between the strips of a slotted plate reaches half a slot's width from
    them in the middle of its faces, not at their vertices or centres (the bars were dropped as
    skins on this pose)."""
    from benchmarks.cases import synthetic_case
    from polysim.evaluation.shapes import get_solid, random_rigid_transform

    base = get_solid("slotted_plate")
    seed = synthetic_case("slotted_plate", 30_000, 0.003, 0.01, "frontier").seed
    solid = base.transformed(random_rigid_transform(seed, size=base.diagonal))
    parts = [_cand(p, 1.0, (i,), (1,)) for i, p in enumerate(solid.parts)]
    kept = filter_candidates(parts, FilterConfig(min_reach=0.02), scale=solid.diagonal)
    assert len(kept) == 6
    assert len(filter_candidates(parts, FilterConfig(min_reach=0.05), scale=solid.diagonal)) == 4  # bars reach 3.4%
