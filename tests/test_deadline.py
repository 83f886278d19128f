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


def _box_plate(thickness: float, n: int = 6000):
    from polysim.evaluation.shapes import TestSolid
    from polysim.geometry.polytope import Polytope

    plate = TestSolid("plate", [Polytope.box(np.zeros(3), np.array([1.0, 1.0, thickness]))])
    return sample_surface(plate, n, random_state=0)


def test_target_volume_skips_the_thin_wall_grid_once_the_limit_is_spent():
    from polysim.stages.volume import VolumeConfig, build_target_volume

    cloud = _box_plate(0.01)
    config = VolumeConfig(max_nodes=300_000)
    free = build_target_volume(cloud.points, cloud.normals, config)
    spent = Deadline(1.0, Ticks())  # the first reading after creation finds it expired
    cut = build_target_volume(cloud.points, cloud.normals, config, deadline=spent)
    assert spent.hit
    assert free.spacing < 0.5 * cut.spacing and cut.spacing == pytest.approx(config.spacing * cloud.diagonal)


def test_target_volume_band_vote_stops_at_the_deadline_and_stays_usable():
    from polysim.stages.volume import BAND_ROUNDS, build_target_volume

    sample = sample_surface(get_solid("l_bracket"), 8000, random_state=1)
    free = build_target_volume(sample.points, sample.normals)
    clock = Ticks()
    deadline = Deadline(3.0, clock)  # creation, the thin-wall check, then one round of the band vote
    cut = build_target_volume(sample.points, sample.normals, deadline=deadline)
    assert deadline.hit and clock.reads <= 4 < BAND_ROUNDS
    assert cut.spacing == free.spacing
    same = np.mean((cut.values < 0) == (free.values < 0))
    assert 0.95 < same < 1.0  # the unvoted band nodes took their nearest voted node's sign


def test_plane_extraction_skips_the_smallest_regions_at_the_deadline():
    from polysim.stages.planes import extract_planes

    sample = sample_surface(get_solid("staircase"), 12000, 0.001, random_state=2)
    cloud = PointCloud(sample.points, sample.normals, name="staircase")
    free = extract_planes(cloud)
    spent = Deadline(1.0, Ticks())
    cut = extract_planes(cloud, deadline=spent)
    assert spent.hit
    assert len(cut) < len(free) and len(free) >= 20
    # the regions skipped are the smallest: the planes kept still label most of the points
    assert np.mean(cut.labels >= 0) >= 0.8 * np.mean(free.labels >= 0)


def test_pipeline_hands_the_time_limit_to_planes_and_volume(monkeypatch):
    """The planes stage gets the run's deadline; when it is spent by the time the target volume is
    built (the clock jumps once the planes are done), the volume skips its fine grid and the run
    still returns parts, saying the limit was reached."""
    sample = sample_surface(get_solid("l_bracket"), 8000, 0.003, 0.01, random_state=3)
    cloud = PointCloud(sample.points, sample.normals, name="bracket")
    clock = [0.0]
    monkeypatch.setattr(pipeline, "Deadline", functools.partial(Deadline, clock=lambda: clock[0]))
    seen = {}
    extract, build = pipeline.extract_planes, pipeline.build_problems

    def planes_spy(*args, deadline=None, **kwargs):
        seen["planes"] = deadline is not None and not deadline.expired()
        out = extract(*args, deadline=deadline, **kwargs)
        clock[0] = 100.0  # the limit is spent while the planes are found
        return out

    def build_spy(*args, **kwargs):
        seen["volume"] = args[-1].expired()
        problems = build(*args, **kwargs)
        seen["spacing"] = problems[0].volume.spacing
        return problems

    monkeypatch.setattr(pipeline, "extract_planes", planes_spy)
    monkeypatch.setattr(pipeline, "build_problems", build_spy)
    result = pipeline.reconstruct(cloud, Config(time_limit=10.0), seed=0)
    assert seen["planes"] and seen["volume"]
    assert seen["spacing"] == pytest.approx(Config().volume.spacing)  # the stages' frame has a unit diagonal
    assert result.info["time_limit_reached"] and result.polytopes


