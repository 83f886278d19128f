"""The exact solver's split of large problems into boxes (``polysim.solvers.exact.partition``):
seams between parallel planes, pieces glued back across them, the deadline shared by the boxes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from polysim.evaluation.metrics import volume_iou
from polysim.evaluation.shapes import get_solid
from polysim.evaluation.structured import true_problem
from polysim.geometry.polytope import Polytope
from polysim.solvers.exact import ExactConfig, solve, solve_detailed
from polysim.solvers.exact import partition
from polysim.solvers.exact.solve import solve_partitioned
from polysim.solvers.problem import PolytopeCandidate
from polysim.util.deadline import Deadline
from polysim.util.progress import Progress


class Ticks:
    """A clock that advances one second every time it is read."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


def _part(lo, hi, ids=()) -> PolytopeCandidate:
    return PolytopeCandidate(plane_ids=tuple(ids), signs=tuple(1 for _ in ids),
                             polytope=Polytope.box(np.array(lo, float), np.array(hi, float)), score=1.0)


@pytest.fixture(scope="module")
def staircase():
    solid = get_solid("staircase")
    return solid, true_problem(solid)


def test_two_halves_of_a_box_glue_into_the_box_and_an_l_stays_two():
    halves = [_part([0, 0, 0], [0.5, 1, 1]), _part([0.5, 0, 0], [1, 1, 1])]
    glued = partition.merge_across(halves, axis=0, cut=0.5, tol=1e-9)
    assert len(glued) == 1 and glued[0].polytope.volume == pytest.approx(1.0)
    ell = [_part([0, 0, 0], [0.5, 1, 1]), _part([0.5, 0, 0], [1, 1, 0.4])]  # the union is not convex
    assert len(partition.merge_across(ell, axis=0, cut=0.5, tol=1e-9)) == 2


def test_a_piece_grows_across_the_seam_when_the_grown_part_still_fits():
    piece = _part([0, 0, 0], [0.5, 1, 1])
    inside = Polytope.box(np.zeros(3), np.array([0.8, 1.0, 1.0]))
    fits = lambda poly, piece: inside.contains_polytope(poly, 1e-9)  # noqa: E731
    lo, hi = np.zeros(3), np.array([0.8, 1.0, 1.0])
    grown = partition.extend_across([piece, _part([0.5, 0, 0], [0.8, 1, 0.5])], 0, 0.5, 1e-9, lo, hi, fits)
    assert len(grown) == 1  # the other piece lies inside the grown one
    assert grown[0].polytope.volume == pytest.approx(0.8)
    refuse = partition.extend_across([piece, _part([0.5, 0, 0], [0.8, 1, 0.5])], 0, 0.5, 1e-9, lo, hi,
                                     lambda poly, piece: False)
    assert sorted(p.polytope.volume for p in refuse) == pytest.approx([0.15, 0.5])


def test_seams_run_between_parallel_planes_and_the_leaves_are_small(staircase):
    _, problem = staircase
    frame = partition.dominant_frame(problem)
    assert np.allclose(frame @ frame.T, np.eye(3), atol=1e-9)
    turned = partition.rotated(problem, frame)
    tree = partition.split_tree(turned, 3, leaf_planes=12)
    leaves = tree.leaves()
    assert len(leaves) >= 3 and all(b.planes < len(problem.plane_ids) for b in leaves)
    planes = turned.planes[turned.plane_ids]
    parallel = np.abs(planes[:, tree.axis]) >= partition.PARALLEL_COS
    offsets = planes[parallel, 3] * np.sign(planes[parallel, tree.axis])
    assert np.min(np.abs(offsets - tree.cut)) > 4 * problem.epsilon  # not on a face: no slivers


def test_the_staircase_solved_box_by_box_is_its_twelve_steps(staircase):
    solid, problem = staircase
    log = Progress(quiet=True)
    messages = []
    log.message = messages.append
    parts = solve(problem, ExactConfig(leaf_planes=16), progress=log)
    assert any("boxes of" in m for m in messages)  # it was split
    assert len(parts) == 12
    assert volume_iou([p.polytope for p in parts], list(solid.parts)) > 0.99
    whole = solve_detailed(problem, ExactConfig(leaf_planes=0)).parts  # the same answer unsplit
    assert len(whole) == 12


def test_a_split_solve_gives_each_box_a_share_of_the_deadline_and_stops(staircase):
    _, problem = staircase
    clock = Ticks()
    deadline = Deadline(20.0, clock)
    parts = solve_partitioned(problem, ExactConfig(leaf_planes=16), deadline=deadline)
    assert parts is not None and deadline.hit
    assert clock.now < 20.0 + 200  # every box stops within a few readings of its share
    assert parts  # each box cut short still returns the intersection of its planes when it is a part
    unlimited = solve_partitioned(problem, ExactConfig(leaf_planes=16))
    assert len(unlimited) == 12


def test_a_small_problem_is_not_split(staircase):
    _, problem = staircase
    small = dataclasses.replace(problem, plane_ids=problem.plane_ids[:10])
    assert solve_partitioned(small, ExactConfig(leaf_planes=24)) is None


def test_a_box_gets_the_share_of_the_time_its_squared_planes_are_of_those_left():
    clock = Ticks()
    deadline = Deadline(101.0, clock)  # created at 1; the share is taken at 2: 100 s left
    share = partition.leaf_deadline(deadline, 10, [10, 30])
    assert share.seconds == pytest.approx(100.0 * 100 / (100 + 900)) and share.clock is clock
    assert partition.leaf_deadline(None, 10, [10]) is None


def test_the_turned_problem_reads_the_same_target_and_band(staircase):
    _, problem = staircase
    frame = partition.dominant_frame(problem)
    turned = partition.rotated(problem, frame)
    q = problem.points[:50] - problem.epsilon * problem.normals[:50]
    assert np.allclose(turned.volume(q @ frame.T), problem.volume(q))
    assert turned.volume.spacing == getattr(problem.volume, "spacing", 0.0)


def test_the_greedy_cover_of_an_empty_pool_chooses_nothing():
    # a box whose deadline share ran out before any candidate grew reaches the greedy fallback
    from polysim.solvers.exact.selection import _greedy

    chosen = _greedy(np.zeros((3, 0), dtype=bool), np.zeros(0), np.ones(3))
    assert chosen.shape == (0,)
