"""Surface approximation and line-of-sight tests on hand-made point pairs."""

from __future__ import annotations

import numpy as np
import pytest
from polysim.evaluation.structured import structured as solid

from polysim.geometry.frames import plane_basis
from polysim.stages.clustering.visibility import (alpha_triangles, approximate_surface, pair_visibility, past_creases,
                                                  view_points, visibility_matrix)
from polysim.evaluation.shapes import get_solid
from polysim.stages.structure import CREASE, StructuredCloud


def _setup(name: str, transform=None):
    structured, planes, _, _ = solid(name, transform=transform)
    surface = approximate_surface(structured, planes)
    views = view_points(structured, planes, np.arange(len(structured)))
    return structured, planes, surface, views


def _nearest(structured, p, transform=None) -> int:
    """The structured point nearest to p; a crease point when p is on two planes' edge."""
    p = np.asarray(p, float)
    if transform is not None:
        p = transform[:3, :3] @ p + transform[:3, 3]
    dist = np.linalg.norm(structured.points - p, axis=1)
    crease = structured.kinds == CREASE
    if dist[crease].min() < structured.epsilon:
        dist[~crease] = np.inf
    return int(np.argmin(dist))


# L bracket (polysim.evaluation.shapes): base [0,.8]x[0,.3]x[0,.15], upright [0,.15]x[0,.3]x[0,.6]; the notch
# is x > .15, z > .15.
L_PAIRS = {
    "across the notch (upright's inner wall vs base's top)": ((0.15, 0.15, 0.4), (0.5, 0.15, 0.15), False),
    "same face": ((0.3, 0.15, 0.0), (0.6, 0.1, 0.0), True),
    "through a wall (upright's top vs base's end)": ((0.075, 0.15, 0.6), (0.8, 0.15, 0.075), False),
    "opposite faces of the base": ((0.5, 0.15, 0.0), (0.5, 0.15, 0.15), True),
    "base's bottom vs upright's top, through the inside": ((0.075, 0.15, 0.0), (0.075, 0.15, 0.6), True),
    "concave crease vs base's top": ((0.15, 0.15, 0.15), (0.5, 0.15, 0.15), True),
    "concave crease vs upright's top": ((0.15, 0.15, 0.15), (0.075, 0.15, 0.6), True),
    "side faces, segment through the notch": ((0.5, 0.0, 0.075), (0.075, 0.3, 0.4), False),
}


def _rigid():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    t = np.eye(4)
    t[:3, :3] = q * np.sign(np.linalg.det(q))
    t[:3, 3] = (250.0, -40.0, 7.0)
    return t


@pytest.mark.parametrize("transform", [None, _rigid()], ids=["axis-aligned", "moved"])
def test_hand_made_pairs_on_l_bracket(transform):
    structured, _, surface, views = _setup("l_bracket", transform)
    crease = _nearest(structured, (0.15, 0.15, 0.15), transform)
    assert (structured.plane_ids[crease] >= 0).sum() == 2  # the concave crease is a crease point
    for label, (p, q, expected) in L_PAIRS.items():
        i, j = _nearest(structured, p, transform), _nearest(structured, q, transform)
        got = pair_visibility(surface, views, np.array([i, j]), np.array([j, i]))
        assert list(got) == [expected, expected], label


def test_box_sees_itself_everywhere():
    structured, planes, surface, _ = _setup("box")
    rng = np.random.default_rng(0)
    sub = rng.choice(len(structured), 300, replace=False)
    vis = visibility_matrix(surface, view_points(structured, planes, sub))
    assert vis.all()  # convex: every pair, including opposite faces and edges, is visible


def test_disjoint_boxes_on_shared_planes_do_not_see_each_other():
    structured, planes, surface, views = _setup("two_boxes")
    box = structured.points[:, 0] < 0.5
    # both boxes' bottoms lie on one plane z = 0: same plane, still no line of sight
    i = _nearest(structured, (0.2, 0.15, 0.0))
    j = _nearest(structured, (0.675, 0.15, 0.0))
    assert set(structured.plane_ids[i]) & set(structured.plane_ids[j]) - {-1}
    assert not pair_visibility(surface, views, np.array([i]), np.array([j]))[0]
    rng = np.random.default_rng(1)
    sub = np.sort(rng.choice(len(structured), 400, replace=False))
    vis = visibility_matrix(surface, view_points(structured, planes, sub))
    same = box[sub][:, None] == box[sub][None, :]
    assert vis[same].all() and not vis[~same].any()


def test_u_channel_coplanar_wall_tops_do_not_see_each_other():
    structured, _, surface, views = _setup("u_channel")
    i = _nearest(structured, (0.04, 0.6, 0.35))
    j = _nearest(structured, (0.46, 0.6, 0.35))
    assert set(structured.plane_ids[i]) & set(structured.plane_ids[j]) - {-1}
    assert not pair_visibility(surface, views, np.array([i]), np.array([j]))[0]


def test_matrix_agrees_with_pairwise_test():
    structured, planes, surface, _ = _setup("t_shape")
    rng = np.random.default_rng(2)
    sub = np.sort(rng.choice(len(structured), 250, replace=False))
    views = view_points(structured, planes, sub)
    vis = visibility_matrix(surface, views)
    iu, ju = np.triu_indices(len(sub), 1)
    assert np.array_equal(vis[iu, ju], pair_visibility(surface, views, iu, ju))
    assert np.array_equal(vis, vis.T) and vis.diagonal().all()
    assert 0.2 < vis.mean() < 0.95  # a T is neither convex nor split apart


