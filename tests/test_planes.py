"""Plane extraction: test solids with noise and outliers, real scans, invariance, bad input."""

from __future__ import annotations

import re

import numpy as np
import pytest

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError
from polysim.io import load
from polysim.evaluation.planes import match_planes
from polysim.stages.planes import PlaneConfig, Planes, extract_planes, fit_plane
from polysim.stages.planes.extract import sign_disagreement
from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface

NOISE, OUTLIERS = 0.003, 0.01


def bare(cloud: PointCloud) -> PointCloud:
    """The cloud without its true labels (sample_surface stores them in plane_labels)."""
    return PointCloud(cloud.points, cloud.normals, name=cloud.name)


def check_against_truth(cloud: PointCloud, planes: Planes) -> tuple[float, float, float]:
    truth = cloud.plane_labels
    k = len(cloud.plane_equations)
    cen = np.stack([cloud.points[truth == i].mean(axis=0) for i in range(k)])
    best, ang, off = match_planes(cloud.plane_equations, cen, planes.equations, cloud.diagonal)
    assert len(planes) == k, f"{cloud.name}: {len(planes)} planes for {k} true ones"
    assert len(set(best.tolist())) == k, f"{cloud.name}: two true planes matched to one found plane"
    inl = truth >= 0
    assigned = float(np.mean(best[truth[inl]] == planes.labels[inl]))
    return float(ang.max()), float(off.max()), assigned


SOLVED = ["box", "l_bracket", "t_shape", "u_channel", "stairs", "two_boxes", "hex_prism", "ramp",
          "tilted_l_bracket"]


@pytest.mark.slow
@pytest.mark.parametrize("name", SOLVED)
def test_solids_with_noise_and_outliers(name: str) -> None:
    cloud = sample_surface(get_solid(name), 20_000, NOISE, OUTLIERS, random_state=1)
    planes = extract_planes(bare(cloud))
    ang, off, assigned = check_against_truth(cloud, planes)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (name, ang, off, assigned)
    # orientation: every plane's normal agrees with the true outward normal
    assert planes.labels.dtype == np.int64 and planes.labels.shape == (len(cloud),)
    assert np.allclose(np.linalg.norm(planes.equations[:, :3], axis=1), 1.0)


@pytest.mark.parametrize("name", ["table", "chair", "house"])
def test_thin_parts(name: str) -> None:
    # plates 0.05 thick, legs 0.06 wide, eaves thinning to an edge: a few noise widths (σ = 0.3 % D)
    # between opposite faces, k-NN neighbourhoods that span two or four faces
    cloud = sample_surface(get_solid(name), 10_000, NOISE, OUTLIERS, random_state=1)
    planes = extract_planes(bare(cloud))
    ang, off, assigned = check_against_truth(cloud, planes)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (name, ang, off, assigned)
    # no plane takes points of the far side of a plate or of the perpendicular face at a crease
    inl = (cloud.plane_labels >= 0) & (planes.labels >= 0)
    cos = np.einsum("ij,ij->i", cloud.normals[inl], planes.equations[planes.labels[inl], :3])
    assert cos.min() > np.cos(np.radians(PlaneConfig().side_angle))


def test_thin_parts_after_rigid_motion() -> None:
    # rotated, the table top's 0.05-tall edge strips are no longer axis-aligned: their position fit
    # is loose about the long axis and must not overrule their (exact) normals
    solid = get_solid("table")
    moved = solid.transformed(random_rigid_transform(0, size=solid.diagonal))
    cloud = sample_surface(moved, 30_000, NOISE, OUTLIERS, random_state=0)
    planes = extract_planes(bare(cloud))
    ang, off, assigned = check_against_truth(cloud, planes)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (ang, off, assigned)


def test_table_feet_are_one_plane_of_four_pieces() -> None:
    # each foot is a 0.06 x 0.06 square, about 12 points at 10k: too few for a plane, but the four
    # coplanar pieces together are the floor plane z = 0
    cloud = sample_surface(get_solid("table"), 10_000, NOISE, OUTLIERS, random_state=2)
    planes = extract_planes(bare(cloud))
    floor = np.flatnonzero((planes.equations[:, 2] < -0.999) & (np.abs(planes.equations[:, 3]) < 0.002))
    assert len(floor) == 1
    feet = cloud.points[planes.labels == floor[0]]
    corner = (feet[:, 0] > 0.6).astype(int) * 2 + (feet[:, 1] > 0.35).astype(int)
    assert (np.bincount(corner, minlength=4) >= 5).all()


