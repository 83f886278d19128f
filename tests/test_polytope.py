"""Convex polytope geometry: H <-> V conversion, mesh, volume, voxels, containment, transforms."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial.transform import Rotation

from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope, to_manifold, union_manifold, union_mesh


def random_polytope(rng: np.random.Generator, k: int = 20) -> Polytope:
    """k random planes at distance 0.5..1.5 from a random centre, redrawn until bounded."""
    while True:
        n = rng.normal(size=(k, 3))
        n /= np.linalg.norm(n, axis=1)[:, None]
        d = rng.uniform(0.5, 1.5, size=k)
        centre = rng.uniform(-3, 3, size=3)
        poly = Polytope(np.hstack([n, (d + n @ centre)[:, None]]))
        if poly.is_bounded:
            return poly


def same_point_sets(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    if len(a) != len(b):
        return False
    dist = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return bool(np.all(dist.min(axis=1) <= tol) and np.all(dist.min(axis=0) <= tol))


def same_plane_sets(a: np.ndarray, b: np.ndarray, tol: float = 1e-7) -> bool:
    return same_point_sets(np.c_[a[:, :3], a[:, 3]], np.c_[b[:, :3], b[:, 3]], tol)


def check_mesh(poly: Polytope) -> trimesh.Trimesh:
    """The mesh is watertight, outward, has exactly the polytope's vertices and planar facets."""
    mesh = poly.mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert same_point_sets(np.asarray(mesh.vertices), poly.vertices, 1e-9 * poly.diagonal)
    # every triangle lies in one of the planes and faces the same way as that plane's normal
    centres = np.asarray(mesh.triangles_center)
    planes = poly.planes
    res = np.abs(planes[None, :, 3] - centres @ planes[:, :3].T)
    best = res.argmin(axis=1)
    assert np.all(res.min(axis=1) <= 1e-9 * poly.diagonal)
    assert np.all(np.einsum("ij,ij->i", mesh.face_normals, planes[best, :3]) > 1 - 1e-9)
    assert np.all(mesh.area_faces > 0)
    return mesh


def test_cube_vertices_mesh_volume_centroid():
    cube = Polytope.box([1, 2, 3], [3, 3, 7])
    assert cube.is_bounded and not cube.is_empty
    corners = np.array(np.meshgrid([1, 3], [2, 3], [3, 7], indexing="ij")).reshape(3, -1).T
    assert same_point_sets(cube.vertices, corners, 1e-12)
    mesh = check_mesh(cube)
    assert len(mesh.faces) == 12  # six quads, two triangles each
    assert cube.volume == pytest.approx(8.0)
    assert np.allclose(cube.centroid, [2, 2.5, 5])
    assert np.allclose(cube.bounds, [[1, 2, 3], [3, 3, 7]])


def test_tetrahedron():
    pts = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0], [0, 0, 4.0]])
    tet = Polytope.from_points(pts)
    assert len(tet.planes) == 4
    assert same_point_sets(tet.vertices, pts, 1e-12)
    assert tet.volume == pytest.approx(2 * 3 * 4 / 6)
    assert np.allclose(tet.centroid, pts.mean(axis=0))
    assert len(check_mesh(tet).faces) == 4


def test_normalises_planes_on_construction():
    poly = Polytope(np.array([[2, 0, 0, 2], [-3, 0, 0, 0], [0, 5, 0, 5], [0, -1, 0, 0], [0, 0, 4, 4], [0, 0, -1, 0.0]]))
    assert np.allclose(np.linalg.norm(poly.normals, axis=1), 1.0)
    assert poly.volume == pytest.approx(1.0)
    with pytest.raises(ValueError):
        poly.planes[0, 0] = 7.0  # read-only


def test_random_20_plane_polytope_mesh_and_volume():
    rng = np.random.default_rng(1)
    poly = random_polytope(rng, 20)
    verts = poly.vertices
    # each vertex satisfies every plane and lies on at least three of them
    slack = poly.planes[None, :, 3] - verts @ poly.normals.T
    assert np.all(slack >= -1e-9)
    assert np.all((np.abs(slack) < 1e-9).sum(axis=1) >= 3)
    check_mesh(poly)
    assert poly.volume == pytest.approx(ConvexHull(verts).volume, rel=1e-10)
    assert poly.volume == pytest.approx(trimesh.convex.convex_hull(verts).volume, rel=1e-10)


