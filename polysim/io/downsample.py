"""Voxel-grid downsampling of big clouds to a point budget, keeping normals and plane groups.

Stages whose cost grows faster than the point count (k-NN graphs, RANSAC scoring, visibility) work
on at most a few hundred thousand points; a 5M-point scan is first reduced here. One point per
occupied voxel (the centroid of its points), with

* a cell edge tuned so that the output has at most ``max_points`` points (a few secant steps on the
  occupied-voxel count, each one sort of the voxel keys: O(n log n), a few int64 arrays of memory);
* a random grid offset drawn from ``random_state`` inside one cell, relative to the bounding box, so
  moving or scaling the cloud changes nothing and the same seed gives the same cloud, byte for byte;
* points with opposite normals in one voxel (the two sides of a thin plate) kept as two points;
* normals averaged and renormalised, plane labels (and integer per-point ``meta`` arrays such as
  ``part_labels``) by majority vote;
* sparse voxels kept only with probability ``S / (sparse_fraction · typical S)``, where S counts
  the points in a voxel and its 26 neighbours and the typical S is the median over points:
  otherwise every stray point would claim one output point and 1% of outliers in a 5M-point scan
  would become ~40% of the output. The neighbourhood tells a lone outlier (S ≈ 1-3) from a
  surface 10× sparser than the rest (S ≈ 9 × its voxel count), and a median over points stays a
  surface value even where outliers occupy most voxels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError


@dataclass(frozen=True)
class DownsampleConfig:
    """Parameters of :func:`downsample`.

    Attributes:
        sparse_fraction: a voxel whose 27-voxel neighbourhood holds fewer points than this
            fraction of the typical neighbourhood (median over points) is kept with probability
            proportional to that count (fraction; 0 keeps every voxel). 0.05 keeps walls 10× sparser
            than the rest of a scan whole while dropping ~90% of lone outliers.
        split_opposite_normals: keep points whose normals oppose the voxel's first normal as a
            second output point (thin plates keep both sides).
        fill: the cell edge is tuned until the output holds between ``fill · max_points`` and
            ``max_points`` points (fraction).
        max_iterations: cell-edge tuning steps (count); each is one sort of the voxel keys.
        tune_sample: the edge is tuned on a seeded subset of this many points per output point
            (count ratio): a typical voxel then still holds ~8 of them, so the occupied count is
            the full cloud's, at a fraction of the cost for 5M-point clouds.
        min_cell: smallest cell edge, as a fraction of the bounding-box diagonal (keeps voxel keys
            inside int64).
    """

    sparse_fraction: float = 0.05
    split_opposite_normals: bool = True
    fill: float = 0.9
    max_iterations: int = 12
    tune_sample: float = 8.0
    min_cell: float = 1e-6


def downsample(
    cloud: PointCloud,
    max_points: int,
    random_state: int | np.random.Generator | None = 0,
    config: DownsampleConfig = DownsampleConfig(),
) -> tuple[PointCloud, dict]:
    """A cloud of at most ``max_points`` points spread evenly over ``cloud``, and what was done.

    Returns ``(cloud, info)``; ``info`` holds ``downsampled`` (bool), ``input_points``,
    ``output_points``, ``cell`` (edge, input units), ``cell_fraction`` (of the diagonal),
    ``voxels`` (occupied voxels) and ``sparse_dropped`` (output points left out as sparse, or over budget).
    A cloud already within the budget is returned unchanged.
    """
    if not isinstance(max_points, (int, np.integer)) or max_points < 4:
        raise PolysimError(f"{cloud.name}: downsample max_points must be an integer >= 4, got {max_points!r}")
    n = len(cloud)
    info = {"downsampled": False, "method": "voxel", "input_points": n, "output_points": n}
    if n <= max_points:
        return cloud, info
    rng = np.random.default_rng(random_state)
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diag):
        raise PolysimError(f"{cloud.name}: points contain NaN or inf (or span more than float64 holds)")
    if not diag > 0.0:
        raise PolysimError(f"{cloud.name}: all {n} points coincide")
    jitter = rng.random(3)
    unit = (cloud.points - lo) / diag  # the grid lives in a frame of the bounding box
    goal = 0.5 * (1.0 + config.fill) * max_points
    probe = unit
    if n > config.tune_sample * goal:  # enough points that every surface voxel holds several
        probe = unit[rng.choice(n, int(config.tune_sample * goal), replace=False)]
    cell = _tune_cell(probe, jitter, goal, config)
    keys, dims = _voxel_keys(unit, jitter, cell)
    voxels, _, probability = _sparse_probability(keys, dims, config)
    expected = probability.sum()
    if expected < config.fill * max_points:  # sparse voxels dropped many: one finer grid
        cell = _tune_cell(probe, jitter, goal * min(4.0, goal / max(expected, 1.0)), config, cell)
        keys, dims = _voxel_keys(unit, jitter, cell)
        voxels, _, probability = _sparse_probability(keys, dims, config)
    order, first, voxel_of_group = _groups(keys, cloud.normals, config)
    keep = rng.random(len(first)) < probability[voxel_of_group]
    if keep.sum() > max_points:  # the normal split can add a few groups: drop a seeded few
        extra = rng.choice(np.flatnonzero(keep), size=int(keep.sum()) - int(max_points), replace=False)
        keep[extra] = False
    out = _reduce(cloud, order, first, keep)
    info.update(downsampled=True, output_points=len(out), cell=cell * diag, cell_fraction=cell,
                voxels=len(voxels), sparse_dropped=int(np.sum(~keep)))  # fmt: skip
    out.meta["downsample"] = dict(info)
    return out, info


def _voxel_keys(unit: np.ndarray, jitter: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(int64 key of each point's voxel, grid dims). Edge ``cell`` in the unit frame, origin shifted
    by ``jitter`` cells; one empty layer on every side so that neighbour keys never wrap."""
    index = np.floor(unit / cell + jitter).astype(np.int64) + 1
    dims = index.max(axis=0) + 2
    return (index[:, 0] * dims[1] + index[:, 1]) * dims[2] + index[:, 2], dims


