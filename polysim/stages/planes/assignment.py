"""Every point to its best nearby plane within ε, planes split into connected pieces, redundant ones dropped."""

from __future__ import annotations

import dataclasses

import numpy as np

from polysim.stages.planes.fitting import (_compact, _components, _Gate, _interior, _noise, _Noise, occupied_cells,
                                           _refit, residuals)
from polysim.stages.planes.segments import _Context
from polysim.stages.planes.sheets import merge_sheets, split_blended, truncated_sigma


def _pick(dist: np.ndarray, cand: np.ndarray, eps: float) -> np.ndarray:
    """For each point, the candidate plane (columns of ``cand``, -1 = none) nearest within ε, given
    the (n, k) distances ``dist`` of the points to all planes."""
    valid = cand >= 0
    d = np.take_along_axis(dist, np.where(valid, cand, 0), axis=1)
    d = np.where(valid & (d <= eps), d, np.inf)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(cand))
    return np.where(np.isfinite(d[rows, best]), cand[rows, best], -1)


def _distances(points: np.ndarray, eqs: np.ndarray, normals: np.ndarray, gate: _Gate) -> np.ndarray:
    """(n, k) unsigned distances of the points to the planes; infinite where the point's outward
    normal is more than side_angle away from the plane's (the other side of a thin plate, the
    perpendicular face at a crease), so such a plane can never take the point."""
    dist = np.abs(points @ eqs[:, :3].T - eqs[:, 3])
    dist[~gate.passes(normals @ eqs[:, :3].T)] = np.inf
    return dist


def _assign(points: np.ndarray, normals: np.ndarray, cand: np.ndarray, eqs: np.ndarray, eps: float,
            gate: _Gate, chunk: int = 1 << 17) -> np.ndarray:
    """``_pick`` for many points, in chunks so that the distance matrix stays small."""
    out = np.empty(len(points), dtype=np.int64)
    for start in range(0, len(points), chunk):
        sl = slice(start, start + chunk)
        out[sl] = _pick(_distances(points[sl], eqs, normals[sl], gate), cand[sl], eps)
    return out


def _assign_local(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float,
                  max_rounds: int = 12) -> np.ndarray:
    """Move every sample point to the nearest plane (within ε) among its own and its neighbours'
    planes, repeated until stable: labels spread into crease zones but never jump to far planes."""
    dist = _distances(ctx.points, eqs, ctx.outward, ctx.side)
    for _ in range(max_rounds):
        cand = np.concatenate([labels[:, None], labels[ctx.idx]], axis=1)
        new = _pick(dist, cand, eps)
        if np.array_equal(new, labels):
            break
        labels = new
    return labels


def _assign_free(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float) -> np.ndarray:
    """Give every unlabelled flat sample point the nearest plane within ε (normal gate included),
    wherever that plane's support is: a piece of a face too small to have grown a region of its own
    (one foot of a table) joins the plane its coplanar pieces found. ``_split_pieces`` then drops
    the specks this creates elsewhere."""
    free = (labels < 0) & ctx.flat
    if not free.any() or not len(eqs):
        return labels
    dist = _distances(ctx.points[free], eqs, ctx.outward[free], ctx.side)
    best = np.argmin(dist, axis=1)
    out = labels.copy()
    out[free] = np.where(dist[np.arange(len(best)), best] <= eps, best, -1)
    return out


def _split_pieces(ctx: _Context, labels: np.ndarray) -> np.ndarray:
    """Split each plane's support into k-NN-connected pieces; pieces below the minimum piece size
    become unassigned (-1). Planes are not renumbered."""
    m = len(labels)
    rows = np.repeat(np.arange(m), ctx.idx.shape[1])
    cols = ctx.idx.ravel()
    same = (labels[rows] == labels[cols]) & (labels[rows] >= 0)
    comp = _components(m, rows[same], cols[same])
    sizes = np.bincount(comp, minlength=m)
    return np.where((labels >= 0) & (sizes[comp] >= ctx.min_piece), labels, -1)