def test_biased_normals_give_way_to_positions() -> None:
    # one face's normals all lean 8° (as estimated normals do on a small face near its neighbours):
    # the plane follows the positions, not the normals
    cloud = sample_surface(get_solid("box"), 20_000, NOISE, OUTLIERS, random_state=4)
    normals = cloud.normals.copy()
    face = cloud.plane_labels == 0
    a = np.radians(8.0)
    n0 = cloud.plane_equations[0, :3]
    axis = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis /= np.linalg.norm(axis)
    normals[face] = n0 * np.cos(a) + np.cross(axis, n0) * np.sin(a)
    planes = extract_planes(PointCloud(cloud.points, normals, name="box"))
    ang, off, assigned = check_against_truth(cloud, planes)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (ang, off, assigned)


@pytest.mark.parametrize("twin", [0.0, 1e-9])
def test_every_point_doubled(twin: float) -> None:
    # each point's nearest neighbour is its twin: the spacing (and the area test built on it) must
    # come from the neighbourhood, not from the nearest distance
    cloud = sample_surface(get_solid("l_bracket"), 10_000, NOISE, OUTLIERS, random_state=6)
    doubled = PointCloud(np.vstack([cloud.points, cloud.points + twin]), np.vstack([cloud.normals] * 2))
    planes = extract_planes(doubled)
    both = PointCloud(doubled.points, doubled.normals, np.r_[cloud.plane_labels, cloud.plane_labels],
                      cloud.plane_equations, "doubled")
    ang, off, assigned = check_against_truth(both, planes)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (ang, off, assigned)


def test_untrusted_orientation_uses_normal_lines() -> None:
    # half the normals flipped at random: with trust_orientation=False only their lines count,
    # so the faces are still found (their orientation then follows the majority, a coin toss here)
    cloud = sample_surface(get_solid("l_bracket"), 15_000, NOISE, OUTLIERS, random_state=7)
    flips = np.where(np.random.default_rng(0).random(len(cloud)) < 0.5, -1.0, 1.0)
    flipped = PointCloud(cloud.points, cloud.normals * flips[:, None], name="flipped")
    planes = extract_planes(flipped, PlaneConfig(trust_orientation=False))
    assert len(planes) == len(cloud.plane_equations)
    # orient each plane by the true normals of its support before comparing
    sel = planes.labels >= 0
    agree = np.bincount(planes.labels[sel], np.einsum("ij,ij->i", cloud.normals[sel],
                                                       planes.equations[planes.labels[sel], :3]))
    oriented = Planes(planes.equations * np.where(agree < 0, -1.0, 1.0)[:, None], planes.labels)
    ang, off, assigned = check_against_truth(cloud, oriented)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95, (ang, off, assigned)


def test_outliers_mostly_unassigned() -> None:
    cloud = sample_surface(get_solid("box"), 20_000, NOISE, 0.05, random_state=2)
    planes = extract_planes(bare(cloud))
    out = cloud.plane_labels < 0
    # an outlier can only join a plane when it falls within ε of that plane's support
    assert np.mean(planes.labels[out] >= 0) < 0.2


def test_invariant_to_scale_and_rigid_motion() -> None:
    cloud = bare(sample_surface(get_solid("l_bracket"), 15_000, NOISE, OUTLIERS, random_state=3))
    planes = extract_planes(cloud)
    t = random_rigid_transform(4)
    t[:3, :3] *= 1000.0
    t[:3, 3] *= 1000.0
    moved = PointCloud(cloud.points @ t[:3, :3].T + t[:3, 3], cloud.normals @ t[:3, :3].T / 1000.0)
    planes2 = extract_planes(moved)
    assert np.array_equal(planes.labels, planes2.labels)
    n2 = planes.equations[:, :3] @ t[:3, :3].T / 1000.0
    assert np.allclose(planes2.equations[:, :3], n2, atol=1e-9)
    d2 = planes.equations[:, 3] * 1000.0 + n2 @ t[:3, 3]
    assert np.allclose(planes2.equations[:, 3], d2, rtol=0, atol=1e-9 * 1000.0 * cloud.diagonal)