def test_candidate_growth_stops_within_a_growth_at_the_deadline(staircase_problem, monkeypatch):
    """A single growth over many straddling cells can be long: once the limit is spent no further
    hull is evaluated, even in the middle of the first growth."""
    from polysim.solvers.exact import candidates as cand_module
    from polysim.solvers.exact.arrangement import build_arrangement
    from polysim.solvers.exact.config import ExactConfig
    from polysim.solvers.exact.labelling import label_cells

    config = ExactConfig()
    arr = build_arrangement(staircase_problem, config)
    labels = label_cells(arr, config.inside_fraction, config.min_points)
    seeds = np.flatnonzero(labels.inside)
    calls = []
    hull = cand_module._Evaluator.hull
    monkeypatch.setattr(cand_module._Evaluator, "hull", lambda self, members: calls.append(1) or hull(self, members))
    free = cand_module.generate_candidates(arr, labels, seeds, config.max_outside)
    total = len(calls)
    calls.clear()
    clock = Ticks()
    deadline = Deadline(4.0, clock)  # creation plus three readings: spent inside the first growth
    cut = cand_module.generate_candidates(arr, labels, seeds, config.max_outside, deadline)
    assert deadline.hit and total > 20
    assert len(calls) <= 3 and 0 < len(cut) < len(free)


def test_pipeline_leaves_the_search_a_share_and_judges_a_subsample_past_the_limit(monkeypatch):
    """The polytope search gets ``SEARCH_SHARE`` of what is left, so the filter and the fidelity
    measure end within the limit; past the limit fidelity is measured on a seeded subsample."""
    sample = sample_surface(get_solid("l_bracket"), 14000, 0.003, 0.01, random_state=3)
    cloud = PointCloud(sample.points, sample.normals, name="bracket")
    clock = [0.0]
    monkeypatch.setattr(pipeline, "Deadline", functools.partial(Deadline, clock=lambda: clock[0]))
    monkeypatch.setattr(pipeline, "FIDELITY_POINTS_AT_LIMIT", 5000)
    seen = {}
    measure = pipeline.measure

    class Spy:
        def __init__(self, solver):
            self.solver, self.seeded = solver, solver.seeded

        def run(self, problem, config, rng, progress, deadline):
            seen["search"] = deadline.seconds
            clock[0] += 1000.0  # the search runs past every limit
            return self.solver.run(problem, config, rng, progress, deadline)

    def measure_spy(parts, judged, **kwargs):
        seen["judged"] = len(judged)
        return measure(parts, judged, **kwargs)

    monkeypatch.setattr(pipeline, "SOLVERS", {name: Spy(s) for name, s in pipeline.SOLVERS.items()})
    monkeypatch.setattr(pipeline, "measure", measure_spy)
    result = pipeline.reconstruct(cloud, Config(time_limit=50.0), seed=0)
    assert seen["search"] == pytest.approx(pipeline.SEARCH_SHARE * 50.0)
    assert result.info["time_limit_reached"] and result.polytopes
    assert seen["judged"] == 5000 and result.fidelity.points == 5000 and result.fidelity.distances is None
    again = pipeline.reconstruct(cloud, Config(time_limit=50.0), seed=0)
    assert again.fidelity.to_dict() == result.fidelity.to_dict()


def test_mesh_decomposition_stops_splitting_at_the_deadline(tmp_path, monkeypatch):
    """A mesh run honours the time limit too: once it is spent no piece is split or merged, the
    pieces so far are the parts, and the run says the limit was reached."""
    import trimesh

    from polysim.io.mesh_solid import load_mesh_solid
    from polysim.stages.mesh_decompose import decompose

    path = tmp_path / "torus.obj"
    trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12).export(path)
    solid = load_mesh_solid(path)
    free = decompose(solid)
    clock = Ticks()
    cut = decompose(solid, deadline=Deadline(3.0, clock))  # creation plus two readings
    assert len(free.hulls) > 4 and "time_limit" not in free.info["bound"]
    assert len(cut.hulls) < len(free.hulls) and cut.info["bound"][0] == "time_limit"
    stamps = [0.0]
    monkeypatch.setattr(pipeline, "Deadline", functools.partial(Deadline, clock=lambda: stamps[0]))
    monkeypatch.setattr(pipeline, "decompose", lambda s, c, d: (stamps.__setitem__(0, 1e3), decompose(s, c, d))[1])
    result = pipeline.reconstruct(path, Config(time_limit=5.0), seed=0)
    assert result.info["time_limit_reached"] and result.info["mesh"]["bound"][0] == "time_limit"
    assert len(result.polytopes) < len(free.hulls)