def _redundant(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float, fraction: float) -> np.ndarray:
    """Planes most of whose points also lie within ε of another plane found next to them: a
    spurious plane fitted across a corner of real faces, not a face of its own.

    Planes are judged from the smallest support up, and only the planes still kept can cover: of
    two planes that cover each other (two fits of one face), the bigger one stays."""
    cand = labels[ctx.idx]
    cand = np.where(cand == labels[:, None], -1, cand)
    other = _pick(_distances(ctx.points, eqs, ctx.outward, ctx.side), cand, eps)
    k = len(eqs)
    own = labels >= 0
    total = np.bincount(labels[own], minlength=k)
    hit = own & (other >= 0)
    covered = np.bincount(labels[hit] * k + other[hit], minlength=k * k).reshape(k, k)  # [plane, by]
    dropped = np.zeros(k, dtype=bool)
    for p in np.argsort(total, kind="stable"):  # loop over planes (few), smallest first
        dropped[p] = covered[p, ~dropped].sum() > fraction * max(total[p], 1)
    return dropped


def _sheets(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float,
            noise: _Noise) -> tuple[np.ndarray, np.ndarray]:
    """Blended planes split into their parallel faces, the two sides of one noisy face joined
    (``polysim.stages.planes.sheets``), then points reassigned and planes refitted."""
    # the noise ε stands for, floor included: faces of a clean scan are flat only to within that
    sigma = eps / ctx.config.noise_multiple
    bend = ctx.config.curved_fraction * eps
    labels, eqs = split_blended(ctx.points, ctx.outward, labels, eqs, sigma, ctx.min_support, bend)
    group = merge_sheets(ctx.points, ctx.outward, labels, eqs, eps, sigma, ctx.config.merge_angle, ctx.min_support,
                         bend)
    labels = np.where(labels >= 0, group[np.maximum(labels, 0)], -1)
    eqs = eqs[np.unique(group, return_index=True)[1]]
    eqs = _refit(ctx.points, labels, eqs, _interior(labels, ctx.idx, ctx.same), ctx.outward, noise, ctx.side)
    return _assign_local(ctx, labels, eqs, eps), eqs


def _settle(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Assignment, noise-adapted ε, splitting into connected pieces and minimum support, refits."""
    config = ctx.config
    k = len(eqs)
    labels = _assign_local(ctx, labels, eqs, eps)
    noise = _noise(ctx.points, ctx.outward, labels, eqs, ctx.side)
    eqs = _refit(ctx.points, labels, eqs, _interior(labels, ctx.idx, ctx.same), ctx.outward, noise, ctx.side)
    noise = _noise(ctx.points, ctx.outward, labels, eqs, ctx.side)
    # the labelled points lie within the ε they were assigned with: their MAD underestimates noise
    # as wide as ε, which a truncated Gaussian's median corrects
    cap = config.max_epsilon / config.noise_multiple
    sigma = truncated_sigma(np.abs(residuals(ctx.points, labels, eqs)[labels >= 0]), eps, cap)
    noise = dataclasses.replace(noise, position=max(noise.position, sigma))
    eps = float(np.clip(config.noise_multiple * noise.position, config.epsilon, config.max_epsilon))
    labels = _assign_local(ctx, _assign_free(ctx, labels, eqs, eps), eqs, eps)
    labels, eqs = _sheets(ctx, labels, eqs, eps, noise)
    k = len(eqs)
    labels = _split_pieces(ctx, labels)
    counts = np.bincount(labels[labels >= 0], minlength=k)
    cells = occupied_cells(ctx.points, labels, eqs, ctx.spacing, np.zeros(3))[0]
    area = np.bincount(cells, minlength=k) * ctx.spacing**2
    keep = (counts >= ctx.min_support) & (area >= config.min_area) & ~_redundant(
        ctx, labels, eqs, eps, config.redundant_fraction)
    labels = np.where((labels >= 0) & keep[np.maximum(labels, 0)], labels, -1)
    labels = _assign_local(ctx, labels, eqs, eps)
    labels, eqs = _compact(labels, eqs, keep)
    if not len(eqs):
        return labels, eqs, eps
    eqs = _refit(ctx.points, labels, eqs, _interior(labels, ctx.idx, ctx.same), ctx.outward, noise, ctx.side)
    return labels, eqs, eps
