"""Structuring: G_N of known solids, noise-free planar/crease/corner points, clipping, invariance."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError
from polysim.io import load
from polysim.stages.planes import Planes, extract_planes
from polysim.evaluation.shapes import get_solid, sample_surface
from polysim.stages.structure import CORNER, CREASE, PLANAR, StructureConfig, StructuredCloud, structure

NOISE, OUTLIERS = 0.003, 0.01


def run(name: str, n: int = 20_000, seed: int = 0) -> tuple[PointCloud, Planes, StructuredCloud]:
    truth = sample_surface(get_solid(name), n, NOISE, OUTLIERS, random_state=seed)
    cloud = PointCloud(truth.points, truth.normals, name=name)
    planes = extract_planes(cloud)
    return truth, planes, structure(cloud, planes)


def plane_key(eq: np.ndarray) -> tuple[int, int, float]:
    """(axis, sign, offset rounded to 0.01) of an axis-aligned plane."""
    axis = int(np.argmax(np.abs(eq[:3])))
    assert abs(eq[axis]) > 0.999
    sign = int(np.sign(eq[axis]))
    return axis, sign, round(float(eq[3]) * sign, 2)


def off_plane(s: StructuredCloud, eqs: np.ndarray) -> float:
    """Largest distance of an O_s point to any of its planes."""
    ids = s.plane_ids
    e = eqs[np.maximum(ids, 0)]
    d = np.abs(np.einsum("nj,nkj->nk", s.points, e[..., :3]) - e[..., 3])
    return float(np.where(ids >= 0, d, 0.0).max())


def test_box_graph_is_octahedron_and_points_lie_on_planes() -> None:
    truth, planes, s = run("box")
    assert len(planes) == 6
    adj = s.adjacency
    assert adj.shape == (6, 6) and (adj == adj.T).all() and not adj.diagonal().any()
    assert (adj.sum(axis=1) == 4).all()
    normals = planes.equations[:, :3]
    opposite = normals @ normals.T < -0.99
    assert not (adj & opposite).any()  # the missing edges are the opposite faces
    assert off_plane(s, planes.equations) < 1e-9 * truth.diagonal
    assert set(np.unique(s.kinds)) == {PLANAR, CREASE, CORNER}
    npl = (s.plane_ids >= 0).sum(axis=1)
    assert (npl[s.kinds == PLANAR] == 1).all() and (npl[s.kinds == CREASE] == 2).all()
    assert (npl[s.kinds == CORNER] == 3).all()
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0)


def test_box_corners_and_creases_are_clipped_to_the_edges() -> None:
    truth, planes, s = run("box")
    eps = s.epsilon
    assert 0.003 * truth.diagonal < eps < 0.02 * truth.diagonal
    lo, hi = np.array([0, 0, 0.0]), np.array([0.6, 0.4, 0.25])
    corners = s.points[s.kinds == CORNER]
    true_corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    assert len(corners) == 8
    dist = np.linalg.norm(corners[:, None] - true_corners[None], axis=2)
    assert np.sort(dist.min(axis=1)).max() < 0.005 * truth.diagonal
    assert len(set(dist.argmin(axis=1).tolist())) == 8
    crease = s.points[s.kinds == CREASE]
    ids = s.plane_ids[s.kinds == CREASE, :2]
    pairs = np.unique(ids, axis=0)
    assert len(pairs) == 12
    for a, b in pairs:
        pts = crease[(ids == [a, b]).all(axis=1)]
        t = np.cross(planes.equations[a, :3], planes.equations[b, :3])
        axis = int(np.argmax(np.abs(t)))
        extent = pts[:, axis].max() - pts[:, axis].min()
        length = hi[axis] - lo[axis]
        # sampled every 2ε, clipped to the supported part of the line: the edge, overshooting by
        # at most a bin (2ε) and the noise spill at each end, never running on along the line
        assert length - 6 * eps < extent <= length + 4 * eps
        assert pts[:, axis].min() > lo[axis] - 2 * eps and pts[:, axis].max() < hi[axis] + 2 * eps
        steps = np.diff(np.sort(pts[:, axis]))
        assert np.allclose(steps, 2 * eps, rtol=1e-6)


def test_planar_points_cover_each_face_once() -> None:
    truth, planes, s = run("box")
    cell_area = 2 * s.epsilon**2
    areas = {0: 0.4 * 0.25, 1: 0.6 * 0.25, 2: 0.6 * 0.4}
    for p in range(len(planes)):
        axis = int(np.argmax(np.abs(planes.equations[p, :3])))
        count = np.sum((s.kinds == PLANAR) & (s.plane_ids[:, 0] == p))
        # occupied cells ≈ face area / cell area; noise spills a rim of cells past the edges
        assert 0.9 < count * cell_area / areas[axis] < 1.3
    assert len(s) < len(truth)  # structured, not a copy


def test_l_bracket_graph_by_hand() -> None:
    truth, planes, s = run("l_bracket")
    keys = [plane_key(e) for e in planes.equations]
    assert len(set(keys)) == len(keys) == 8
    # L profile in x-z (base 0.8 x 0.15, upright 0.15 x 0.6), extruded along y over [0, 0.3]:
    # the six profile faces form a cycle, both end caps touch all six
    cycle = [(0, -1, 0.0), (2, -1, 0.0), (0, 1, 0.8), (2, 1, 0.15), (0, 1, 0.15), (2, 1, 0.6)]
    caps = [(1, -1, 0.0), (1, 1, 0.3)]
    expected = set()
    for i in range(6):
        expected.add(frozenset((cycle[i], cycle[(i + 1) % 6])))
        for c in caps:
            expected.add(frozenset((cycle[i], c)))
    found = {frozenset((keys[a], keys[b])) for a, b in zip(*np.nonzero(np.triu(s.adjacency)))}
    assert found == expected
    assert np.sum(s.kinds == CORNER) == 12  # 6 profile vertices x 2 caps
    assert off_plane(s, planes.equations) < 1e-9 * truth.diagonal


def true_adjacency(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(surface planes, their adjacency): two planes are adjacent when faces of the exact union
    mesh lying on them share a mesh edge."""
    solid = get_solid(name)
    mesh = solid.union_mesh()
    eqs = solid.surface_planes
    centres = mesh.triangles_center
    fit = (np.abs(centres @ eqs[:, :3].T - eqs[:, 3]) < 1e-7) & (mesh.face_normals @ eqs[:, :3].T > 1 - 1e-7)
    face_plane = np.where(fit.any(axis=1), fit.argmax(axis=1), -1)
    a, b = face_plane[mesh.face_adjacency[:, 0]], face_plane[mesh.face_adjacency[:, 1]]
    ok = (a >= 0) & (b >= 0) & (a != b)
    adj = np.zeros((len(eqs), len(eqs)), dtype=bool)
    adj[a[ok], b[ok]] = adj[b[ok], a[ok]] = True
    return eqs, adj