def test_cdd_agrees_with_scipy_halfspace_intersection():
    rng = np.random.default_rng(2)
    for _ in range(25):
        poly = random_polytope(rng, int(rng.integers(4, 30)))
        centre = poly.centroid
        hs = HalfspaceIntersection(np.hstack([poly.normals, -poly.offsets[:, None]]), centre)
        ref = np.unique(np.round(hs.intersections, 9), axis=0)
        hull = ConvexHull(ref)
        ref = ref[hull.vertices]  # extreme points only (scipy repeats degenerate vertices)
        assert same_point_sets(poly.vertices, ref, 1e-7 * poly.diagonal)
        assert poly.volume == pytest.approx(hull.volume, rel=1e-9)


def test_round_trip_h_v_h():
    rng = np.random.default_rng(3)
    for _ in range(5):
        poly = random_polytope(rng, 15)
        facets = poly.without_redundant()
        back = Polytope.from_points(poly.vertices)
        assert same_plane_sets(back.planes, facets.planes, 1e-7)
        assert back.volume == pytest.approx(poly.volume, rel=1e-10)


def test_from_points_merges_coplanar_triangles():
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.uniform(0, 1, size=(200, 3)) * [4, 1, 2], Polytope.box([0, 0, 0], [4, 1, 2]).vertices])
    poly = Polytope.from_points(pts)
    assert len(poly.planes) == 6
    assert poly.volume == pytest.approx(8.0)
    with pytest.raises(PolysimError):
        Polytope.from_points(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]))
    with pytest.raises(PolysimError):
        Polytope.from_points(np.zeros((3, 3)))


def test_unbounded_sets_are_reported():
    quadrant = Polytope(np.array([[1, 0, 0, 1], [0, 1, 0, 1.0]]))
    slab = Polytope(np.array([[1, 0, 0, 1], [-1, 0, 0, 1.0]]))
    cone = Polytope(np.array([[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.0]]))
    open_box = Polytope(Polytope.box([0, 0, 0], [1, 1, 1]).planes[:5])  # no top
    for poly in (quadrant, slab, cone, open_box):
        assert not poly.is_bounded
        assert not poly.is_empty
        for attr in ("volume", "vertices", "centroid"):
            with pytest.raises(PolysimError, match="unbounded"):
                getattr(poly, attr)
        with pytest.raises(PolysimError, match="unbounded"):
            poly.mesh()
    assert slab.contains([[0, 100, -50]])[0] and not slab.contains([[2, 0, 0]])[0]
    clipped = open_box.clipped([-1, -1, -1], [2, 2, 3])
    assert clipped.is_bounded and clipped.volume == pytest.approx(3.0)
    assert len(slab.without_redundant().planes) == 2


def test_empty_and_flat_polytopes():
    empty = Polytope(np.array([[1, 0, 0, -1], [-1, 0, 0, -1.0]]))
    flat = Polytope.box([0, 0, 0], [1, 1, 1]).intersection(Polytope(np.array([[1, 0, 0, 0.0]])))
    for poly in (empty, flat):
        assert poly.is_empty and poly.is_bounded
        assert poly.volume == 0.0
        assert poly.voxelize([0, 0, 0], 0.1, (10, 10, 10)).sum() == 0
        with pytest.raises(PolysimError, match="empty"):
            poly.mesh()
        assert Polytope.box([0, 0, 0], [1, 1, 1]).contains_polytope(poly)
    assert len(empty.vertices) == 0


def test_signed_distance_and_contains():
    box = Polytope.box([0, 0, 0], [2, 4, 6])
    pts = np.array([[1, 2, 3], [0.5, 2, 3], [3, 2, 3], [1, 2, 6]])
    assert np.allclose(box.signed_distance(pts), [1, 0.5, -1, 0])
    assert box.contains(pts).tolist() == [True, True, False, True]
    assert box.contains(pts, tol=1.0).tolist() == [True, True, True, True]
    rng = np.random.default_rng(5)
    many = rng.uniform(-1, 7, size=(10000, 3))
    sd = box.signed_distance(many)
    brute = np.min(np.stack([many - 0, [2, 4, 6] - many], axis=2), axis=(1, 2))
    assert np.allclose(sd, brute)
    assert box.signed_distance(np.array([1.0, 1.0, 1.0])).shape == (1,)
    with pytest.raises(PolysimError):
        box.signed_distance(np.zeros((3, 2)))


