"""Plane extraction (paper §3.1): fitted planes and a plane label per input point.

The paper segments with a neural network, DBSCAN and RANSAC per cluster. No such network exists
here, so planes are found by region growing on the k-NN graph instead (seeded by low-curvature
points, edges accepted by normal angle and distance to the tangent plane), a fit or RANSAC per grown
region (curved regions are recognised and left unassigned), merging of near-coplanar segments and of
small coplanar pieces, a second detection among the leftover points whose neighbourhoods other
faces crowd (a thin plate's edges), local reassignment of every point to its best nearby plane within ε,
splitting of each plane's support into connected pieces and a minimum support. Detection runs on a
random subsample of at most ``PlaneConfig.max_detect_points`` points, so the cost on big clouds is
one k-NN query of all points against that sample: O(n log n).

Thin parts (plates and legs a few noise widths thick) are handled through the outward normals
(the cloud's, or estimated and oriented ones): only neighbours facing the same way enter a point's
PCA and region growing, a point never joins a plane facing more than ``side_angle`` away from it,
and planes are fitted on positions and normals together, each weighted by its measured noise, so a
narrow face (a plate's edge) gets its tilt from the normals while biased normals give way to the
positions.

Everything is computed in a normalised frame (bounding-box centre at the origin, diagonal 1), so
scaling or moving the input changes neither the planes (other than by the same transform) nor the
labels.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from polysim.errors import PolysimError
from polysim.geometry.cloud import PointCloud
from polysim.io.normals import estimate_normals, orient_normals, unit_vectors
from polysim.stages.planes.assignment import _assign, _assign_local, _settle
from polysim.stages.planes.config import PlaneConfig, Planes
from polysim.stages.planes.fitting import (_compact, fit_plane, _Gate, _interior, _noise, _orient, _refit, residuals,
                                           robust_sigma)
from polysim.util.deadline import Deadline, expired
from polysim.stages.planes.segments import _Context, _detection_context, _grow_segments, _merge, _merged_planes
from polysim.stages.planes.sheets import truncated_sigma


def _normalised(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    scale = float(np.linalg.norm(hi - lo))
    if not np.isfinite(scale) or scale <= 0:
        raise PolysimError("extract_planes: the cloud has no extent (all points coincide or are not finite)")
    return (points - centre) / scale, centre, scale


def _to_input_frame(eqs: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """Plane rows of the normalised frame (x' = (x - c)/s) back in input coordinates."""
    out = eqs.copy()
    out[:, 3] = eqs[:, 3] * scale + eqs[:, :3] @ centre
    return out


def _signed(cloud: PointCloud, config: PlaneConfig, points: np.ndarray | None = None,
            normals: np.ndarray | None = None) -> bool:
    """Whether the signs of the cloud's normals are trusted (``PlaneConfig.trust_orientation``).

    Estimated normals are trusted when given the ``points`` and oriented ``normals`` they were
    estimated on and their signs are locally consistent (``sign_disagreement`` at most
    ``MAX_SIGN_DISAGREEMENT``): a cloud whose orientation split faces is left to the sign-blind tests.
    """
    if config.trust_orientation is not None:
        return config.trust_orientation
    if cloud.normals is None:
        return False
    if cloud.meta.get("normals") != "estimated":
        return True
    return points is not None and sign_disagreement(points, normals, config.k_neighbors) <= MAX_SIGN_DISAGREEMENT


#: Estimated normals whose signs disagree on more of the coplanar neighbour pairs are not trusted.
MAX_SIGN_DISAGREEMENT = 0.01


def sign_disagreement(points: np.ndarray, normals: np.ndarray, k: int) -> float:
    """Fraction of k-NN pairs lying on one face (normal lines within 20°, each on the other's
    tangent plane within 10°) whose oriented normals point opposite ways: a consistently oriented
    cloud has almost none; one whose orientation flipped patches of its faces has them along every seam."""
    k = min(k, len(points) - 1)
    if k < 1:
        return 0.0
    dist, idx = cKDTree(points).query(points, k=k + 1)
    dist, idx = dist[:, 1:], idx[:, 1:]
    offset = points[idx] - points[:, None, :]
    dot = np.einsum("ij,ikj->ik", normals, normals[idx])
    elevation = np.maximum(np.abs(np.einsum("ij,ikj->ik", normals, offset)), np.abs(np.einsum("ikj,ikj->ik", normals[idx], offset)))
    coplanar = (np.abs(dot) > np.cos(np.radians(20.0))) & (elevation < np.sin(np.radians(10.0)) * dist)
    return float(np.mean(dot[coplanar] < 0)) if coplanar.any() else 0.0


def _oriented_normals(cloud: PointCloud) -> np.ndarray:
    """The cloud's outward normals; estimated and oriented by polysim.io.normals when missing."""
    if cloud.normals is not None:
        return cloud.normals
    return orient_normals(cloud.points, estimate_normals(cloud.points))


def _planes_from_file(cloud: PointCloud, pts: np.ndarray, normals: np.ndarray,
                      config: PlaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Planes from the file's groups: LS refit per group, merge near-coplanar groups, keep labels.

    The merge tolerance is ``noise_multiple`` times the groups' own residual noise (at least a tenth
    of ``epsilon``): files split one plane into several groups, but they also hold distinct parallel
    faces a few millimetres apart, which a detection tolerance would fuse."""
    labels = cloud.plane_labels.copy()
    groups = np.unique(labels[labels >= 0])
    counts = np.bincount(labels[labels >= 0])
    groups = groups[counts[groups] >= 3]
    labels = np.where(np.isin(labels, groups), labels, -1)
    remap = np.full(labels.max() + 2, -1)
    remap[groups] = np.arange(len(groups))
    labels = remap[labels]
    eqs = np.zeros((len(groups), 4))
    for g in range(len(groups)):  # loop over groups (few)
        sel = labels == g
        n, d = _orient(*fit_plane(pts[sel]), normals[sel])
        eqs[g] = (*n, d)
    resid = residuals(pts, labels, eqs)[labels >= 0]
    eps = float(np.clip(config.noise_multiple * robust_sigma(resid), 0.1 * config.epsilon, config.max_epsilon))
    gate = _Gate(float(np.cos(np.radians(config.side_angle))), _signed(cloud, config))
    group = _merge(pts, normals, labels, eqs, eps, _noise(pts, normals, labels, eqs, gate), gate, config)
    labels = np.where(labels >= 0, group[np.maximum(labels, 0)], -1)
    eqs = _refit(pts, labels, eqs[np.unique(group, return_index=True)[1]])
    return _compact(labels, eqs, np.ones(len(eqs), dtype=bool))


def _leftover_planes(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float, rng: np.random.Generator,
                     signed: bool, config: PlaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """The sample's labels and planes, with planes added for the points that no plane took and no
    PCA could judge (fewer than ``min_side_neighbors`` same-facing neighbours), found among those
    points alone; then every point may move to a nearer plane among its neighbours'.

    A narrow face beside much denser ones (the edge strips of a plate thinner than the k-NN radius)
    has its neighbourhoods crowded by the big faces' points, so it gets no PCA and grows no region;
    among the leftover points its points are each other's neighbours. The new planes meet the
    first ones' tests (support, area, flatness) and merge with a coplanar plane found before; one
    within 2ε of a parallel plane found before holds that face's noise tails or flipped normals
    and is dropped."""
    crowded = ctx.same.sum(axis=1) < min(config.min_side_neighbors, ctx.idx.shape[1])  # no PCA of their own
    rest = np.flatnonzero((labels < 0) & crowded)
    if len(rest) < ctx.min_support or not len(eqs):
        return labels, eqs
    sub, _ = _detection_context(ctx.points[rest], ctx.outward[rest], signed, config)
    sub = dataclasses.replace(sub, min_support=ctx.min_support, min_piece=ctx.min_piece)
    sub_labels, sub_eqs = _merged_planes(sub, *_grow_segments(sub, eps, rng), eps, narrow=True)
    if not len(sub_eqs):
        return labels, eqs
    sub_labels, sub_eqs, _ = _settle(sub, sub_labels, sub_eqs, eps)
    # a plane on (within 2ε of) a plane found before holds that face's noise tails, or its points
    # whose normals were flipped (facing the other way)
    dots = sub_eqs[:, :3] @ eqs[:, :3].T
    parallel = np.abs(dots) >= np.cos(np.radians(config.merge_angle))
    shadow = (parallel & (np.abs(sub_eqs[:, 3:4] - np.sign(dots) * eqs[:, 3]) <= 2.0 * eps)).any(axis=1)
    sub_labels, sub_eqs = _compact(sub_labels, sub_eqs, ~shadow)
    if not len(sub_eqs):
        return labels, eqs
    labels = labels.copy()
    found = sub_labels >= 0
    labels[rest[found]] = sub_labels[found] + len(eqs)
    eqs = np.vstack([eqs, sub_eqs])
    noise = _noise(ctx.points, ctx.outward, labels, eqs, ctx.side)
    group = _merge(ctx.points, ctx.outward, labels, eqs, eps, noise, ctx.side, config)
    labels = np.where(labels >= 0, group[np.maximum(labels, 0)], -1)
    eqs = _refit(ctx.points, labels, eqs[np.unique(group, return_index=True)[1]], None, ctx.outward, noise, ctx.side)
    return _assign_local(ctx, labels, eqs, eps), eqs


#: Detection is rerun with the ε measured on its own segments when that is this many times wider
#: than the ε estimated from local neighbourhoods.
REDETECT = 1.5


def _segment_epsilon(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float) -> float:
    """ε from the residuals of the segments found with ``eps`` (``truncated_sigma``: they were
    cut at ``eps``), clipped like the detection ε."""
    cfg = ctx.config
    if not len(eqs):
        return eps
    sigma = truncated_sigma(np.abs(residuals(ctx.points, labels, eqs)[labels >= 0]), eps,
                            cfg.max_epsilon / cfg.noise_multiple)
    return float(np.clip(cfg.noise_multiple * sigma, cfg.epsilon, cfg.max_epsilon))


def extract_planes(cloud: PointCloud, config: PlaneConfig = PlaneConfig(),
                   random_state: int | np.random.Generator | None = 0, deadline: Deadline | None = None) -> Planes:
    """Detect the planes of ``cloud`` and label each point with its plane (-1 = outlier).

    Planes are oriented outward by the sign of the mean dot product of the point normals of their
    support with the plane normal (normals are estimated when the cloud has none). A point only
    joins a plane whose outward normal is within ``side_angle`` of its own, so the two sides of a
    thin plate and the faces at a crease never take each other's points. The result is
    deterministic for a given ``random_state`` and does not change when the cloud is scaled or moved.
    Once ``deadline`` (the run's time limit) has expired, region growing skips the smallest
    regions (under 1 % of the points) and the rest of the stage (merging, assignment, refits)
    runs as usual.
    """
    if len(cloud) < 10 or not np.isfinite(cloud.points).all():
        raise PolysimError(f"{cloud.name}: need at least 10 finite points to extract planes, got {len(cloud)}")
    rng = np.random.default_rng(random_state)
    pts, centre, scale = _normalised(cloud.points)
    normals = unit_vectors(np.asarray(_oriented_normals(cloud), dtype=np.float64))

    if config.use_file_groups and cloud.plane_labels is not None and (cloud.plane_labels >= 0).any():
        labels, eqs = _planes_from_file(cloud, pts, normals, config)
        return Planes(_to_input_frame(eqs, centre, scale), labels.astype(np.int64))

    n = len(pts)
    if n > config.max_detect_points:
        sample = np.sort(rng.choice(n, config.max_detect_points, replace=False))
    else:
        sample = np.arange(n)
    signed = _signed(cloud, config, pts[sample], normals[sample])
    ctx, eps = _detection_context(pts[sample], normals[sample], signed, config)
    labels, eqs = _merged_planes(ctx, *_grow_segments(ctx, eps, rng, deadline), eps)
    wider = _segment_epsilon(ctx, labels, eqs, eps)
    if wider > REDETECT * eps and not expired(deadline):
        # noise wider than the spacing of the points hides in k-NN neighbourhoods, and segments
        # grown with too narrow an ε split one noisy face into its middle and its tails
        ctx = dataclasses.replace(ctx, noise=dataclasses.replace(ctx.noise, position=wider / config.noise_multiple))
        eps = wider
        labels, eqs = _merged_planes(ctx, *_grow_segments(ctx, eps, rng, deadline), eps)
    if not len(eqs):
        return Planes(np.zeros((0, 4)), np.full(n, -1, dtype=np.int64))
    labels, eqs, eps = _settle(ctx, labels, eqs, eps)
    labels, eqs = _leftover_planes(ctx, labels, eqs, eps, rng, _signed(cloud, config), config)
    if not len(eqs):
        return Planes(np.zeros((0, 4)), np.full(n, -1, dtype=np.int64))

    # every input point: nearest plane within ε among its nearest sample points' planes
    if len(sample) < n:
        _, near = ctx.tree.query(pts, min(config.assign_neighbors, len(sample)))
        near = near.reshape(n, -1)
        same = ctx.side.passes(np.einsum("ij,ikj->ik", normals, normals[sample[near]]))
        full = _assign(pts, normals, labels[near], eqs, eps, ctx.side)
        full[sample] = labels
        labels = full
        eqs = _refit(pts, labels, eqs, _interior(labels, sample[near], same), normals,
                     _noise(pts, normals, labels, eqs, ctx.side), ctx.side)
    for p in range(len(eqs)):  # loop over planes (few)
        sel = labels == p
        nrm, d = _orient(eqs[p, :3], eqs[p, 3], normals[sel])
        eqs[p] = (*nrm, d)
    return Planes(_to_input_frame(eqs, centre, scale), labels.astype(np.int64))
