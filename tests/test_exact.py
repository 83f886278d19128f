"""Exact solver (polysim.solvers.exact): arrangement, labels, candidates, cover, and whole solves.

Whole solves use the TRUE surface planes and an exact target volume (signed distance to the
ground-truth union on a grid), so the true part count and IoU ~1 are the expected answers.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from polysim.solvers.problem import ClusterProblem
from polysim.errors import PolysimError
from polysim.solvers.exact import ExactConfig, merge_problems, solve_cluster, solve_detailed
from polysim.solvers.exact import selection as selection_module
from polysim.solvers.exact.candidates import cell_sides
from polysim.solvers.exact.selection import select_cover
from polysim.evaluation.metrics import volume_iou
from polysim.geometry.polytope import Polytope
from polysim.util.progress import Progress
from polysim.evaluation.shapes import SOLIDS, TestSolid, get_solid, sample_surface
from polysim.evaluation.structured import exact_target_volume, solid_structured, true_problem


@pytest.fixture(scope="module")
def problems() -> dict[str, tuple[TestSolid, ClusterProblem]]:
    out = {}
    for name in SOLIDS:
        solid = get_solid(name)
        out[name] = (solid, true_problem(solid))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SOLIDS))
def test_true_planes_give_true_parts(problems, name):
    solid, problem = problems[name]
    parts = solve_cluster(problem, ExactConfig(), np.random.default_rng(0))
    assert len(parts) == solid.part_count
    assert volume_iou([p.polytope for p in parts], solid) >= 0.99
    for part in parts:
        assert part.cluster == -1 and 0.85 <= part.score <= 1.0
        assert len(part.plane_ids) == len(part.signs) and set(part.signs) <= {-1, 1}
        # the part is exactly the intersection of its signed planes (H-representation with signs)
        signed = problem.planes[list(part.plane_ids)] * np.array(part.signs)[:, None]
        rebuilt = Polytope(signed).clipped(*problem.bounds)
        assert abs(rebuilt.volume - part.polytope.volume) <= 1e-9 * solid.volume


def test_result_does_not_depend_on_the_seed(problems):
    _, problem = problems["t_shape"]
    runs = [solve_cluster(problem, ExactConfig(), np.random.default_rng(seed)) for seed in (0, 1, 987654)]
    for other in runs[1:]:
        assert [(p.plane_ids, p.signs) for p in other] == [(p.plane_ids, p.signs) for p in runs[0]]
        assert all(a.polytope.planes.tobytes() == b.polytope.planes.tobytes() for a, b in zip(runs[0], other))


def test_scaled_and_moved_input_gives_the_same_parts(problems):
    solid, problem = problems["stairs"]
    mat = np.diag([250.0, 250.0, 250.0, 1.0])
    mat[:3, 3] = [1e3, -40.0, 7.0]
    moved = solid.transformed(mat)
    moved_problem = true_problem(moved)
    base = solve_cluster(problem, ExactConfig())
    again = solve_cluster(moved_problem, ExactConfig())
    assert len(again) == len(base) == solid.part_count
    assert volume_iou([p.polytope for p in again], moved) >= 0.99


def test_arrangement_is_adaptive_and_tiles_the_box(problems):
    solid, problem = problems["stairs"]
    result = solve_detailed(problem, ExactConfig())
    arr = result.arrangement
    lo, hi = problem.bounds
    assert sum(c.volume for c in arr.cells) == pytest.approx(np.prod(hi - lo), rel=1e-9)
    # the full arrangement of the stairs' planes has (kx+1)(ky+1)(kz+1) cells; the BSP far fewer
    normals = np.abs(problem.planes[:, :3])
    per_axis = [np.unique(np.round(problem.planes[normals[:, a] > 0.99, 3] * np.sign(problem.planes[normals[:, a] > 0.99, a]), 9)).size
                for a in range(3)]
    full = int(np.prod(np.array(per_axis) + 1))
    assert arr.bsp_leaves < full / 3
    for cell in arr.cells:  # every cell is convex and satisfies its own constraints
        used = np.flatnonzero(cell.signs)
        rows = arr.constraints[used] * cell.signs[used, None]
        assert np.all(cell.vertices @ rows[:, :3].T - rows[:, 3] <= 1e-9 * solid.diagonal)
        assert cell.weights.sum() == pytest.approx(cell.volume)


def test_labels_integrate_to_the_solid_volume(problems):
    solid, problem = problems["u_channel"]
    result = solve_detailed(problem, ExactConfig())
    labels = result.labels
    assert labels.inside_volume == pytest.approx(solid.volume, rel=0.02)
    assert np.all((labels.confidence >= 0) & (labels.confidence <= 1))
    assert np.all((labels.fraction >= 0) & (labels.fraction <= 1))
    # an inside cell's centre is inside the solid, an outside cell's is not (pure cells)
    for i, cell in enumerate(result.arrangement.cells):
        if not labels.mixed[i]:
            centre = cell.vertices.mean(axis=0)
            truth = any(p.contains(centre[None])[0] for p in solid.parts)
            assert truth == labels.inside[i]


def test_candidates_are_exact_convex_unions(problems):
    solid, problem = problems["l_bracket"]
    result = solve_detailed(problem, ExactConfig())
    sides = cell_sides(result.arrangement)
    labels = result.labels
    for cand in result.candidates:
        # every covered cell is on the candidate's side of each of its planes
        assert np.all(sides[np.ix_(cand.cells, cand.planes)] == cand.signs)
        if cand.outside <= 0.02 * cand.volume:
            assert cand.volume == pytest.approx(labels.volume[cand.cells].sum(), rel=1e-6)
    # the L's two maximal convex parts (the plates, overlapping at the corner) are both candidates
    vols = sorted(c.volume for c in result.candidates)
    assert max(vols) == pytest.approx(max(p.volume for p in solid.parts), rel=1e-6)
    assert any(v == pytest.approx(min(p.volume for p in solid.parts), rel=1e-6) for v in vols)


def test_cover_prefers_fewer_parts_then_less_overlap():
    # cells a, b, c; candidates {a, b}, {b, c}, {a}, {c}
    cover = np.array([[1, 0, 1, 0], [1, 1, 0, 0], [0, 1, 0, 1]], dtype=bool)
    vols = np.array([2.0, 2.0, 1.0, 1.0])
    costs = 1.0 + 0.01 * vols
    sel = select_cover(cover, costs, np.full(3, 10.0), time_limit=5.0)
    assert sel.method == "milp" and len(sel.chosen) == 2
    assert sorted(sel.chosen.tolist()) in ([0, 3], [1, 2])  # 2 parts, overlap-free
    # a negligible cell (penalty below one part) stays uncovered rather than costing a part
    sel = select_cover(np.eye(2, dtype=bool), np.ones(2), np.array([5.0, 0.3]), 5.0)
    assert sel.chosen.tolist() == [0] and sel.uncovered.tolist() == [1]
    assert sel.objective == pytest.approx(1.3)


def test_greedy_fallback_is_used_and_reported(problems, monkeypatch):
    class NoSolution:
        x = None
        status = 1

    monkeypatch.setattr(selection_module, "milp", lambda *a, **k: NoSolution())
    solid, problem = problems["u_channel"]
    stream = io.StringIO()
    result = solve_detailed(problem, ExactConfig(), Progress(stream=stream))
    assert result.used_fallback and result.selection.method == "greedy"
    assert "GREEDY FALLBACK" in stream.getvalue()
    assert volume_iou([p.polytope for p in result.parts], solid) >= 0.99


def test_cluster_problems_cover_their_own_parts():
    solid = get_solid("l_bracket")
    structured, planes, part_labels = solid_structured(solid)
    volume = exact_target_volume(solid)
    lo, hi = solid.bounds
    diag = solid.diagonal
    problems = []
    for k in range(solid.part_count):
        mine = part_labels == k
        ids = np.unique(structured.plane_ids[mine])
        problems.append(ClusterProblem(
            index=k, points=structured.points[mine], normals=structured.normals[mine],
            plane_ids=ids[ids >= 0], planes=planes, adjacency=structured.adjacency, volume=volume,
            epsilon=structured.epsilon, bounds=np.stack([lo - 0.05 * diag, hi + 0.05 * diag])))
    found = []
    for problem in problems:
        parts = solve_cluster(problem, ExactConfig())
        assert parts and all(p.cluster == problem.index for p in parts)
        found += parts
    assert volume_iou([p.polytope for p in found], solid) >= 0.99
    merged = merge_problems(problems)
    assert merged.index == -1 and len(merged.points) == sum(len(p.points) for p in problems)
    assert len(solve_cluster(merged, ExactConfig())) == solid.part_count


def test_config_validation():
    with pytest.raises(PolysimError, match="max_outside"):
        ExactConfig(max_outside=1.5)


def test_bad_problems_raise_polysim_error(problems):
    _, problem = problems["box"]
    fields = dict(problem.__dict__)
    with pytest.raises(PolysimError, match="bounds"):
        solve_cluster(ClusterProblem(**{**fields, "bounds": np.zeros((2, 3))}), ExactConfig())
    with pytest.raises(PolysimError, match="plane ids"):
        solve_cluster(ClusterProblem(**{**fields, "plane_ids": np.array([0, 99])}), ExactConfig())
    with pytest.raises(PolysimError, match="epsilon"):
        solve_cluster(ClusterProblem(**{**fields, "epsilon": 0.0}), ExactConfig())


def test_no_planes_gives_no_parts(problems):
    _, problem = problems["box"]
    empty = ClusterProblem(**{**problem.__dict__, "plane_ids": np.zeros(0, dtype=np.int64)})
    assert solve_cluster(empty, ExactConfig()) == []


def test_tie_break_min_overlap_vs_max_volume(problems):
    solid, problem = problems["stairs"]
    disjoint = solve_cluster(problem, ExactConfig(tie_break="min_overlap"))
    maximal = solve_cluster(problem, ExactConfig())
    assert ExactConfig().tie_break == "max_volume"
    assert len(disjoint) == len(maximal) == solid.part_count
    total = [sum(p.polytope.volume for p in parts) for parts in (disjoint, maximal)]
    assert total[0] == pytest.approx(solid.volume, rel=1e-6)  # least overlap: the steps only touch
    assert total[1] > 1.2 * solid.volume  # largest parts: each tower reaches the floor
    assert volume_iou([p.polytope for p in maximal], solid) >= 0.99
    with pytest.raises(PolysimError, match="tie_break"):
        ExactConfig(tie_break="random")


@pytest.mark.parametrize("name", ["l_bracket", "u_channel"])
def test_planes_and_volume_from_the_real_stages(name):
    from dataclasses import replace

    from polysim.stages.planes import extract_planes
    from polysim.evaluation.shapes import random_rigid_transform
    from polysim.stages.structure import structure
    from polysim.stages.volume import build_target_volume

    solid = get_solid(name)
    solid = solid.transformed(random_rigid_transform(1, size=solid.diagonal))
    cloud = sample_surface(solid, 15000, noise=0.003, outliers=0.01, random_state=1)
    cloud = replace(cloud, plane_labels=None, plane_equations=None, meta={})  # a scan has no plane groups
    planes = extract_planes(cloud, random_state=0)
    structured = structure(cloud, planes)
    volume = build_target_volume(structured.points, structured.normals, scale=cloud.diagonal)
    lo, hi = structured.points.min(axis=0), structured.points.max(axis=0)
    margin = 0.05 * cloud.diagonal
    problem = ClusterProblem(
        index=-1, points=structured.points, normals=structured.normals, plane_ids=np.arange(len(planes)),
        planes=planes.equations, adjacency=structured.adjacency, volume=volume,
        epsilon=float(structured.epsilon), bounds=np.stack([lo - margin, hi + margin]))
    parts = solve_cluster(problem, ExactConfig())
    assert len(parts) == solid.part_count
    assert volume_iou([p.polytope for p in parts], solid) >= 0.97
    assert all(p.score >= 0.9 for p in parts)


def test_solver_on_a_box_of_near_parallel_plane_pairs():
    """The plane set (tests/test_polytope.py) on which the polytope LP failed mid-solve on the
    t_shape benchmark scan: the solver returns that box, not a PolysimError."""
    from test_polytope import LP_STATUS_15_BOX

    solid = TestSolid("step", (Polytope(LP_STATUS_15_BOX),))
    parts = solve_cluster(true_problem(solid, n_points=3000), ExactConfig())
    assert len(parts) == 1
    assert volume_iou([p.polytope for p in parts], solid) > 0.99


def _scan(name: str, transform_seed: int, sample_seed: int, n: int):
    """(solid, cloud) as a scanner gives it: moved solid, noise 0.3 %, outliers 1 %, no plane groups."""
    from polysim.geometry.cloud import PointCloud
    from polysim.evaluation.shapes import random_rigid_transform

    solid = get_solid(name)
    solid = solid.transformed(random_rigid_transform(transform_seed, size=solid.diagonal))
    sample = sample_surface(solid, n, noise=0.003, outliers=0.01, random_state=sample_seed)
    return solid, PointCloud(sample.points, sample.normals, name=name)


@pytest.mark.slow
@pytest.mark.parametrize("case", [
    # benchmarks/cases.py "t_shape/n0.003/o0.01/30k": near-parallel plane pairs made the polytope
    # inscribed-ball LP fail (HiGHS status 15) inside the exact solver, and the whole run with it
    ("t_shape", 1204249800, 1204249801, 30000),
    # the L-bracket scan of tests/test_pipeline.py (seed 1), once moved off to t_shape for the same error
    ("l_bracket", 1, 1, 20000),
])
def test_exact_solver_through_the_pipeline_on_scans(case):
    from polysim.pipeline import Config, reconstruct

    name, transform_seed, sample_seed, n = case
    solid, cloud = _scan(name, transform_seed, sample_seed, n)
    for seed in (0, 1):
        result = reconstruct(cloud, Config(solver="exact"), seed=seed)
        assert len(result.polytopes) == solid.part_count
        assert volume_iou(result.meshes(), solid) > 0.97