def test_voxelisation_converges_and_matches_brute_force():
    rng = np.random.default_rng(6)
    poly = random_polytope(rng, 12)
    lo, hi = poly.bounds
    errors = []
    for n in (10, 20, 40, 80):
        spacing = (hi - lo).max() / n
        origin = lo - 2 * spacing
        shape = tuple(int(s) for s in np.ceil((hi - lo) / spacing) + 4)
        mask = poly.voxelize(origin, spacing, shape)
        errors.append(abs(mask.sum() * spacing**3 - poly.volume) / poly.volume)
    assert errors[-1] < 0.01 and errors[-1] < errors[0]
    # a grid larger than the polytope, checked against testing every cell centre
    origin, spacing, shape = lo - 1.0, np.array([0.1, 0.15, 0.2]), (60, 50, 40)
    centres = origin + (np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1) + 0.5) * spacing
    brute = poly.contains(centres.reshape(-1, 3)).reshape(shape)
    assert np.array_equal(poly.voxelize(origin, spacing, shape), brute)
    # a grid that misses the polytope entirely
    assert poly.voxelize(hi + 1.0, 0.1, (5, 5, 5)).sum() == 0
    with pytest.raises(PolysimError):
        poly.voxelize(lo, -1.0, (5, 5, 5))


def test_containment():
    outer = Polytope.box([0, 0, 0], [4, 4, 4])
    inner = Polytope.box([1, 1, 1], [3, 3, 3])
    assert outer.contains_polytope(inner)
    assert not inner.contains_polytope(outer)
    assert outer.contains_polytope(outer)
    shifted = Polytope.box([1.1, 1, 1], [4.1, 3, 3])
    assert not outer.contains_polytope(shifted)
    assert outer.contains_polytope(shifted, tol=0.11)
    half_space = Polytope(np.array([[1, 0, 0, 10.0]]))
    assert half_space.contains_polytope(outer)
    assert not outer.contains_polytope(half_space)
    quadrant = Polytope(np.array([[1, 0, 0, 1], [0, 1, 0, 1.0]]))
    assert half_space.contains_polytope(quadrant)
    assert not Polytope(np.array([[0, 1, 0, 10.0]])).contains_polytope(Polytope(np.array([[1, 0, 0, 1.0]])))


def test_redundancy_removal():
    box = Polytope.box([0, 0, 0], [1, 2, 3])
    extra = np.array(
        [
            [1, 0, 0, 5],  # parallel, outside
            [0, 1, 0, 2],  # duplicate of +y
            [1, 1, 1, 6],  # touches only the corner (1, 2, 3)
            [1, 1, 0, 3],  # touches only the edge x=1, y=2
        ],
        dtype=float,
    )
    poly = Polytope(np.vstack([extra[:2], box.planes, extra[2:]]))
    reduced = poly.without_redundant()
    assert same_plane_sets(reduced.planes, box.planes)
    assert reduced.volume == pytest.approx(poly.volume)
    cut = Polytope(np.vstack([box.planes, [[1, 1, 1, 5.5]]]))  # cuts the corner: a true facet
    assert len(cut.without_redundant().planes) == 7


def test_transformed_rigid_and_similarity():
    rng = np.random.default_rng(7)
    poly = random_polytope(rng, 16)
    rot = Rotation.random(random_state=8).as_matrix()
    for scale in (1.0, 0.001, 250.0):
        mat = np.eye(4)
        mat[:3, :3] = scale * rot
        mat[:3, 3] = [10.0, -3.0, 1e3]
        moved = poly.transformed(mat)
        expect = poly.vertices @ mat[:3, :3].T + mat[:3, 3]
        assert same_point_sets(moved.vertices, expect, 1e-7 * moved.diagonal)
        assert moved.volume == pytest.approx(poly.volume * scale**3, rel=1e-8)
        assert len(moved.mesh().faces) == len(poly.mesh().faces)
        pts = rng.uniform(-4, 4, size=(100, 3))
        assert np.allclose(moved.signed_distance(pts @ mat[:3, :3].T + mat[:3, 3]), scale * poly.signed_distance(pts))
    with pytest.raises(PolysimError):
        poly.transformed(np.zeros((4, 4)))
    with pytest.raises(PolysimError):
        poly.transformed(np.eye(3))


def test_near_degenerate_input_gives_clean_mesh():
    box = Polytope.box([0, 0, 0], [1, 1, 1])
    # a plane cutting a sliver off one corner, nearly through the vertex itself
    sliver = np.array([[1, 1, 1, 3 - 1e-10]]) / [[np.sqrt(3), np.sqrt(3), np.sqrt(3), np.sqrt(3)]]
    # and near-duplicate copies of a face plane
    jitter = box.planes[1] + np.array([[1e-13, -1e-13, 0, 1e-13], [0, 1e-13, 1e-13, -1e-13]])
    for extra in (sliver, jitter):
        poly = Polytope(np.vstack([box.planes, extra]))
        mesh = poly.mesh()
        assert mesh.is_watertight and mesh.volume == pytest.approx(1.0, abs=1e-9)
        verts = np.asarray(mesh.vertices)
        dist = np.linalg.norm(verts[:, None] - verts[None], axis=2) + np.eye(len(verts))
        assert dist.min() > 1e-8  # no near-duplicate vertices


