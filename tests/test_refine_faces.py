"""The EA's last step: faces moved to the near-parallel plane the noisy input points sit on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from polysim.evaluation.shapes import sample_surface
from polysim.solvers.ea import ClusterFitness, EvolveConfig, refine_faces
from test_evolve import ground_truth_problems

PAYING = EvolveConfig(face_tolerance=0.01)  # faces may cost fitness for support (not the default)
NOISE = 0.01  # of the diagonal: a table leg (0.06 wide) is 3.8 σ, its outer face 2.5 σ inside the top's side


@pytest.fixture(scope="module")
def table():
    """The table's true planes and noise-free samples as the structured points
    (``ground_truth_problems``), a 1%-noise cloud as the input samples, ε three noise σ as the
    structuring stage sets it."""
    solid, _, whole = ground_truth_problems("table")
    noisy = sample_surface(solid, 30_000, NOISE, random_state=1)
    return solid, dataclasses.replace(whole, epsilon=3.0 * NOISE * noisy.diagonal,
                                      samples=(noisy.points, noisy.normals))


def _plane(planes: np.ndarray, normal, offset: float) -> int:
    hit = np.flatnonzero((planes[:, :3] @ np.asarray(normal, float) > 0.999) & (np.abs(planes[:, 3] - offset) < 1e-6))
    assert len(hit) == 1
    return int(hit[0])


def _parts(solid, planes: np.ndarray) -> tuple:
    """The true parts as keys of outward planes: each face on the surface plane with its normal
    nearest outside it (a leg's top, buried in the table top, on the top's upper face)."""
    keys = []
    for part in solid.parts:
        key = []
        for row in np.asarray(part.planes):
            same = np.flatnonzero(planes[:, :3] @ row[:3] > 0.999)
            outside = same[planes[same, 3] >= row[3] - 1e-9]
            key.append((int(outside[np.argmin(planes[outside, 3])]), 1))
        keys.append(tuple(sorted(key)))
    return tuple(keys)


def _leg_on_the_tops_side(problem, truth: tuple) -> tuple[tuple, int, int]:
    """``truth`` with one leg's outer face (x = 0.04) on the top's side plane (x = 0) instead."""
    planes = np.asarray(problem.planes)
    leg_face, top_side = _plane(planes, [-1, 0, 0], -0.04), _plane(planes, [-1, 0, 0], 0.0)
    leg = next(i for i, k in enumerate(truth) if (leg_face, 1) in k)
    wrong = tuple(sorted(set(truth[leg]) - {(leg_face, 1)} | {(top_side, 1)}))
    return truth[:leg] + (wrong,) + truth[leg + 1:], leg_face, top_side


def test_a_leg_on_the_tops_side_plane_moves_to_its_own_face(table):
    solid, problem = table
    truth = _parts(solid, np.asarray(problem.planes))
    start, leg_face, top_side = _leg_on_the_tops_side(problem, truth)
    fit = ClusterFitness(problem, PAYING, np.random.default_rng(0))
    leg = next(i for i, k in enumerate(start) if (top_side, 1) in k and len(k) == 6 and k != truth[0])
    assert fit.support(truth[leg], (leg_face, 1)) > 2 * fit.support(start[leg], (top_side, 1))
    assert refine_faces(fit, start) == truth
    free = ClusterFitness(problem, EvolveConfig(), np.random.default_rng(0))
    assert refine_faces(free, start) == truth  # noise-free structured points: the move costs no fitness


def test_true_faces_stay_and_nothing_moves_without_samples(table):
    solid, problem = table
    truth = _parts(solid, np.asarray(problem.planes))
    fit = ClusterFitness(problem, PAYING, np.random.default_rng(0))
    assert refine_faces(fit, truth) == truth
    start, _, _ = _leg_on_the_tops_side(problem, truth)
    bare = ClusterFitness(dataclasses.replace(problem, samples=None), PAYING, np.random.default_rng(0))
    assert refine_faces(bare, start) == start


@pytest.mark.slow
def test_table_at_one_percent_noise_keeps_its_legs_thin():
    """Regression (benchmark case ``table/n0.01/o0.01/30k``): its legs took the top's side planes
    (IoU 0.824, the legs 0.10-0.16 wide instead of 0.06)."""
    import polysim
    from benchmarks.cases import build_case, synthetic_case
    from polysim.evaluation.metrics import volume_iou

    from polysim.config import Config

    built = build_case(synthetic_case("table", 30_000, 0.01, 0.01, "base"))
    rec = polysim.reconstruct(built.cloud, Config(evolve=PAYING), seed=0)
    assert len(rec.polytopes) == 5
    assert volume_iou(rec.meshes(), built.reference) >= 0.94