def _tune_cell(unit: np.ndarray, jitter: np.ndarray, goal: float, config: DownsampleConfig,
               start: float | None = None) -> float:
    """The cell edge (unit frame) at which ``unit`` occupies about ``goal`` voxels.

    The voxel count of a surface sample falls like cell⁻², so each step rescales the edge by the
    square root of the count's ratio to the goal, within a bracket of edges known to give too many
    and too few voxels (geometric bisection when a step leaves it). Stops within ±5% of the goal.
    """
    cell = max(config.min_cell, start if start is not None else float(np.sqrt(1.0 / goal)))
    fine, coarse = config.min_cell, np.inf  # edges known to give more / fewer voxels than the goal
    best = None
    for _ in range(config.max_iterations):
        ordered = np.sort(_voxel_keys(unit, jitter, cell)[0])  # counting runs of a sort beats np.unique's hash table here
        count = 1 + int(np.count_nonzero(ordered[1:] != ordered[:-1]))
        if best is None or abs(count - goal) < abs(best[1] - goal):
            best = (cell, count)
        if abs(count - goal) <= 0.05 * goal:
            break
        if count > goal:
            fine = max(fine, cell)
        else:
            coarse = min(coarse, cell)
        step = cell * float(np.sqrt(count / goal))
        if not fine < step < coarse:
            step = float(np.sqrt(fine * coarse)) if np.isfinite(coarse) else 2.0 * fine
        cell = max(step, config.min_cell)
    return best[0]


_NEIGHBOURS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])