def test_scale_and_translation_invariance():
    rng = np.random.default_rng(9)
    poly = random_polytope(rng, 18)
    ref = len(poly.vertices), len(poly.without_redundant().planes)
    for scale, shift in ((1e-4, 0.0), (1e4, 0.0), (1.0, 1e4), (1e-3, 50.0), (1e-2, 1e5)):
        mat = np.diag([scale, scale, scale, 1.0])
        mat[:3, 3] = shift
        moved = poly.transformed(mat)
        assert (len(moved.vertices), len(moved.without_redundant().planes)) == ref
        assert moved.volume == pytest.approx(poly.volume * scale**3, rel=1e-7)


def test_bad_planes_raise():
    for bad in (np.zeros((0, 4)), np.ones((3, 3)), np.array([[0, 0, 0, 1.0]]), np.array([[np.nan, 0, 0, 1.0]])):
        with pytest.raises(PolysimError):
            Polytope(bad)
    with pytest.raises(PolysimError):
        Polytope.box([0, 0, 0], [1, 0, 1])


def test_union_helpers():
    a = Polytope.box([0, 0, 0], [2, 1, 1])
    b = Polytope.box([1, 0, 0], [3, 1, 2])
    union = union_mesh([a, b])
    assert union.is_watertight and union.volume == pytest.approx(2 + 4 - 1)
    assert union_manifold([a, b]).volume() == pytest.approx(5.0)
    tris = trimesh.creation.box(extents=(1, 2, 3)).triangles.reshape(-1, 3)
    soup = trimesh.Trimesh(tris, np.arange(36).reshape(12, 3), process=False)
    assert to_manifold(soup).volume() == pytest.approx(6.0)  # unwelded triangle soup is welded
    assert to_manifold(Polytope(np.array([[1, 0, 0, -1], [-1, 0, 0, -1.0]]))).is_empty()
    open_mesh = trimesh.Trimesh(soup.vertices, soup.faces[:-1], process=False)
    with pytest.raises(PolysimError, match="closed"):
        to_manifold(open_mesh)
    with pytest.raises(PolysimError, match="unbounded"):
        union_mesh([Polytope(np.array([[1, 0, 0, 1.0]]))])
    with pytest.raises(PolysimError):
        to_manifold("box")


def qhull_volume(planes: np.ndarray, interior: np.ndarray) -> float:
    """Reference volume: Qhull's half-space intersection around a known interior point."""
    hs = np.hstack([planes[:, :3], -planes[:, 3:]])
    return float(ConvexHull(HalfspaceIntersection(hs, interior).intersections).volume)


#: A box of three near-parallel plane pairs from the exact solver on t_shape (30k points, noise
#: 0.003, seed 0 in benchmarks/cases.py): HiGHS gave up on its inscribed-ball LP (status 15).
LP_STATUS_15_BOX = np.array([
    [-0.9329007573915239, -0.06708905445197078, -0.3538293877436718, 1.0719610408612534],
    [0.932914638381046, 0.06714093190809879, 0.35378294582536657, -0.8720026451817472],
    [0.2906635083158516, -0.7203457995476833, -0.6297750820789353, 0.25339210453342653],
    [0.21262824382964657, 0.6903632935314341, -0.6915112095044819, -1.3532532663073762],
    [-0.21247875680396325, -0.6903609215882837, 0.6915595244451614, 1.552995482520424],
    [-0.2904473456321768, 0.7203395902738481, 0.6298819048832309, 0.446364014314523],
])


def test_inscribed_ball_lp_of_near_parallel_pairs():
    poly = Polytope(LP_STATUS_15_BOX)
    assert poly.is_bounded and not poly.is_empty
    centre = poly.vertices.mean(axis=0)
    assert poly.signed_distance(centre)[0] > 0
    assert len(poly.vertices) == 8
    assert poly.volume == pytest.approx(qhull_volume(LP_STATUS_15_BOX, centre), rel=1e-9)
    check_mesh(poly)
    # moved far away and scaled down, the same box is still solved
    moved = poly.transformed(np.diag([1e-3, 1e-3, 1e-3, 1.0]) @ trimesh.transformations.translation_matrix([1e3, 0, 0]))
    assert moved.volume == pytest.approx(poly.volume * 1e-9, rel=1e-6)


