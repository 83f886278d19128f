"""Test solids: union volume, boundary planes, and the surface sampler's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope, union_manifold
from polysim.evaluation.shapes import FRONTIER, SOLIDS, TestSolid, get_solid, random_rigid_transform, sample_surface

ALL = sorted(SOLIDS)
#: every solid of both registries: the judged twelve and the frontier scenes of issue 17
EVERY = ALL + sorted(FRONTIER)
THIN = 0.01 * np.sqrt(1.0 + 0.8**2 + 0.5**2)  # the thin box's wall


def inside_union(solid: TestSolid, pts: np.ndarray, tol: float = 0.0) -> np.ndarray:
    return np.max(np.stack([p.signed_distance(pts) for p in solid.parts], axis=1), axis=1) > tol


@pytest.mark.slow
@pytest.mark.parametrize("name", EVERY)
def test_union_is_closed_and_volume_agrees_with_monte_carlo(name):
    solid = get_solid(name)
    mesh = solid.union_mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(solid.volume, rel=1e-9)
    assert solid.volume <= sum(p.volume for p in solid.parts) + 1e-12
    # independent check: membership in any part, counted on random points of the bbox
    rng = np.random.default_rng(0)
    lo, hi = solid.bounds
    n = 200_000
    frac = inside_union(solid, rng.uniform(lo, hi, size=(n, 3))).mean()
    box = np.prod(hi - lo)
    sigma = np.sqrt(frac * (1 - frac) / n) * box
    assert abs(frac * box - solid.volume) <= 5 * sigma + 1e-12 * box


@pytest.mark.parametrize(
    "name, volume",
    [
        ("l_bracket", 0.8 * 0.3 * 0.15 + 0.15 * 0.3 * 0.45),
        ("stairs", 0.5 * 0.3 * 0.18 * (1 + 2 + 3)),
        ("table", 1.2 * 0.7 * 0.05 + 4 * 0.06 * 0.06 * 0.7),
        ("house", 1.0 * 0.7 * 0.5 + 0.5 * 1.2 * 0.35 * 0.7),
        ("hex_prism", 1.5 * np.sqrt(3) * 0.3**2 * 0.5),
        ("tilted_l_bracket", 0.8 * 0.3 * 0.15 + 0.15 * 0.3 * 0.45),
        ("staircase", 0.1 * 0.5 * 0.06 * sum(range(1, 13))),
        ("shelf_grid", 0.3 * 0.03 * (10 * 1.2 - 25 * 0.03)),
        ("thin_box", 0.4 - (1.0 - 2 * THIN) * (0.8 - 2 * THIN) * (0.5 - THIN)),
        ("slotted_plate", 0.04 * (1.0 * 0.6 - 3 * 0.08 * 0.36)),
    ],
)
def test_union_volume_analytic(name, volume):
    assert get_solid(name).volume == pytest.approx(volume, rel=1e-9)


@pytest.mark.parametrize("name", EVERY)
def test_no_part_is_redundant(name):
    solid = get_solid(name)
    for i in range(solid.part_count):
        others = [p for j, p in enumerate(solid.parts) if j != i]
        assert union_manifold(others).volume() < solid.volume - 1e-6 * solid.volume


@pytest.mark.parametrize("name", EVERY)
def test_surface_planes_carry_the_boundary(name):
    solid = get_solid(name)
    planes = solid.surface_planes
    assert np.allclose(np.linalg.norm(planes[:, :3], axis=1), 1.0)
    mesh = solid.union_mesh()
    diag = solid.diagonal
    c = np.asarray(mesh.triangles_center)
    res = np.abs(planes[None, :, 3] - c @ planes[:, :3].T) <= 1e-7 * diag
    facing = np.asarray(mesh.face_normals) @ planes[:, :3].T > 1 - 1e-6
    on = res & facing
    assert np.all(on.any(axis=1))  # every boundary triangle lies on a surface plane
    area = np.asarray(mesh.area_faces) @ on
    assert np.all(area > 1e-4 * diag**2)  # every surface plane carries boundary area
    # distinct: no two planes share normal and offset
    sep = np.linalg.norm(planes[:, None, :3] - planes[None, :, :3], axis=2) + np.abs(planes[:, None, 3] - planes[None, :, 3]) / diag
    assert np.all(sep + np.eye(len(planes)) > 1e-6)


def test_non_axis_planes_and_rotation_present():
    for name in ("hex_prism", "ramp", "house"):
        n = get_solid(name).surface_planes[:, :3]
        assert np.any(np.max(np.abs(n), axis=1) < 1 - 1e-6)
    tilted = get_solid("tilted_l_bracket").surface_planes[:, :3]
    assert np.all(np.max(np.abs(tilted), axis=1) < 0.99)


def test_sampling_is_deterministic():
    solid = get_solid("chair")
    a = sample_surface(solid, 3000, noise=0.003, outliers=0.05, random_state=11)
    b = sample_surface(solid, 3000, noise=0.003, outliers=0.05, random_state=11)
    c = sample_surface(solid, 3000, noise=0.003, outliers=0.05, random_state=12)
    assert a.points.tobytes() == b.points.tobytes() and a.normals.tobytes() == b.normals.tobytes()
    assert a.plane_labels.tobytes() == b.plane_labels.tobytes()
    assert a.meta["part_labels"].tobytes() == b.meta["part_labels"].tobytes()
    assert a.points.tobytes() != c.points.tobytes()


@pytest.mark.parametrize("name", ["l_bracket", "house", "ramp", "table", "tilted_l_bracket", "stairs"])
def test_noise_free_samples_lie_on_labelled_plane_and_part_with_outward_normals(name):
    solid = get_solid(name)
    cloud = sample_surface(solid, 4000, random_state=1)
    diag = solid.diagonal
    pl = cloud.plane_equations[cloud.plane_labels]
    assert np.all(np.abs(np.einsum("ij,ij->i", cloud.points, pl[:, :3]) - pl[:, 3]) <= 1e-9 * diag)
    assert np.array_equal(cloud.normals, pl[:, :3])
    # on the union's boundary: not inside any part, on the labelled part's boundary
    parts = cloud.meta["part_labels"]
    sd = np.stack([p.signed_distance(cloud.points) for p in solid.parts], axis=1)
    assert np.all(sd <= 1e-9 * diag)
    assert np.all(np.abs(sd[np.arange(len(parts)), parts]) <= 1e-9 * diag)
    # outward: a small step along the normal leaves the solid, a step against it enters it
    step = 1e-4 * diag
    assert not inside_union(solid, cloud.points + step * cloud.normals).any()
    assert inside_union(solid, cloud.points - step * cloud.normals).mean() > 0.99


def test_samples_are_uniform_by_area():
    solid = get_solid("stairs")
    cloud = sample_surface(solid, 20000, random_state=2)
    mesh = solid.union_mesh()
    planes = solid.surface_planes
    on = np.abs(planes[None, :, 3] - mesh.triangles_center @ planes[:, :3].T) <= 1e-7 * solid.diagonal
    on &= mesh.face_normals @ planes[:, :3].T > 0.999
    expect = (mesh.area_faces @ on) / mesh.area
    got = np.bincount(cloud.plane_labels, minlength=len(planes)) / len(cloud)
    assert np.all(np.abs(got - expect) < 5 * np.sqrt(expect * (1 - expect) / len(cloud)))


def test_noise_and_outliers():
    solid = get_solid("u_channel")
    noise, frac, n = 0.004, 0.1, 5000
    cloud = sample_surface(solid, n, noise=noise, outliers=frac, random_state=3)
    assert len(cloud) == n
    out = cloud.plane_labels == -1
    assert out.sum() == round(frac * n)
    assert np.array_equal(out, cloud.meta["part_labels"] == -1)
    assert np.allclose(np.linalg.norm(cloud.normals, axis=1), 1.0)
    lo, hi = solid.bounds
    margin = 0.05 * solid.diagonal
    assert np.all((cloud.points[out] >= lo - margin) & (cloud.points[out] <= hi + margin))
    # surface points: off their plane by Gaussian noise of the stated size
    pl = cloud.plane_equations[cloud.plane_labels[~out]]
    off = np.einsum("ij,ij->i", cloud.points[~out], pl[:, :3]) - pl[:, 3]
    sigma = noise * solid.diagonal
    assert np.std(off) == pytest.approx(sigma, rel=0.05)
    assert np.all(np.abs(off) < 5 * sigma)
    assert cloud.meta["noise"] == noise and cloud.meta["outliers"] == frac


def test_transformed_solids_keep_volume_and_planes():
    for seed, name in enumerate(ALL):
        solid = get_solid(name)
        mat = random_rigid_transform(seed, size=solid.diagonal)
        moved = solid.transformed(mat)
        assert moved.volume == pytest.approx(solid.volume, rel=1e-9)
        assert len(moved.surface_planes) == len(solid.surface_planes)
        assert moved.part_count == solid.part_count
        cloud = sample_surface(moved, 2000, random_state=seed)
        pl = cloud.plane_equations[cloud.plane_labels]
        assert np.all(np.abs(np.einsum("ij,ij->i", cloud.points, pl[:, :3]) - pl[:, 3]) <= 1e-9 * moved.diagonal)


def test_random_rigid_transform():
    a = random_rigid_transform(5, size=2.0)
    assert np.array_equal(a, random_rigid_transform(5, size=2.0))
    assert not np.array_equal(a, random_rigid_transform(6, size=2.0))
    rot = a[:3, :3]
    assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    assert np.all(np.abs(a[:3, 3]) <= 2.0) and np.allclose(a[3], [0, 0, 0, 1])


def test_bad_input():
    with pytest.raises(PolysimError, match="l_bracket"):
        get_solid("nope")
    solid = get_solid("box")
    for kwargs in ({"n_points": 0}, {"n_points": 10, "noise": -1.0}, {"n_points": 10, "outliers": 1.5}):
        with pytest.raises(PolysimError):
            sample_surface(solid, **kwargs)
    with pytest.raises(PolysimError):
        TestSolid("half", (Polytope(np.array([[1, 0, 0, 1.0]])),))
    with pytest.raises(PolysimError):
        TestSolid("none", ())


def test_frontier_is_separate_from_the_judged_solids():
    assert len(SOLIDS) == 12 and not set(SOLIDS) & set(FRONTIER)
    counts = {name: get_solid(name).part_count for name in FRONTIER}
    assert counts == {"staircase": 12, "shelf_grid": 10, "city_block": 25, "thin_box": 5, "slotted_plate": 6,
                      "arch_bridge": 13}
    assert len(get_solid("city_block").surface_planes) >= 100
    thin = get_solid("thin_box")
    walls = thin.parts[0].vertices  # the floor
    assert np.ptp(walls[:, 2]) == pytest.approx(0.01 * thin.diagonal, rel=1e-9)
    with pytest.raises(PolysimError, match="arch_bridge"):
        get_solid("bridge")


def test_arch_bridge_pieces_are_convex_only_above_one_chord():
    bridge = get_solid("arch_bridge")
    # two neighbouring arch pieces together are not convex: their hull holds empty space under the arch
    a, b = bridge.parts[5], bridge.parts[6]
    hull = Polytope.from_points(np.vstack([a.vertices, b.vertices]))
    assert hull.volume > union_manifold([a, b]).volume() * (1 + 1e-6)


def test_arch_bridge_pairs_chords_of_neighbouring_spans_into_one_convex_part():
    bridge = get_solid("arch_bridge")
    # the solid by its profile: deck, piers and the stone between each arch polyline and the deck
    width, deck_lo, deck_hi, pier, span, spring, crown, over = 0.3, 0.5, 0.58, 0.08, 0.4, 0.2, 0.44, 0.1
    u = np.linspace(0.0, 1.0, 5)
    arch = spring + (crown - spring) * np.sin(np.pi * u)
    above_arch = np.sum((deck_lo - (arch[1:] + arch[:-1]) / 2) * np.diff(span * u))
    profile = (2 * over + 4 * pier + 3 * span) * (deck_hi - deck_lo) + 4 * pier * deck_lo + 3 * above_arch
    assert bridge.volume == pytest.approx(profile * width, rel=1e-9)
    # a paired piece spans a pier: over each span it sits on one chord, over the pier its lower edge
    # dips below the springing line into the stone
    lo, hi = bridge.parts[7].bounds
    assert lo[0] < over + pier + span < over + 2 * pier + span < hi[0]
    assert lo[2] < spring
