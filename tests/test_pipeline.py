"""The whole pipeline through the Python API: quality on a test solid, determinism, configs, errors."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest
import trimesh

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError
from polysim.solvers.ea import EvolveConfig
from polysim.evaluation.metrics import volume_iou
from polysim.pipeline import Config, reconstruct
from polysim.stages.planes import extract_planes
from polysim.util.progress import Progress
from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface


def scan(name: str, seed: int = 0, n: int = 20000):
    solid = get_solid(name)
    solid = solid.transformed(random_rigid_transform(seed, size=solid.diagonal))
    cloud = sample_surface(solid, n, noise=0.003, outliers=0.01, random_state=seed)
    # what a scanner gives: no ground-truth plane groups
    return solid, dataclasses.replace(cloud, plane_labels=None, plane_equations=None, meta={})


@pytest.fixture(scope="module")
def bracket():
    solid, cloud = scan("l_bracket", seed=1)
    progress = Progress(quiet=True)
    return solid, cloud, reconstruct(cloud, seed=0, progress=progress)


def test_l_bracket_scan_gives_its_two_boxes(bracket):
    solid, _, result = bracket
    assert len(result.polytopes) == 2
    assert volume_iou(result.meshes(), solid) > 0.97
    for part in result.polytopes:
        assert np.allclose(np.linalg.norm(part.planes[:, :3], axis=1), 1.0)
        # every vertex on or inside every facet plane, and the mesh is closed and outward
        assert np.all(part.vertices @ part.planes[:, :3].T - part.planes[:, 3] < 1e-6 * solid.diagonal)
        mesh = part.mesh()
        assert mesh.is_watertight and mesh.volume > 0
        assert 0.8 <= part.score <= 1.0


def test_result_records_stages_and_is_serialisable(bracket, tmp_path):
    _, cloud, result = bracket
    for stage in ("load", "planes", "structure", "volume", "polytopes", "filter"):
        assert stage in result.timings
    assert len(result.structured) > 0 and result.clusters.count == 1
    path = result.write_json(tmp_path / "x.polytopes.json")
    assert [p.name for p in tmp_path.iterdir()] == ["x.polytopes.json"]  # no temp file left
    doc = json.loads(path.read_text())
    assert doc["schema"] == 1 and len(doc["polytopes"]) == 2
    first = doc["polytopes"][0]
    assert set(first) >= {"planes", "vertices", "faces", "score"}
    assert doc["config"]["evolve"]["population"] == EvolveConfig().population
    assert doc["timings"] == {}  # by default: only input, config and seed decide the bytes
    assert json.loads(result.to_json(timings=True))["timings"]["planes"] > 0


def test_same_seed_same_bytes(bracket):
    _, cloud, result = bracket
    again = reconstruct(cloud, seed=0)
    assert again.to_json() == result.to_json()


@pytest.mark.slow
def test_the_exact_solver_gives_the_same_bytes_for_any_seed():
    from benchmarks import cases  # the benchmark's judged chair: its RANSAC planes move by ~1e-9 with the seed

    case = next(c for c in cases.all_cases() if c.id == "chair/n0.003/o0.01/30k")
    cloud = cases.build_case(case).cloud
    assert extract_planes(cloud, random_state=0).equations.tobytes() != \
        extract_planes(cloud, random_state=1).equations.tobytes()
    # ...and with them its parts' bytes did; the exact path draws from a fixed stream instead
    docs = [json.loads(reconstruct(cloud, Config(solver="exact"), seed=s).to_json()) for s in (0, 1)]
    assert len(docs[0]["polytopes"]) == 4 and docs[0]["polytopes"] == docs[1]["polytopes"]


def test_moving_and_scaling_the_input_moves_and_scales_the_result(bracket):
    _, cloud, result = bracket
    moved = PointCloud(cloud.points * 25.0 + np.array([3.0, -7.0, 11.0]), cloud.normals, name="moved")
    other = reconstruct(moved, seed=0)
    assert len(other.polytopes) == len(result.polytopes)
    vol = sorted(p.mesh().volume for p in other.polytopes)
    ref = sorted(p.mesh().volume * 25.0**3 for p in result.polytopes)
    np.testing.assert_allclose(vol, ref, rtol=0.02)


def test_mesh_and_cloud_paths_are_accepted(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    box.apply_translation([5.0, 0.0, 0.0])
    path = tmp_path / "box.obj"
    box.export(path)
    result = reconstruct(path, seed=0)
    assert len(result.polytopes) == 1
    assert result.name == "box"
    assert result.polytopes[0].mesh().volume == pytest.approx(1.0, rel=0.03)


def test_config_files_and_bad_settings(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('solver = "ea"\n[evolve]\npopulation = 20\nscope = "cluster"\n[clustering]\nmethod = "wcseg"\n')
    config = Config.load(toml)
    assert config.evolve.population == 20 and config.scope == "cluster"  # the former [evolve] scope still loads
    assert config.clustering.method == "wcseg"
    assert Config.from_dict({"solver": "ea", "exact": {"scope": "cluster"}}).scope is None  # not the active solver
    js = tmp_path / "c.json"
    js.write_text(json.dumps({"filter": {"min_score": 0.9}, "volume": {"surface": "poisson"}}))
    config = Config.load(js)
    assert config.filter.min_score == 0.9 and config.volume.surface == "poisson"
    for text in ('[evolve]\nbogus = 1\n', 'nonsense = 2\n', 'solver = "magic"\n', '[evolve\n',
                 '[evolve]\nscope = "both"\n', 'partition = "clusters"\n'):
        toml.write_text(text)
        with pytest.raises(PolysimError):
            Config.load(toml)
    with pytest.raises(PolysimError):
        Config.load(tmp_path / "missing.toml")


def test_invalid_input_raises_polysim_error(tmp_path):
    with pytest.raises(PolysimError):
        reconstruct(tmp_path / "nothing.ply")
    with pytest.raises(PolysimError):
        reconstruct(PointCloud(np.zeros((5, 3))))
    with pytest.raises(PolysimError):
        reconstruct(PointCloud(np.zeros((100, 3))))
    with pytest.raises(PolysimError):
        reconstruct(42)


def test_exact_solver_is_selectable():
    solid, cloud = scan("t_shape", seed=0)
    result = reconstruct(cloud, Config(solver="exact"), seed=0)
    assert len(result.polytopes) == 2
    assert volume_iou(result.meshes(), solid) > 0.95


def test_time_limit_returns_the_best_so_far_and_says_so(bracket):
    _, cloud, result = bracket
    assert result.info["time_limit_reached"] is False
    stream = io.StringIO()
    for solver in ("ea", "exact"):
        limited = reconstruct(cloud, Config(solver=solver, time_limit=1e-6), seed=0,
                              progress=Progress(quiet=False, stream=stream))
        assert limited.info["time_limit_reached"] is True and len(limited.polytopes) >= 1
        assert json.loads(limited.to_json())["config"]["time_limit"] == 1e-6
    warnings = [line for line in stream.getvalue().splitlines() if "time limit reached" in line]
    assert len(warnings) == 2  # one line per run
    with pytest.raises(PolysimError, match="time_limit"):
        Config(time_limit=0.0)


def test_a_part_closed_by_the_clipping_box_is_closed_at_the_points_instead():
    from polysim.geometry.box import close_open_sides
    from polysim.geometry.polytope import Polytope

    points_box = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 1.0]])
    bounds = points_box + np.array([[-0.1], [0.1]])
    # a part bounded by fitted planes on five sides and open below: the box closes it at z = -0.1
    walls = Polytope.box([0.5, 0.2, -5.0], [1.5, 0.8, 0.7]).planes[[0, 1, 2, 3, 5]]
    open_part = Polytope(walls).clipped(*bounds).without_redundant()
    closed = close_open_sides(open_part, bounds, points_box)
    assert closed.vertices[:, 2].min() == pytest.approx(0.0)
    assert closed.volume == pytest.approx(1.0 * 0.6 * 0.7)
    # a part with a fitted plane on every side is left as it is
    inner = Polytope.box([0.5, 0.2, 0.1], [1.5, 0.8, 0.7])
    assert close_open_sides(inner, bounds, points_box) is inner
    # a slab under the only plane found (a thin plate's two sheets merged into its mid-plane): closed
    # at the points just below it, it is a sliver thinner than the fitting tolerance and is dropped
    flat_box = np.array([[0.0, 0.0, 0.49], [2.0, 1.0, 0.51]])
    slab = Polytope(Polytope.box([0, 0, 0], [1, 1, 0.5]).planes[[5]]).clipped(*(flat_box + [[-0.1], [0.1]]))
    assert close_open_sides(slab.without_redundant(), flat_box + [[-0.1], [0.1]], flat_box, min_width=0.05) is None
    assert close_open_sides(open_part, bounds, points_box, min_width=0.05).volume == pytest.approx(0.42)


def test_big_clouds_are_downsampled_and_the_run_says_so(bracket):
    solid, cloud, result = bracket
    assert result.info["downsample"]["downsampled"] is False and len(result.cloud) == len(cloud)
    stream = io.StringIO()
    small = reconstruct(cloud, Config(max_points=6000), seed=0, progress=Progress(quiet=False, stream=stream))
    info = small.info["downsample"]
    assert info["downsampled"] and info["input_points"] == len(cloud) and info["output_points"] <= 6000
    assert len(small.cloud) == info["output_points"] and "downsample" in small.timings
    assert f"downsampled {len(cloud)} -> {info['output_points']} points" in stream.getvalue()
    assert len(small.polytopes) == 2 and volume_iou(small.meshes(), solid) > 0.95
    with pytest.raises(PolysimError, match="max_points"):
        Config(max_points=10)


def test_the_scope_decides_whole_object_or_per_cluster():
    solid, cloud = scan("t_shape", seed=0, n=8000)
    exact = Config(solver="exact")
    assert Config().object_scope(100) and not Config(scope="cluster").object_scope(3)  # the EA: "object"
    assert exact.object_scope(24) and exact.object_scope(300)  # exact: the object (split into boxes itself)
    assert not Config(solver="exact", scope="auto").object_scope(25)  # "auto": the object up to 24 planes
    assert not Config(solver="exact", scope="cluster").object_scope(3)
    assert Config(scope="object", max_object_planes=0).object_scope(500)
    with pytest.raises(PolysimError, match="scope"):
        Config(scope="everything")
    whole = reconstruct(cloud, exact, seed=0)
    assert "clustering" not in whole.timings and whole.clusters.count == 1
    split = reconstruct(cloud, dataclasses.replace(exact, scope="auto", max_object_planes=0), seed=0)  # clusters
    assert "clustering" in split.timings and split.clusters.method != "object"
    assert {p.cluster for p in split.polytopes} != {-1}
    for result in (whole, split):
        assert len(result.polytopes) == 2 and volume_iou(result.meshes(), solid) > 0.93