def test_deterministic() -> None:
    cloud = bare(sample_surface(get_solid("stairs"), 60_000, NOISE, OUTLIERS, random_state=5))
    config = PlaneConfig(max_detect_points=20_000)  # exercises the subsampled path
    a = extract_planes(cloud, config, random_state=7)
    b = extract_planes(cloud, config, random_state=7)
    assert np.array_equal(a.labels, b.labels) and a.equations.tobytes() == b.equations.tobytes()
    ang, off, assigned = check_against_truth(
        sample_surface(get_solid("stairs"), 60_000, NOISE, OUTLIERS, random_state=5), a)
    assert ang < 1.0 and off < 0.001 and assigned >= 0.95


def test_bad_input() -> None:
    with pytest.raises(PolysimError):
        extract_planes(PointCloud(np.zeros((50, 3)), np.tile([0, 0, 1.0], (50, 1))))
    with pytest.raises(PolysimError):
        extract_planes(PointCloud(np.ones((5, 3))))
    with pytest.raises(PolysimError):
        PlaneConfig(epsilon=0.0)


# ----------------------------------------------------------------------------- real data


def plane_from_implicit(line: str) -> np.ndarray:
    """``PrimitiveN :=[Plane, [a b c d]];`` (a·x + b·y + c·z + d = 0) as a unit ``n·x = d`` row."""
    a, b, c, d = (float(v) for v in re.search(r"Plane,\s*\[([^\]]*)\]", line).group(1).split())
    n = np.array([a, b, c])
    return np.r_[n, -d] / np.linalg.norm(n)


def test_pc93_all_fourteen_planes(data_dir) -> None:
    cloud = load(data_dir / "PC93.xyz")
    planes = extract_planes(cloud)
    truth = np.array([plane_from_implicit(l) for l in (data_dir / "PC93_implicit.txt").read_text().splitlines()
                      if "Plane" in l])
    assert len(truth) == 14
    # the 14 primitives are 10 distinct planes (coplanar splits and duplicates), up to orientation
    diag = cloud.diagonal
    for eq in truth:
        dot = planes.equations[:, :3] @ eq[:3]
        same = (np.abs(dot) > np.cos(np.radians(1.0))) & (
            np.abs(planes.equations[:, 3] - np.sign(dot) * eq[3]) < 0.001 * diag)
        assert same.sum() == 1, eq
    assert len(planes) == 10
    assert np.mean(planes.labels >= 0) > 0.99


def test_pc93_planes_face_outward(data_dir) -> None:
    cloud = load(data_dir / "PC93.xyz")
    planes = extract_planes(cloud)
    centre = (cloud.points.max(0) + cloud.points.min(0)) / 2
    # the H is symmetric about its centre: the extreme faces of every axis point away from it
    for eq in planes.equations:
        support = cloud.points[planes.labels == np.flatnonzero((planes.equations == eq).all(1))[0]]
        axis = int(np.argmax(np.abs(eq[:3])))
        if np.isclose(np.abs(support[:, axis] - centre[axis]).mean(),
                      np.abs(cloud.points[:, axis] - centre[axis]).max(), rtol=1e-3):
            assert np.sign(eq[axis]) == np.sign(support[:, axis].mean() - centre[axis])


def test_vg_planes_match_file_segments(data_dir) -> None:
    cloud = load(data_dir / "test_points.vg")
    detected = extract_planes(cloud, PlaneConfig(use_file_groups=False))
    groups = extract_planes(cloud)  # the file's 21 segments, refitted and coplanar splits merged
    assert len(np.unique(cloud.plane_labels[cloud.plane_labels >= 0])) == 21
    assert len(groups) == 19
    cen = np.stack([cloud.points[groups.labels == g].mean(axis=0) for g in range(len(groups))])
    best, ang, off = match_planes(groups.equations, cen, detected.equations, cloud.diagonal)
    # every file plane is found within 1° and 0.1 % of the diagonal, and no extra plane: file
    # groups 0.2-0.3° apart with the same offset (one face split in two) share one detected plane
    assert ((ang < 1.0) & (off < 0.001)).all(), (ang, off)
    assert len(detected) == len(set(best.tolist())) >= 17
    agree = np.mean(best[groups.labels[groups.labels >= 0]] == detected.labels[groups.labels >= 0])
    assert agree > 0.95