@pytest.mark.parametrize("name", ["table", "chair"])
def test_thin_plates_graph_is_the_true_face_adjacency(name: str) -> None:
    # the two faces of a 0.04-0.05 plate are k-NN neighbours at 10k points but share no edge
    truth, planes, s = run(name, 10_000, seed=1)
    eqs, adj = true_adjacency(name)
    assert adj.sum() > 0 and len(planes) == len(eqs)
    match = np.argmin(np.abs(eqs[:, None, :] - planes.equations[None, :, :]).sum(axis=2), axis=1)
    assert len(set(match.tolist())) == len(eqs)
    found = s.adjacency[np.ix_(match, match)]
    assert np.array_equal(found, adj), (np.argwhere(found & ~adj), np.argwhere(adj & ~found))


def test_invariant_to_scale_and_translation() -> None:
    truth, planes, s = run("l_bracket", 10_000, seed=2)
    cloud = PointCloud(truth.points * 1000.0 + [5e3, -2e3, 7e3], truth.normals)
    planes2 = extract_planes(cloud)
    s2 = structure(cloud, planes2)
    assert np.array_equal(planes.labels, planes2.labels)
    assert np.array_equal(s.adjacency, s2.adjacency)
    assert np.isclose(s2.epsilon, 1000.0 * s.epsilon, rtol=1e-9)
    for kind in (CREASE, CORNER):
        a = s.points[s.kinds == kind] * 1000.0 + [5e3, -2e3, 7e3]
        b = s2.points[s2.kinds == kind]
        assert a.shape == b.shape and np.allclose(a, b, rtol=0, atol=1e-6 * cloud.diagonal)
    n1, n2 = np.sum(s.kinds == PLANAR), np.sum(s2.kinds == PLANAR)
    assert abs(n1 - n2) <= 0.002 * n1  # a point exactly on a cell border may round either way


def test_fixed_epsilon_and_min_shared() -> None:
    truth, planes, _ = run("box", 10_000)
    cloud = PointCloud(truth.points, truth.normals)
    s = structure(cloud, planes, StructureConfig(epsilon=0.02))
    assert np.isclose(s.epsilon, 0.02 * cloud.diagonal)
    # an impossible sharing requirement leaves G_N empty, hence no creases or corners
    s = structure(cloud, planes, StructureConfig(min_shared=10**6))
    assert not s.adjacency.any() and set(np.unique(s.kinds)) == {PLANAR}


def test_bad_input() -> None:
    truth, planes, _ = run("box", 5_000)
    with pytest.raises(PolysimError):
        structure(PointCloud(truth.points[:100]), planes)
    with pytest.raises(PolysimError):
        StructureConfig(epsilon=-1.0)


def test_pc93_graph(data_dir) -> None:
    cloud = load(data_dir / "PC93.xyz")
    planes = extract_planes(cloud)
    s = structure(cloud, planes)
    # (axis, signed offset to the nearest 0.5): the faces lie on half-integer coordinates
    keys = [(plane_key(e)[0], round(2 * float(e[3]) * float(np.sign(e[np.argmax(np.abs(e[:3]))]))) / 2)
            for e in planes.equations]
    degree = dict(zip(keys, s.adjacency.sum(axis=1).tolist()))
    # H profile in x-z extruded along y: the two H faces touch all 8 profile planes; an outer side
    # touches top, bottom and both H faces; the inner sides (x = ±12.5, two pieces each) touch the
    # bar ends and the crossbar faces; the bar ends (z = ±49.5) touch all four sides of both bars
    assert degree == {(1, 0): 8, (1, -25): 8, (0, 37.5): 4, (0, -37.5): 4, (0, 12.5): 6, (0, -12.5): 6,
                      (2, 49.5): 6, (2, -49.5): 6, (2, 13.5): 4, (2, -13.5): 4}
    assert off_plane(s, planes.equations) < 1e-9 * cloud.diagonal
