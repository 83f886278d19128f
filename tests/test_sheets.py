"""Parallel faces closer than the noise (polysim.stages.planes.sheets) and the table at 1% noise."""

from __future__ import annotations

import numpy as np
import pytest

from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface
from polysim.geometry.cloud import PointCloud
from polysim.stages.planes import extract_planes
from polysim.stages.planes.sheets import merge_sheets, split_blended, two_sheets, truncated_sigma

SIGMA = 0.01
BEND = 0.2 * 3 * SIGMA  # the RMS a quadratic may explain (PlaneConfig.curved_fraction of ε = 3σ)


def _sheet(rng: np.random.Generator, n: int, x: tuple[float, float], offset: float) -> np.ndarray:
    """``n`` points on z = offset over x in ``x``, y in [0, 1], with Gaussian noise SIGMA."""
    pts = np.c_[rng.uniform(*x, n), rng.uniform(0, 1, n), np.full(n, offset)]
    return pts + rng.normal(scale=SIGMA, size=pts.shape)


def _step(overlap: bool, gap: float = 2 * SIGMA, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two upward-facing sheets ``gap`` apart: side by side (a step) or over the same ground."""
    rng = np.random.default_rng(seed)
    a = _sheet(rng, 3000, (0.0, 1.0), 0.0)
    b = _sheet(rng, 3000, (0.0, 1.0) if overlap else (1.0, 2.0), gap)
    pts = np.vstack([a, b])
    return pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), np.r_[np.zeros(len(a), int), np.ones(len(b), int)]


def test_truncated_sigma_undoes_the_cut() -> None:
    r = np.abs(np.random.default_rng(1).normal(scale=2.0, size=200_000))
    for cut in (1.5, 3.0, 6.0):
        kept = r[r <= cut]
        if cut < 5:  # the plain MAD is too small when the cut bites
            assert 1.4826 * np.median(kept) < 0.9 * 2.0
        assert truncated_sigma(kept, cut, cap=100.0) == pytest.approx(2.0, rel=0.03)
    assert truncated_sigma(r[r <= 1.5], 1.5, cap=1.0) == 1.0


def test_step_two_sigma_high_is_two_faces() -> None:
    pts, nrm, truth = _step(overlap=False)
    upper = two_sheets(pts, nrm, np.array([0.0, 0.0, 1.0]), SIGMA, 30, BEND)
    assert upper is not None
    assert np.mean(upper == (truth == 1)) > 0.95
    # a blended plane over both is split in two at the two heights
    labels, eqs = split_blended(pts, nrm, np.zeros(len(pts), int), np.array([[0.0, 0.0, 1.0, SIGMA]]), SIGMA, 30, BEND)
    assert len(eqs) == 2
    assert sorted(eqs[:, 3]) == pytest.approx([0.0, 2 * SIGMA], abs=0.2 * SIGMA)


def test_one_face_is_not_split_and_its_halves_are_joined() -> None:
    rng = np.random.default_rng(2)
    pts = _sheet(rng, 6000, (0.0, 2.0), 0.0)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    assert two_sheets(pts, nrm, nrm[0], SIGMA, 30, BEND) is None
    # the face's points split into its middle and one tail, as a too narrow ε leaves them
    tail = pts[:, 2] > 0.8 * SIGMA
    labels = tail.astype(int)
    eqs = np.array([[0.0, 0.0, 1.0, pts[~tail, 2].mean()], [0.0, 0.0, 1.0, pts[tail, 2].mean()]])
    group = merge_sheets(pts, nrm, labels, eqs, 3 * SIGMA, SIGMA, 5.0, 30, BEND)
    assert group[0] == group[1]


@pytest.mark.parametrize("overlap", [False, True])
def test_parallel_sheets_join_only_over_the_same_ground(overlap: bool) -> None:
    # two planes 2σ apart: side by side they are a step (kept); over the same ground no solid fits
    # between two faces facing the same way that close, so they are one noisy face (joined)
    pts, nrm, truth = _step(overlap=overlap)
    eqs = np.array([[0.0, 0.0, 1.0, pts[truth == 0, 2].mean()], [0.0, 0.0, 1.0, pts[truth == 1, 2].mean()]])
    group = merge_sheets(pts, nrm, truth, eqs, 3 * SIGMA, SIGMA, 5.0, 30, BEND)
    assert (group[0] == group[1]) == overlap


def test_a_bend_is_not_two_sheets() -> None:
    # two halves of a face bent 6° against each other: split into its middle and its two ends, each
    # side is bent itself
    rng = np.random.default_rng(3)
    pts = _sheet(rng, 6000, (-1.0, 1.0), 0.0)
    t = np.radians(6.0)
    right = pts[:, 0] > 0
    pts[right, 2] += np.tan(t) * pts[right, 0]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    nrm[right] = [-np.sin(t), 0.0, np.cos(t)]
    assert two_sheets(pts, nrm, np.array([0.0, 0.0, 1.0]), SIGMA, 30, BEND) is None


@pytest.mark.parametrize("seed", [21, 51])
def test_table_top_at_one_percent_noise_is_one_plane_per_face(seed: int) -> None:
    # the top is 3 σ thick and its faces hold ~9500 points each: with an ε measured from local
    # neighbourhoods (about 1 σ) each face split into its middle and a tail plane
    base = get_solid("table")
    solid = base.transformed(random_rigid_transform(seed, size=base.diagonal))
    cloud = sample_surface(solid, 30_000, 0.01, 0.01, random_state=seed + 1)
    planes = extract_planes(PointCloud(cloud.points, cloud.normals, name="table"))
    truth = cloud.plane_labels
    for face in np.argsort(-np.bincount(truth[truth >= 0]))[:2]:
        own = planes.labels[truth == face]
        assert np.bincount(own[own >= 0]).max() >= 0.95 * len(own), face