def test_file_groups_are_used_and_refitted(data_dir) -> None:
    cloud = load(data_dir / "toy_data.bvg")
    planes = extract_planes(cloud)
    assert len(planes) == len(np.unique(cloud.plane_labels[cloud.plane_labels >= 0])) == 14
    for p in range(len(planes)):
        sel = planes.labels == p
        n, d = fit_plane(cloud.points[sel])
        assert abs(abs(n @ planes.equations[p, :3]) - 1) < 1e-9
        assert np.mean(cloud.normals[sel] @ planes.equations[p, :3]) > 0
    detected = extract_planes(cloud, PlaneConfig(use_file_groups=False))
    cen = np.stack([cloud.points[planes.labels == g].mean(axis=0) for g in range(14)])
    best, ang, off = match_planes(planes.equations, cen, detected.equations, cloud.diagonal)
    # a noisy scan (0.3 % of the diagonal): most big file planes are found again; two walls 6° apart
    # are fused into one plane by detection, and small noisy segments may merge or drop
    big = np.bincount(planes.labels[planes.labels >= 0]) >= 300
    found = (ang < 1.0) & (off < 0.002)
    assert found[big].sum() >= big.sum() - 1 and found.sum() >= 9, (ang, off)


def test_two_intersecting_boxes_without_normals(data_dir) -> None:
    cloud = load(data_dir / "two_intersecting_boxes.ply")
    planes = extract_planes(cloud)
    # two overlapping 50-cubes: x in {-30, 20 | 0, 50}, y in {-40, 10 | -30, 20}, z in {0, 40 | 20, 60}
    expected = {(0, -30.0), (0, 20.0), (0, 0.0), (0, 50.0), (1, -40.0), (1, 10.0), (1, -30.0), (1, 20.0),
                (2, 0.0), (2, 40.0), (2, 20.0), (2, 60.0)}
    found = set()
    for eq in planes.equations:
        axis = int(np.argmax(np.abs(eq[:3])))
        assert abs(eq[axis]) > np.cos(np.radians(0.5))
        found.add((axis, round(float(eq[3] / eq[axis]), 1)))
    assert found == expected
    assert np.mean(planes.labels >= 0) > 0.99


def test_cube_pwn_planar_faces_and_curved_hole(data_dir) -> None:
    cloud = load(data_dir / "cube.pwn")  # unoriented normals: the loader orients them
    planes = extract_planes(cloud)
    axis_aligned = np.abs(planes.equations[:, :3]).max(axis=1) > np.cos(np.radians(1.0))
    assert axis_aligned.all(), planes.equations[~axis_aligned]
    # the file's points lie exactly on axis planes, except on the curved hole
    raw = np.loadtxt(data_dir / "cube.pwn")[:, :3]
    on_plane = np.zeros(len(raw), dtype=bool)
    for axis in range(3):
        values, counts = np.unique(np.round(raw[:, axis], 4), return_counts=True)
        for v in values[counts > 40]:
            on_plane |= np.abs(raw[:, axis] - v) < 1e-4
    assert 3000 < (~on_plane).sum() < 6000
    # the curved points stay unassigned (only a rim within ε of the faces joins them) instead of
    # being cut into many thin planes; the flat ones are assigned
    assert np.mean(planes.labels[~on_plane] >= 0) < 0.25
    assert np.mean(planes.labels[on_plane] >= 0) > 0.95
    # the big faces: +-x at 0.5, +-y and +-z at 0.3718 (bbox), all found
    for axis, value in [(0, 0.5), (1, 0.3718), (2, 0.3718)]:
        for sign in (1, -1):
            hit = (np.abs(planes.equations[:, axis] - sign) < 1e-3) & (np.abs(planes.equations[:, 3] - value) < 1e-3)
            assert hit.sum() == 1, (axis, value, sign)


def test_sign_disagreement_tells_consistent_from_flipped_normals():
    """Estimated normals are trusted by the side tests only when neighbours on one face agree in sign."""
    cloud = sample_surface(get_solid("l_bracket"), 8000, noise=0.003, random_state=4)
    assert sign_disagreement(cloud.points, cloud.normals, 12) < 0.01
    flips = np.random.default_rng(0).choice([-1.0, 1.0], size=len(cloud))
    assert sign_disagreement(cloud.points, cloud.normals * flips[:, None], 12) > 0.3
