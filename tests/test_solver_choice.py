"""The default solver ("auto"): the EA for objects of few planes, the exact solver for large ones."""

from __future__ import annotations


import pytest

from benchmarks import cases
from polysim.errors import PolysimError
from polysim.evaluation.metrics import volume_iou
from polysim.pipeline import Config, reconstruct
from polysim.solvers import SOLVER_NAMES


def test_auto_picks_the_ea_up_to_max_object_planes_and_the_exact_solver_beyond():
    auto = Config()
    assert auto.solver == "auto" and set(SOLVER_NAMES) == {"auto", "ea", "exact"}
    n = auto.max_object_planes
    assert auto.solver_for(n) == "ea" and auto.solver_for(n + 1) == "exact"
    assert Config(max_object_planes=40).solver_for(30) == "ea"
    assert Config(solver="ea").solver_for(300) == "ea" and Config(solver="exact").solver_for(3) == "exact"
    assert auto.object_scope(n) and auto.object_scope(300)  # both solvers solve the whole object
    with pytest.raises(PolysimError, match="auto"):
        Config(solver="fastest")


@pytest.mark.slow
def test_the_default_gives_a_twelve_step_staircase_its_twelve_parts():
    """28 planes, 12 parts: more than the EA's individuals hold (it gave 22 parts at IoU 0.90)."""
    built = cases.build_case(cases.synthetic_case("staircase", 30_000, 0.003, 0.01, "frontier"))
    result = reconstruct(built.cloud, seed=0)
    assert result.info["solver"] == "exact"
    assert len(result.polytopes) == 12 and volume_iou(result.meshes(), built.reference) >= 0.99


@pytest.mark.slow
def test_the_default_keeps_the_ea_on_an_object_of_few_planes():
    """The thin-walled box (11 planes): the EA's run, draw for draw."""
    built = cases.build_case(cases.synthetic_case("thin_box", 30_000, 0.003, 0.01, "frontier"))
    auto = reconstruct(built.cloud, seed=3)
    assert auto.info["solver"] == "ea" and len(auto.polytopes) == 5
    assert auto.to_json() == reconstruct(built.cloud, Config(solver="ea"), seed=3).to_json().replace(
        '"solver": "ea"', '"solver": "auto"')