@pytest.mark.parametrize("name", ["l_bracket", "hex_prism", "house"])
def test_surface_area_matches_the_solid(name):
    structured, planes, surface, _ = _setup(name)
    truth = get_solid(name).union_mesh().area
    cell = np.sqrt(2.0) * structured.epsilon
    # the alpha shape may fill a reflex corner of a face with a few grid triangles, no more
    assert abs(surface.mesh.area - truth) < 2 * cell**2 * len(planes)
    assert set(np.unique(surface.face_planes)) == set(range(len(planes)))


def test_alpha_shape_keeps_holes_and_drops_long_triangles():
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0), indexing="ij"), -1).reshape(-1, 2)
    hole = (np.abs(g[:, 0] - 4.5) < 2) & (np.abs(g[:, 1] - 4.5) < 2)  # 4x4 missing cells
    tri = alpha_triangles(g[~hole], radius=1.5)
    xy = g[~hole][tri]
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    # the 9x9 square minus the 5x5 gap, whose four corners keep one small grid triangle each
    assert area == pytest.approx(81 - 25 + 4 * 0.5)
    assert len(alpha_triangles(g[:5], radius=10.0)) == 0  # collinear points: no triangles


def test_plane_basis_is_orthonormal():
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    f = plane_basis(n)
    assert np.allclose(f @ f.T, np.eye(2)) and np.allclose(f @ n, 0)


def _with_overshoot(structured: StructuredCloud, planes: np.ndarray, top: int, shift: float):
    """The cloud with the side faces' planar points next to plane ``top`` pushed past it."""
    n_top, d_top = planes[top, :3], planes[top, 3]
    pts = structured.points.copy()
    planar = (structured.plane_ids[:, 1] < 0) & (structured.plane_ids[:, 0] != top)
    gap = d_top - pts @ n_top
    edge = planar & (gap < np.sqrt(2) * structured.epsilon)
    pts[edge] += (gap[edge] + shift)[:, None] * n_top  # still on their own (perpendicular) planes
    moved = StructuredCloud(pts, structured.normals, structured.plane_ids, structured.kinds,
                            structured.adjacency, structured.epsilon)
    return moved, edge


def test_points_past_an_edge_still_see_the_inside():
    structured, planes, _, _ = solid("box")
    top = int(np.argmax(planes[:, 2]))
    moved, edge = _with_overshoot(structured, planes, top, 0.5 * structured.epsilon)
    assert edge.sum() > 50
    surface = approximate_surface(moved, planes)
    rng = np.random.default_rng(4)
    bottom = np.flatnonzero(moved.plane_ids[:, 0] == int(np.argmin(planes[:, 2])))
    i = np.repeat(rng.choice(np.flatnonzero(edge), 40, replace=False), 20)
    j = rng.choice(bottom, len(i))
    views = view_points(moved, planes, np.arange(len(moved)))
    assert pair_visibility(surface, views, i, j).all()  # a box is convex
    # without the trim (no overshoot allowed) the top face blocks many of them
    strict = view_points(moved, planes, np.arange(len(moved)), margin=0.0)
    assert pair_visibility(surface, strict, i, j).mean() < 0.9


def test_flaps_past_a_concave_crease_are_left_out():
    structured, planes, _, _ = solid("l_bracket")
    wall = int(np.flatnonzero(np.isclose(planes[:, 0], 1) & np.isclose(planes[:, 3], 0.15))[0])
    base_top = int(np.flatnonzero(np.isclose(planes[:, 2], 1) & np.isclose(planes[:, 3], 0.15))[0])
    assert not past_creases(structured, planes).any()
    # a row of the upright's inner wall reaching half a cell down into the base
    cell = np.sqrt(2) * structured.epsilon
    row = (structured.plane_ids[:, 0] == wall) & (structured.plane_ids[:, 1] < 0)
    row &= np.abs(structured.points[:, 2] - structured.points[row, 2].min()) < 1e-9
    flap = structured.points[row] - np.array([0, 0, 0.5 * cell + (structured.points[row, 2].min() - 0.15)])
    grown = StructuredCloud(np.vstack([structured.points, flap]),
                            np.vstack([structured.normals, structured.normals[row]]),
                            np.vstack([structured.plane_ids, structured.plane_ids[row]]),
                            np.r_[structured.kinds, structured.kinds[row]], structured.adjacency,
                            structured.epsilon)
    found = past_creases(grown, planes)
    # all but the row's ends, where the nearest crease sample may be farther than ε along y
    inner_row = np.abs(flap[:, 1] - 0.15) < 0.15 - 2 * structured.epsilon
    assert found[len(structured):][inner_row].all() and not found[:len(structured)].any()
    # inside the base, under the flap: the base's end face sees the base's far side again
    surface = approximate_surface(grown, planes)
    views = view_points(grown, planes, np.arange(len(grown)))
    i = _nearest(grown, (0.0, 0.15, 0.14))
    j = _nearest(grown, (0.4, 0.15, 0.0))
    assert base_top != wall and pair_visibility(surface, views, np.array([i]), np.array([j]))[0]