#: A stairs step from the EA (benchmarks/bench_reconstruct.py case stairs, seed 0): its opposite
#: planes are antiparallel to ~4e-8, and pycddlib's float arithmetic returned 6 of its 8 corners.
CDD_SIX_CORNER_STEP = np.array([
    [-0.3687900899746298, -0.8747560559766547, -0.3143178519726046, -0.6861581683443051],
    [-0.8819902188696112, 0.2225803893794944, 0.41539285511670526, 0.5742441788821179],
    [0.29363162844103224, -0.430374444954071, 0.8535562687424555, 0.5523625691607879],
    [0.3687897903598079, 0.8747561136204692, 0.3143180430869055, 1.186069618270716],
    [0.8819902112205927, -0.22258042792319518, -0.41539285070470516, -0.2743461241383096],
    [-0.29340660832411514, 0.4304181164814592, -0.8536116255044166, -0.01225543320873685],
])


def triple_vertices(planes: np.ndarray) -> np.ndarray:
    """Reference vertices: every feasible intersection of three planes (fine for a handful)."""
    from itertools import combinations

    n, d = planes[:, :3], planes[:, 3]
    out = []
    for t in combinations(range(len(planes)), 3):
        idx = list(t)
        if abs(np.linalg.det(n[idx])) > 1e-12:
            x = np.linalg.solve(n[idx], d[idx])
            if np.all(n @ x <= d + 1e-12 * np.abs(d).max()):
                out.append(x)
    return np.array(out)


def test_step_of_antiparallel_planes_keeps_all_eight_corners():
    corners = triple_vertices(CDD_SIX_CORNER_STEP)
    assert len(corners) == 8
    true_volume = ConvexHull(corners).volume
    poly = Polytope(CDD_SIX_CORNER_STEP)
    assert same_point_sets(poly.vertices, corners, 1e-9 * poly.diagonal)
    assert poly.volume == pytest.approx(true_volume, rel=1e-9)
    check_mesh(poly)
    hull = Polytope.from_points(corners)  # the route the pipeline's parts take
    assert len(hull.planes) == 6
    assert hull.volume == pytest.approx(true_volume, rel=1e-9)


@pytest.mark.slow
def test_near_degenerate_boxes_match_qhull():
    """Rotated boxes, 1e3:1 aspect at most, far from the origin, normals jittered by 1e-9..1e-3:
    no exception, and the vertices match Qhull's half-space intersection up to the merge tolerance."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        rot = Rotation.random(random_state=rng).as_matrix()
        ext = rng.uniform(0.05, 1.0, 3) * 10 ** rng.uniform(-2, 2)
        ext[rng.integers(3)] *= 10 ** rng.uniform(-3, 0)
        centre = rng.uniform(-1, 1, 3) * 10 ** rng.uniform(-1, 3)
        n = np.vstack([rot.T, -rot.T]) + rng.normal(size=(6, 3)) * 10 ** rng.uniform(-9, -3)
        n /= np.linalg.norm(n, axis=1)[:, None]
        planes = np.hstack([n, (np.r_[ext, ext] / 2 + n @ centre)[:, None]])
        ref = HalfspaceIntersection(np.hstack([n, -planes[:, 3:]]), centre).intersections
        poly = Polytope(planes)
        verts = poly.vertices
        gap = np.linalg.norm(verts[:, None, :] - ref[None, :, :], axis=2)
        assert gap.min(axis=0).max() <= 2e-7 * poly.diagonal and gap.min(axis=1).max() <= 1e-9 * poly.diagonal
        assert poly.volume == pytest.approx(ConvexHull(ref).volume, rel=1e-4)


def test_inradius_of_box_empty_and_unbounded_sets():
    assert Polytope.box([0, 0, 0], [4.0, 2.0, 1.0]).inradius == pytest.approx(0.5)
    half_space = Polytope(np.array([[0.0, 0.0, 1.0, 0.0]]))
    assert half_space.inradius == float("inf")
    empty = Polytope(np.array([[0.0, 0.0, 1.0, -1.0], [0.0, 0.0, -1.0, -1.0],
                               [1, 0, 0, 1], [-1, 0, 0, 1], [0, 1, 0, 1], [0, -1, 0, 1]], dtype=float))
    assert empty.inradius == 0.0