def _sparse_probability(keys: np.ndarray, dims: np.ndarray, config: DownsampleConfig) -> tuple:
    """(sorted voxel keys, their point counts, probability (per voxel) that the voxel is kept)."""
    voxels, counts = np.unique(keys, return_counts=True)
    if config.sparse_fraction <= 0:
        return voxels, counts, np.ones(len(voxels))
    around = counts.astype(np.float64)
    for a, b, c in _NEIGHBOURS:  # 26 vectorised look-ups of the neighbour keys
        other = voxels + (a * dims[1] + b) * dims[2] + c
        at = np.minimum(np.searchsorted(voxels, other), len(voxels) - 1)
        around += np.where(voxels[at] == other, counts[at], 0)
    # point-weighted median: lone outliers hold few points even when they occupy most voxels
    ordered = np.argsort(around, kind="stable")
    cumulative = np.cumsum(counts[ordered])
    typical = float(around[ordered[np.searchsorted(cumulative, 0.5 * cumulative[-1])]])
    return voxels, counts, np.minimum(1.0, around / (config.sparse_fraction * typical))


def _groups(keys: np.ndarray, normals: np.ndarray | None, config: DownsampleConfig) -> tuple:
    """(order of the points grouped by output point, start of each group in that order, index of
    each group's voxel among the sorted unique keys)."""
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]
    voxel = np.cumsum(starts) - 1
    if normals is not None and config.split_opposite_normals:
        reference = normals[order[np.flatnonzero(starts)]][voxel]
        opposite = np.einsum("ij,ij->i", normals[order], reference) < 0
        regroup = np.argsort(2 * voxel + opposite, kind="stable")
        order, voxel, opposite = order[regroup], voxel[regroup], opposite[regroup]
        starts = np.r_[True, (voxel[1:] != voxel[:-1]) | (opposite[1:] != opposite[:-1])]
    first = np.flatnonzero(starts)
    return order, first, voxel[first]


def _reduce(cloud: PointCloud, order: np.ndarray, first: np.ndarray, keep: np.ndarray) -> PointCloud:
    """One point per kept group: centroid, renormalised mean normal, majority labels."""
    counts = np.diff(np.append(first, len(order)))
    points = np.add.reduceat(cloud.points[order], first, axis=0)[keep] / counts[keep, None]
    normals = None
    if cloud.normals is not None:
        summed = np.add.reduceat(cloud.normals[order], first, axis=0)[keep]
        length = np.linalg.norm(summed, axis=1, keepdims=True)
        fallback = cloud.normals[order[first[keep]]]  # a group whose normals cancel keeps its first
        normals = np.where(length > 1e-9 * counts[keep, None], summed / np.maximum(length, 1e-300), fallback)
    group = np.repeat(np.arange(len(first)), counts)
    labels = None
    if cloud.plane_labels is not None:
        labels = _majority(group, cloud.plane_labels[order], len(first))[keep]
    meta = {}
    for key, value in cloud.meta.items():
        if isinstance(value, np.ndarray) and value.shape == (len(cloud),):
            if value.dtype.kind in "iu":  # per-point integers (part labels...): majority vote
                meta[key] = _majority(group, value[order], len(first))[keep]
            continue  # other per-point arrays have no meaning for the new points
        meta[key] = value
    return PointCloud(points, normals, labels, cloud.plane_equations, cloud.name, meta)


def _majority(group: np.ndarray, values: np.ndarray, n_groups: int) -> np.ndarray:
    """The most frequent value per group (ties: the smallest), vectorised with one sort."""
    values = np.asarray(values, dtype=np.int64)
    base = int(values.min())
    span = int(values.max()) - base + 1
    combined = group.astype(np.int64) * span + (values - base)
    unique, counts = np.unique(combined, return_counts=True)
    owner, value = unique // span, unique % span
    order = np.lexsort((value, -counts, owner))
    winners = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
    out = np.empty(n_groups, dtype=np.int64)
    out[owner[winners]] = value[winners] + base
    return out
