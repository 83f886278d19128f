"""Normal estimation and outward orientation on solids whose true outward normals are known."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.errors import PolysimError
from polysim.io.normals import (NormalConfig, estimate_normals, mean_spacing, noise_scaled_k, orient_normals,
                                orientation_signs)
from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface

CLOSED_SOLIDS = ["box", "l_bracket", "u_channel", "t_shape", "stairs", "two_boxes", "hex_prism", "tilted_l_bracket", "chair"]


def outward_fraction(normals: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean(np.einsum("ij,ij->i", normals, truth) > 0))


@pytest.mark.parametrize("name", CLOSED_SOLIDS)
def test_estimated_normals_point_outward_on_closed_solids(name):
    cloud = sample_surface(get_solid(name), 15000, random_state=1)
    estimated = estimate_normals(cloud.points)
    oriented = orient_normals(cloud.points, estimated)
    assert outward_fraction(oriented, cloud.normals) >= 0.99


def test_house_eaves_are_the_known_weak_spot():
    """The roof overhang is an acute wedge (30°) whose PCA normals blend both sides: ~1% miss there."""
    cloud = sample_surface(get_solid("house"), 15000, random_state=1)
    oriented = orient_normals(cloud.points, estimate_normals(cloud.points))
    wrong = np.einsum("ij,ij->i", oriented, cloud.normals) <= 0
    assert wrong.mean() <= 0.02
    eaves = (cloud.points[:, 2] > 0.45) & (cloud.points[:, 2] < 0.6)
    assert wrong[~eaves].mean() <= 0.002


def test_orientation_survives_noise():
    cloud = sample_surface(get_solid("l_bracket"), 15000, noise=0.002, random_state=2)
    oriented = orient_normals(cloud.points, estimate_normals(cloud.points))
    assert outward_fraction(oriented, cloud.normals) >= 0.99


def test_random_sign_flips_are_undone_and_lines_kept():
    cloud = sample_surface(get_solid("u_channel"), 12000, random_state=3)
    flips = np.random.default_rng(0).choice([-1.0, 1.0], size=len(cloud))
    oriented = orient_normals(cloud.points, cloud.normals * flips[:, None])
    assert outward_fraction(oriented, cloud.normals) >= 0.995
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", oriented, cloud.normals)), 1.0, atol=1e-12)


def test_orientation_is_invariant_to_rigid_motion_scale_and_offset():
    cloud = sample_surface(get_solid("l_bracket"), 10000, random_state=4)
    estimated = estimate_normals(cloud.points)
    base, _ = orientation_signs(cloud.points, estimated, NormalConfig())
    transform = random_rigid_transform(5, size=1.0)
    rot = transform[:3, :3]
    for scale, offset in [(1e-3, 0.0), (1e3, 0.0), (1.0, 1e6)]:
        moved = scale * cloud.points @ rot.T + offset
        signs, _ = orientation_signs(moved, estimated @ rot.T, NormalConfig())
        assert np.mean(signs == base) >= 0.995, (scale, offset)


def test_pca_normals_of_a_plane_and_a_sphere():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.random((2000, 2)), np.zeros(2000)])
    np.testing.assert_allclose(np.abs(estimate_normals(plane)[:, 2]), 1.0, atol=1e-9)
    sphere = rng.normal(size=(5000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    normals = estimate_normals(sphere)
    assert np.min(np.abs(np.einsum("ij,ij->i", normals, sphere))) > 0.99
    oriented = orient_normals(sphere, normals)
    assert outward_fraction(oriented, sphere) == 1.0


def test_chunking_does_not_change_the_result():
    cloud = sample_surface(get_solid("box"), 3000, random_state=6)
    np.testing.assert_array_equal(estimate_normals(cloud.points, chunk=257), estimate_normals(cloud.points))


def test_mean_spacing_scales_and_ignores_duplicates():
    cloud = sample_surface(get_solid("box"), 4000, random_state=7)
    s = mean_spacing(cloud.points)
    assert mean_spacing(cloud.points * 10.0) == pytest.approx(10.0 * s, rel=1e-9)
    assert mean_spacing(np.vstack([cloud.points, cloud.points])) == pytest.approx(s, rel=1e-9)


def test_bad_arrays_raise_polysim_error():
    with pytest.raises(PolysimError, match="at least 4 points"):
        estimate_normals(np.zeros((3, 3)))
    with pytest.raises(PolysimError, match=r"\(n, 3\)"):
        estimate_normals(np.zeros((10, 2)))
    with pytest.raises(PolysimError, match="does not match"):
        orient_normals(np.random.default_rng(0).random((10, 3)), np.ones((9, 3)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["table", "chair"])
def test_big_clouds_are_oriented_on_a_subsample_and_keep_their_sheets(monkeypatch, name):
    """Above MAX_ORIENT_POINTS the signs come from a strided subsample; each point follows the
    sample on its own sheet (thin table top and chair panels: the other sheet is as near), so the
    whole cloud is oriented as well as the subsample is (at 1M points, 200k samples: 99.90-99.95%
    outward on the table, chair and L-bracket against 99.83-99.91% solving all points, 3x faster)."""
    import polysim.io.normals as normals_module

    cloud = sample_surface(get_solid(name), 120_000, noise=0.003, outliers=0.01, random_state=0)
    flip = np.where(np.random.default_rng(1).random(len(cloud)) < 0.5, -1.0, 1.0)
    raw = cloud.normals * flip[:, None]
    on = cloud.meta["part_labels"] >= 0
    stride = 4
    alone, _ = orientation_signs(cloud.points[::stride], raw[::stride], NormalConfig())
    monkeypatch.setattr(normals_module, "MAX_ORIENT_POINTS", len(cloud) // stride)
    spread, confident = orientation_signs(cloud.points, raw, NormalConfig())
    assert spread.shape == confident.shape == (len(cloud),)
    assert np.array_equal(spread[::stride], alone)  # a sample keeps its own sign
    outward_alone = np.mean((alone * flip[::stride] > 0)[on[::stride]])
    outward_spread = np.mean((spread * flip > 0)[on])
    assert outward_alone >= 0.98 and outward_spread >= outward_alone - 0.003
    again, _ = orientation_signs(cloud.points, raw, NormalConfig())
    assert np.array_equal(again, spread)  # strided, not random: the same every time


def _noisy(name: str, noise: float, seed: int = 0):
    solid = get_solid(name)
    solid = solid.transformed(random_rigid_transform(1000 + seed, size=solid.diagonal))
    return sample_surface(solid, 30000, noise, 0.01, random_state=seed)


@pytest.mark.slow
@pytest.mark.parametrize("name, noise", [("table", 0.01), ("chair", 0.01), ("u_channel", 0.01), ("thin_box", 0.003)])
def test_auto_keeps_outward_normals_of_noisy_thin_sheets(name, noise):
    """At 1 % noise the sheets of a 3 %-thick table top overlap (and at 0.3 % those of the 1 %
    walls of thin_box); the patch orientation flipped about half of these exact normals. 'auto'
    keeps them: they pass the clear outside votes."""
    from polysim.geometry.cloud import PointCloud
    from polysim.io import KEEP_EVIDENCE, prepare_cloud
    from polysim.io.normals import outward_evidence

    cloud = _noisy(name, noise)
    assert outward_evidence(cloud.points, cloud.normals, NormalConfig()) >= KEEP_EVIDENCE
    kept = prepare_cloud(PointCloud(cloud.points, cloud.normals, name=name))
    assert kept.meta["normals"] == "file" and np.allclose(kept.normals, cloud.normals, atol=1e-12)
    # the same lines inward pass few of the votes; with random signs the votes split about half
    # and half, or (where the two sheets' offset decides) none is clear: NaN, no verdict either way
    assert outward_evidence(cloud.points, -cloud.normals, NormalConfig()) < 0.3
    signs = np.random.default_rng(0).choice([-1.0, 1.0], len(cloud))
    mixed = outward_evidence(cloud.points, cloud.normals * signs[:, None], NormalConfig())
    assert np.isnan(mixed) or 0.3 < mixed < 0.7


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cube.pwn", "test_points.vg", "toy_data.bvg", "city3d_building_12.ply"])
def test_unoriented_file_normals_fail_the_outside_votes(data_dir, name):
    """Files whose normals are unoriented (or partly inward) stay re-oriented."""
    from polysim.io import KEEP_EVIDENCE, load, read_raw
    from polysim.io.normals import outward_evidence

    raw = read_raw(data_dir / name)
    assert outward_evidence(raw.points, raw.normals, NormalConfig()) < KEEP_EVIDENCE - 0.15
    assert load(data_dir / name).meta["normals"] == "file-reoriented"


def test_noisy_dense_cloud_grows_neighbourhoods_and_keeps_thin_legs_outward():
    """At 0.3% noise on a 100k-point table a point's 16 neighbours span barely more than the noise
    (their normals turned ~5% of the points inward, fewer than half within 20° of the truth); the
    neighbourhood grows with the noise and its fit is reweighted towards the point's own face."""
    cloud = sample_surface(get_solid("table"), 100_000, noise=0.003, random_state=3)
    k, width = noise_scaled_k(cloud.points, 16, NormalConfig().noise_spread, NormalConfig().max_k)
    assert 32 <= k <= NormalConfig().max_k and width > 0
    oriented = orient_normals(cloud.points, estimate_normals(cloud.points))
    dot = np.einsum("ij,ij->i", oriented, cloud.normals)
    assert np.mean(dot < 0) <= 0.01
    assert np.mean(dot > np.cos(np.radians(20))) >= 0.8


def test_clean_cloud_keeps_k_neighbours():
    cloud = sample_surface(get_solid("table"), 20_000, random_state=3)
    assert noise_scaled_k(cloud.points, 16, NormalConfig().noise_spread, NormalConfig().max_k)[0] == 16
