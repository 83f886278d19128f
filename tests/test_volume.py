"""Target volume: both builders classify inside/outside of a known L-shaped solid."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.errors import PolysimError
from polysim.stages.volume import TargetVolume, VolumeConfig, build_target_volume, grid_for, wall_thickness

BOXES = [(np.array([0.0, 0, 0]), np.array([4.0, 1, 2])), (np.array([0.0, 0, 0]), np.array([1.0, 3, 2]))]


def _inside_union(q: np.ndarray) -> np.ndarray:
    return np.any([np.all((q > lo) & (q < hi), axis=1) for lo, hi in BOXES], axis=0)


def _union_samples(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    pts, nrm = [], []
    for lo, hi in BOXES:
        p = rng.uniform(lo, hi, (n, 3))
        ax = rng.integers(0, 3, n)
        top = rng.integers(0, 2, n).astype(bool)
        p[np.arange(n), ax] = np.where(top, hi[ax], lo[ax])
        nr = np.zeros((n, 3))
        nr[np.arange(n), ax] = np.where(top, 1.0, -1.0)
        keep = ~np.any([np.all((p > l2 + 1e-9) & (p < h2 - 1e-9), axis=1) for l2, h2 in BOXES], axis=0)
        pts.append(p[keep])
        nrm.append(nr[keep])
    return np.vstack(pts), np.vstack(nrm)


@pytest.fixture(scope="module")
def samples():
    return _union_samples(12000, np.random.default_rng(1))


@pytest.mark.slow
@pytest.mark.parametrize("surface", ["points", "poisson"])
def test_volume_classifies_inside_and_outside(samples, surface):
    pts, nrm = samples
    vol = build_target_volume(pts, nrm, VolumeConfig(surface=surface))
    rng = np.random.default_rng(2)
    q = rng.uniform([-0.5, -0.5, -0.5], [4.5, 3.5, 2.5], (40000, 3))
    truth = _inside_union(q)
    wrong = vol.inside(q) != truth
    assert wrong.mean() < 0.01
    # the notch of the L (x, y in (1.2, 2.8)) is outside, the corner block inside
    assert not vol.inside(np.array([[2.0, 2.0, 1.0]]))[0]
    assert vol.inside(np.array([[0.5, 0.5, 1.0]]))[0]
    # distances: about 0.5 at the middle of the slab's thickness, positive far away
    assert abs(vol(np.array([[3.0, 0.5, 1.0]]))[0] + 0.5) < 0.1
    assert vol(np.array([[10.0, 10.0, 10.0]]))[0] > 5.0


def test_grid_step_is_relative_to_the_object(samples):
    pts, nrm = samples
    a = build_target_volume(pts, nrm)
    b = build_target_volume(pts * 10.0 + 3.0, nrm)
    assert b.spacing == pytest.approx(10.0 * a.spacing)
    assert a.values.shape == b.values.shape
    np.testing.assert_allclose(b.values, 10.0 * a.values, rtol=1e-6, atol=1e-6 * b.spacing)


def test_interpolation_is_exact_for_a_linear_field():
    origin, shape = grid_for(np.zeros(3), np.ones(3), 0.1)
    axes = np.meshgrid(*[origin[i] + 0.1 * np.arange(shape[i]) for i in range(3)], indexing="ij")
    field = 2.0 * axes[0] - axes[1] + 0.5 * axes[2]
    vol = TargetVolume(origin, 0.1, field)
    q = np.random.default_rng(0).uniform(0.05, 0.95, (100, 3))
    np.testing.assert_allclose(vol(q), q @ np.array([2.0, -1.0, 0.5]), atol=1e-9)


def test_bad_configuration_and_input_raise_polysim_error():
    with pytest.raises(PolysimError):
        VolumeConfig(surface="marching")
    with pytest.raises(PolysimError):
        VolumeConfig(spacing=0.0)
    with pytest.raises(PolysimError):
        build_target_volume(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(PolysimError):
        VolumeConfig(thin_cells=0.0)


def _plate(thickness: float, n: int = 10000):
    from polysim.geometry.polytope import Polytope
    from polysim.evaluation.shapes import TestSolid, sample_surface

    plate = TestSolid("plate", (Polytope.box([0, 0, 0], [1, 1, thickness]),))
    return sample_surface(plate, n, random_state=0)


@pytest.mark.slow
def test_thin_plate_gets_a_grid_fine_enough_to_hold_it():
    """1 x 1 x 0.01 (the plate of tests/test_reliability_clouds.py): the default step (0.012 of the
    diagonal, 1.7 plate thicknesses) left one node layer in the plate and read 3.7x its volume
    as inside; the thin-wall step puts 2.5 steps across it."""
    cloud = _plate(0.01)
    assert wall_thickness(cloud.points, cloud.normals, reach=0.1) == pytest.approx(0.01, rel=0.05)
    vol = build_target_volume(cloud.points, cloud.normals)
    assert vol.spacing == pytest.approx(0.004, rel=0.01)
    inside = float((vol.values < 0).sum()) * vol.spacing**3
    assert inside == pytest.approx(0.01, rel=0.25)
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.05, 0.95, (2000, 2))
    assert np.all(vol(np.c_[xy, np.full(2000, 0.005)]) < 0)  # the mid-plane is inside
    # half a thickness above or below is not (it was for 90 % of the points: the far sheet outvoted
    # the near one); a few stay wrong where the random sampling leaves a hole in the near sheet
    assert np.mean(vol(np.c_[xy, np.full(2000, 0.015)]) < 0) < 0.01
    assert np.mean(vol(np.c_[xy, np.full(2000, -0.005)]) < 0) < 0.01
    # the refinement can be turned off, and the node budget bounds it
    coarse = build_target_volume(cloud.points, cloud.normals, VolumeConfig(thin_below=0.0))
    assert coarse.spacing == pytest.approx(0.012 * cloud.diagonal)
    capped = build_target_volume(cloud.points, cloud.normals, VolumeConfig(max_nodes=200_000))
    assert vol.spacing < capped.spacing < coarse.spacing and capped.values.size <= 1.2 * 200_000


def test_thick_solids_keep_the_default_step(samples):
    pts, nrm = samples
    assert wall_thickness(pts, nrm, reach=0.5) == np.inf
    vol = build_target_volume(pts, nrm)
    assert vol.spacing == pytest.approx(0.012 * np.linalg.norm(pts.max(0) - pts.min(0)))
    plate = _plate(0.1)  # 0.07 of the diagonal thick: the default grid has 6 steps across it
    assert build_target_volume(plate.points, plate.normals).spacing == pytest.approx(0.012 * plate.diagonal)
