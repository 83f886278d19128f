"""The time limit reaches every stage: a ticking clock (one tick per reading) instead of the wall
clock, so the assertions hold on any machine at any load."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import polysim.pipeline as pipeline
from polysim.config import Config
from polysim.evaluation.shapes import get_solid, sample_surface
from polysim.geometry.cloud import PointCloud
from polysim.solvers.exact import solve_detailed
from polysim.stages.clustering.visibility import approximate_surface, view_points, visibility_matrix
from polysim.util.deadline import Deadline
from polysim.evaluation.structured import solid_structured, true_problem


class Ticks:
    """A clock that advances one second every time it is read."""

    def __init__(self) -> None:
        self.now = 0.0
        self.reads = 0

    def __call__(self) -> float:
        self.reads += 1
        self.now += 1.0
        return self.now


def test_portion_shares_the_clock_and_reports_back():
    clock = Ticks()
    whole = Deadline(100.0, clock)
    part = whole.portion(0.5)
    assert part.clock is clock and part.seconds == pytest.approx(0.5 * 99.0)
    while not part.expired():
        pass
    assert not whole.hit
    whole.absorb(part)
    assert whole.hit and whole.remaining() > 0.0
    assert Deadline(None, clock).portion(0.5).seconds is None


@pytest.fixture(scope="module")
def staircase_problem():
    return true_problem(get_solid("staircase"))


def test_exact_solver_stops_splitting_growing_and_covering_at_the_deadline(staircase_problem):
    free = solve_detailed(staircase_problem)
    assert len(free.parts) == 12 and not free.arrangement.budget_hit
    clock = Ticks()
    limit = 10.0  # ten readings: the arrangement is cut off long before it is done
    deadline = Deadline(limit, clock)
    cut = solve_detailed(staircase_problem, deadline=deadline)
    assert deadline.hit and cut.arrangement.budget_hit
    assert cut.arrangement.bsp_leaves < free.arrangement.bsp_leaves / 2
    assert len(cut.arrangement.cells) < len(free.arrangement.cells) / 2
    # after the limit each step reads the clock once and stops: one reading per cell left on the
    # stack or offered for refinement, one per step after
    assert clock.reads - limit <= len(cut.arrangement.cells) + 10
    assert len(cut.candidates) < len(free.candidates)
    assert cut.parts  # the intersection of all planes when the coarse cells give nothing better


def test_visibility_stops_at_the_deadline():
    structured, planes, _ = solid_structured(get_solid("l_bracket"))
    index = np.arange(0, len(structured), max(1, len(structured) // 400))
    surface = approximate_surface(structured, planes)
    views = view_points(structured, planes, index)
    full = visibility_matrix(surface, views)
    clock = Ticks()
    spent = Deadline(1.0, clock)
    cut = visibility_matrix(surface, views, deadline=spent)
    assert spent.hit and clock.reads <= 3
    assert full.sum() > len(index) and np.array_equal(cut, np.eye(len(index), dtype=bool))


def test_pipeline_gives_the_clustering_half_of_the_budget_and_stops_there(monkeypatch):
    solid = get_solid("l_bracket")
    sample = sample_surface(solid, 8000, 0.003, 0.01, random_state=3)
    cloud = PointCloud(sample.points, sample.normals, name="bracket")
    clock = Ticks()
    monkeypatch.setattr(pipeline, "Deadline", functools.partial(Deadline, clock=clock))
    seen = {}
    original = pipeline.cluster

    def spy(*args, deadline=None, **kwargs):
        seen["seconds"], seen["reads"] = deadline.seconds, clock.reads
        out = original(*args, deadline=deadline, **kwargs)
        seen["hit"] = deadline.hit
        return out

    monkeypatch.setattr(pipeline, "cluster", spy)
    result = pipeline.reconstruct(cloud, Config(solver="exact", scope="cluster", time_limit=30.0), seed=0)
    assert seen["seconds"] == pytest.approx(0.5 * (30.0 - (seen["reads"] - 1)), abs=1.5)
    assert seen["hit"] and result.info["time_limit_reached"] and result.polytopes