def test_mesh_split_stops_between_scored_cuts_at_the_deadline(tmp_path):
    """The split of a large piece reads the deadline once per cut it scores, so a limit that runs
    out in the middle of the first split ends the run there: the piece stays whole."""
    import trimesh

    from polysim.io.mesh_solid import load_mesh_solid
    from polysim.stages.mesh_decompose import DecomposeConfig, _Decomposer, decompose

    path = tmp_path / "torus.obj"
    trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12).export(path)
    solid = load_mesh_solid(path)
    whole = Ticks()
    decompose(solid, deadline=Deadline(1e9, whole))  # never runs out: every reading of a full run
    clock = Ticks()
    cut = decompose(solid, deadline=Deadline(5.0, clock))  # creation, the loop's check, then four cuts scored
    root = _Decomposer(solid, DecomposeConfig())
    assert len(root.candidates(root_piece(root))) > 6  # the limit passed with cuts still to score
    assert len(cut.hulls) == 1 and cut.info["bound"][0] == "time_limit"
    assert clock.reads <= 8 < whole.reads  # and the two checks after the split and before the merge


def root_piece(decomposer):
    """The whole solid as one piece, its hull fitted (as the decomposition starts)."""
    from polysim.stages.mesh_decompose import _Piece

    s = decomposer.solid
    piece = _Piece(s.surface, s.surface_normals, s.boundary, np.zeros((0, 3)),
                   decomposer.centres(np.flatnonzero(decomposer.inside_flat)))
    piece.hull = decomposer.hull_of(piece)
    return piece


def test_mesh_fidelity_past_the_limit_is_judged_on_a_subsample_and_a_coarser_grid(tmp_path, monkeypatch):
    """Past the limit the mesh's fidelity is measured on an even subsample of its surface points,
    as many samples of the parts' surface and every other cell of its solid (the cloud path's
    subsample, for the same reason), and the result repeats."""
    import trimesh

    path = tmp_path / "torus.obj"
    trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12).export(path)
    stamps = [0.0]
    monkeypatch.setattr(pipeline, "Deadline", functools.partial(Deadline, clock=lambda: stamps[0]))
    monkeypatch.setattr(pipeline, "FIDELITY_POINTS_AT_LIMIT", 500)
    decompose, measure = pipeline.decompose, pipeline.measure
    seen = {}

    def late_decompose(solid, config, deadline):
        seen["cells"], seen["search"] = solid.inside.shape, deadline.seconds
        stamps[0] = 1e3  # the decomposition runs past every limit
        return decompose(solid, config, deadline)

    def measure_spy(parts, judged, thresholds, **kwargs):
        seen["judged"], seen["grid"], seen["samples"] = len(judged), np.shape(kwargs["mesh_inside"]), thresholds.surface_samples
        return measure(parts, judged, thresholds, **kwargs)

    monkeypatch.setattr(pipeline, "decompose", late_decompose)
    monkeypatch.setattr(pipeline, "measure", measure_spy)
    result = pipeline.reconstruct(path, Config(time_limit=5.0), seed=0)
    assert seen["search"] == pytest.approx(pipeline.MESH_SEARCH_SHARE * 5.0)
    assert result.info["time_limit_reached"] and len(result.cloud) > 1000
    assert 250 < seen["judged"] <= 500 and result.fidelity.points == seen["judged"] and seen["samples"] == 500
    assert seen["grid"] == tuple(-(-n // 2) for n in seen["cells"])
    # per-point distances are of the subsample, not of ``result.cloud``: none are passed on (as for a
    # cloud), so what explains a failure (``polysim.robot.reasons``) does not pair them with other points
    assert result.fidelity.distances is None
    from polysim.robot.reasons import explain

    explain(result.meshes(), result.cloud.points, result.fidelity)
    stamps[0] = 0.0
    again = pipeline.reconstruct(path, Config(time_limit=5.0), seed=0)
    assert again.fidelity.to_dict() == result.fidelity.to_dict()
