"""Region growing on the k-NN graph into plane segments, and merging of near-coplanar segments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from polysim.util.deadline import Deadline, expired
from polysim.io.normals import knn, unit_vectors
from polysim.stages.planes.config import PlaneConfig
from polysim.stages.planes.fitting import (_compact, _components, _fit_like, fit_plane, _fit_system, _Gate, _is_curved,
                                           local_pca, _moments, _Noise, _noise, _normal_sums, _orient, _refit)
from polysim.stages.planes.sheets import two_sheets


@dataclass(frozen=True)
class _Context:
    """What every detection step reads: the normalised sample and its tolerances."""

    points: np.ndarray  # (m, 3) normalised detection sample
    normals: np.ndarray  # (m, 3) outward normals for growing: the cloud's or same-side PCA ones
    outward: np.ndarray  # (m, 3) the cloud's outward normals (same-side and assignment tests)
    flat: np.ndarray  # (m,) bool, low curvature
    idx: np.ndarray  # (m, k) k-NN of the sample
    tree: cKDTree  # of the sample
    same: np.ndarray  # (m, k) bool, the neighbour faces the same way (side normals within side_angle)
    spacing: float  # point spacing on the surface
    angle: _Gate  # normals within the tolerance θ
    side: _Gate  # normals within side_angle
    noise: _Noise  # first noise estimate: ε / noise_multiple and θ / noise_multiple
    min_support: int  # smallest support of a plane
    min_piece: int  # smallest connected piece of a plane's support
    config: PlaneConfig


def _principal(normals: np.ndarray) -> np.ndarray:
    """The mean direction of unit normals up to sign (principal axis of Σ n nᵀ), signed to agree
    with their sum: the same for oriented normals, still meaningful when some are flipped."""
    v = np.linalg.eigh(normals.T @ normals)[1][:, 2]
    return -v if v @ normals.sum(axis=0) < 0 else v


def _refine(pts: np.ndarray, normals: np.ndarray, flat: np.ndarray, n: np.ndarray, d: float,
            eps: float, gate: _Gate, noise: _Noise, rounds: int = 3) -> tuple[np.ndarray, float, np.ndarray]:
    """Alternate inlier selection and refits on positions and normals. Inliers lie within ε of the
    plane; flat ones also have their outward normal within θ of the inliers' mean normal (at first
    the plane normal ``n``): normals that all lean the same way still form one face, whose plane
    then follows the positions (``_fit_system``)."""
    mask = np.zeros(len(pts), dtype=bool)
    ref = n
    for _ in range(rounds):
        new = (np.abs(pts @ n - d) <= eps) & (gate.passes(normals @ ref) | ~flat)
        if new.sum() < 3:
            return n, d, new
        if np.array_equal(new, mask):
            break
        mask = new
        n, d = _fit_like(pts[mask], normals[mask], n, noise)
        ref = unit_vectors(gate.aligned(normals[mask], n).sum(axis=0, keepdims=True))[0]
    return n, d, mask


def _largest_piece(members: np.ndarray, idx: np.ndarray, size: int) -> np.ndarray:
    """The largest k-NN-connected subset of the sample indices ``members`` (of a sample of ``size``)."""
    inside = np.zeros(size, dtype=bool)
    inside[members] = True
    local = np.full(size, -1)
    local[members] = np.arange(len(members))
    nb = idx[members]
    keep = inside[nb]
    rows = np.repeat(np.arange(len(members)), nb.shape[1])[keep.ravel()]
    comp = _components(len(members), rows, local[nb[keep]])
    return members[comp == np.argmax(np.bincount(comp))]


def _two_flat_sheets(ctx: _Context, members: np.ndarray, eps: float) -> list[np.ndarray]:
    """``members`` (sample indices) as two parallel flat faces when ``two_sheets`` splits them, else
    []: a step between faces closer than the noise also looks like a bend to ``_is_curved``."""
    upper = two_sheets(ctx.points[members], ctx.normals[members], _principal(ctx.normals[members]),
                       ctx.noise.position, ctx.min_support, ctx.config.curved_fraction * eps)
    return [] if upper is None else [members[~upper], members[upper]]


def _segments_of_region(ctx: _Context, region: np.ndarray, eps: float,
                        rng: np.random.Generator) -> list[np.ndarray]:
    """Planar segments (sample indices) inside one grown region: the whole region when one plane
    fits it, else sequential RANSAC; curved pieces are rejected."""
    cfg = ctx.config
    pts, nrm, flat = ctx.points[region], ctx.normals[region], ctx.flat[region]
    n, d = _fit_like(pts, nrm, _principal(nrm), ctx.noise)
    n, d, mask = _refine(pts, nrm, flat, n, d, eps, ctx.angle, ctx.noise)
    if mask.mean() >= cfg.region_fraction:
        if not _is_curved(pts[mask & flat], n, d, eps, cfg.curved_fraction):
            return [region[mask]]
        sheets = _two_flat_sheets(ctx, region[mask], eps)
        if sheets:
            return sheets
    segments: list[np.ndarray] = []
    free = np.ones(len(region), dtype=bool)
    failures = 0
    while free.sum() >= ctx.min_support and failures < 3:
        cand = np.flatnonzero(free & flat)
        if len(cand) == 0:
            break
        hyp = rng.choice(cand, size=min(cfg.ransac_hypotheses, len(cand)), replace=False)
        hn, hd = nrm[hyp], np.einsum("ij,ij->i", nrm[hyp], pts[hyp])
        free_idx = np.flatnonzero(free)
        # score the hypotheses on a random subset: the ranking needs far fewer points than the fit
        probe = free_idx if len(free_idx) <= cfg.ransac_probe else rng.choice(free_idx, cfg.ransac_probe, replace=False)
        inl = (np.abs(pts[probe] @ hn.T - hd) <= eps) & (
            ctx.angle.passes(nrm[probe] @ hn.T) | ~flat[probe][:, None])
        best = int(np.argmax(inl.sum(axis=0)))
        fp, fn = pts[free], nrm[free]
        n, d, m = _refine(fp, fn, flat[free], hn[best], float(hd[best]), eps, ctx.angle, ctx.noise)
        members = np.flatnonzero(free)[m]
        if len(members) < ctx.min_support:
            failures += 1
            continue
        members = _largest_piece(region[members], ctx.idx, len(ctx.points))
        local = np.searchsorted(region, members)
        free[local] = False
        if len(members) < ctx.min_support:
            failures += 1
            continue
        found = [members]
        if _is_curved(ctx.points[members[ctx.flat[members]]], n, d, eps, cfg.curved_fraction):
            found = _two_flat_sheets(ctx, members, eps)
            if not found:
                failures += 1
                continue
        failures = 0
        segments.extend(found)
    return segments


def _merge(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, eqs: np.ndarray, eps: float,
           noise: _Noise, gate: _Gate, cfg: PlaneConfig) -> np.ndarray:
    """Group index per plane after merging near-coplanar, same-facing planes (transitively).

    Two planes (rows of ``eqs``, supports given by ``labels``) merge when their outward normals are
    within ``merge_angle`` and one plane fitted to both supports (positions and normals, as in
    ``_refit``) leaves each support's mean squared distance within ``(merge_distance · ε')²`` of its
    own plane's (ε' = min(ε, noise_multiple · σ_pos)) and lies within ``3 merge_distance ·
    sqrt(σ_nrm² + bias²)`` radians, plus three times the plane fit's own uncertainty, of each
    plane's normal.
    The test sees the whole supports, so narrow, far-apart strips of one face (a table's legs, a
    roof's eaves), whose separate position fits tilt by a degree or two, still merge; parallel
    faces ε apart do not, nor two perpendicular strips that a tilted plane would pass through."""
    k = len(eqs)
    count, mean, scatter = _moments(points, labels, k)
    nsum = _normal_sums(normals, labels, eqs, noise, gate)
    same_dir = _Gate(float(np.cos(np.radians(cfg.merge_angle))), gate.signed).passes(eqs[:, :3] @ eqs[:, :3].T)
    i, j = np.nonzero(np.triu(same_dir, 1) & (count[:, None] >= 3) & (count >= 3))
    if not len(i):
        return np.arange(k)
    ni, nj = count[i], count[j]
    m = (ni[:, None] * mean[i] + nj[:, None] * mean[j]) / (ni + nj)[:, None]
    di, dj = mean[i] - m, mean[j] - m
    joint = (scatter[i] + scatter[j] + ni[:, None, None] * np.einsum("pa,pb->pab", di, di)
             + nj[:, None, None] * np.einsum("pa,pb->pab", dj, dj))
    n = np.linalg.eigh(_fit_system(joint, nsum[i] + nsum[j], noise))[1][:, :, 0]
    own_n = eqs[:, :3]

    def quad(mat: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("pa,pab,pb->p", v, mat, v)

    # the tolerance follows the measured noise even where ε is held at its floor: on a clean scan,
    # parallel faces a floor-ε apart are distinct faces
    slack = (cfg.merge_distance * min(eps, cfg.noise_multiple * noise.position)) ** 2
    own_pos = np.linalg.eigvalsh(scatter)[:, 0] / np.maximum(count, 1)
    ok = ((quad(scatter[i], n) / ni + np.einsum("pa,pa->p", n, di) ** 2 <= own_pos[i] + slack)
          & (quad(scatter[j], n) / nj + np.einsum("pa,pa->p", n, dj) ** 2 <= own_pos[j] + slack))
    if np.isfinite(noise.normal):
        # the joint normal stays within a few normal-noise widths, and three times the fit's own
        # uncertainty, of both planes' normals
        used = np.trace(nsum, axis1=1, axis2=2)
        info = (np.linalg.eigvalsh(scatter)[:, 1] / noise.position**2
                + used / (noise.normal**2 + used * noise.bias**2))
        slack_n = (cfg.merge_distance * 3.0) ** 2 * (noise.normal**2 + noise.bias**2) + 9.0 / np.maximum(info, 1e-300)
        for a in (i, j):  # the two ends of every pair
            ok &= 1.0 - np.einsum("pa,pa->p", n, own_n[a]) ** 2 <= slack_n[a]
    return _components(k, i[ok], j[ok])


def _angle_spread(normals: np.ndarray, rows: np.ndarray, cols: np.ndarray, signed: bool) -> float:
    """Median angle (degrees) between the normals (or normal lines, unless ``signed``) at the two
    ends of the edges (rows, cols)."""
    if not len(rows):
        return 0.0
    cos = np.einsum("ij,ij->i", normals[rows], normals[cols])
    cos = cos if signed else np.abs(cos)
    return float(np.degrees(np.arccos(np.clip(np.median(cos), -1.0, 1.0))))


def _detection_context(spts: np.ndarray, side: np.ndarray, signed: bool, config: PlaneConfig) -> tuple[_Context, float]:
    """k-NN graph, same-side neighbourhoods, normals, flatness and tolerances of the sample.

    PCA runs on each point's same-side neighbours only (side normals within ``side_angle``), so the
    two faces of a thin plate or a thin leg do not blend into one crease-like neighbourhood. Growing
    then uses whichever normals are less noisy between neighbouring flat points: the cloud's own
    (scanner or mesh normals) or the same-side PCA ones. ``signed``: whether the signs of the
    normals can be trusted. Returns the context and ε.
    """
    tree = cKDTree(spts)
    dist, idx = knn(spts, min(config.k_neighbors + 1, len(spts)), tree=tree)
    dist, idx = dist[:, 1:], idx[:, 1:]  # the first neighbour is the point itself
    side_gate = _Gate(float(np.cos(np.radians(config.side_angle))), signed)
    same = side_gate.passes(np.einsum("ij,ikj->ik", side, side[idx]))
    pca, curvature, noise_var = local_pca(spts, idx, same)
    pca *= np.where(np.einsum("ij,ij->i", pca, side) < 0, -1.0, 1.0)[:, None]
    enough = same.sum(axis=1) >= min(config.min_side_neighbors, idx.shape[1])
    sigma = float(np.sqrt(np.median(noise_var[enough]))) if enough.any() else 0.0
    eps = float(np.clip(config.noise_multiple * sigma, config.epsilon, config.max_epsilon))
    curvature = np.where(enough, curvature, np.inf)
    flat = curvature <= max(config.curvature_floor, config.curvature_multiple * float(np.median(curvature[enough])))
    m = len(spts)
    rows = np.repeat(np.arange(m), idx.shape[1])
    cols = idx.ravel()
    pair = (flat[rows] & flat[cols] & same.ravel())
    spread_pca = _angle_spread(pca, rows[pair], cols[pair], signed)
    spread_side = _angle_spread(side, rows[pair], cols[pair], signed)
    normals, spread = (side, spread_side) if spread_side <= spread_pca else (pca, spread_pca)
    angle = float(np.clip(config.noise_multiple * spread, config.min_normal_angle, config.normal_angle))
    ctx = _Context(
        points=spts, normals=normals, outward=side, flat=flat, idx=idx, tree=tree, same=same,
        spacing=_spacing(dist), angle=_Gate(float(np.cos(np.radians(angle))), signed), side=side_gate,
        noise=_Noise(eps / config.noise_multiple, np.radians(angle) / config.noise_multiple),
        min_support=max(config.min_points, int(np.ceil(config.min_fraction * m))),
        min_piece=max(config.min_piece_points, int(np.ceil(config.min_piece_fraction * m))), config=config,
    )
    return ctx, eps


def _spacing(dist: np.ndarray) -> float:
    """Mean nearest-neighbour spacing of a surface sample from its (m, k) k-NN distances (self
    excluded), through the k-th distance: on a uniform 2-D sample of density ρ the k-th neighbour
    lies at ≈ sqrt(k / πρ) and the nearest at ≈ 0.5 / sqrt(ρ). Unlike the nearest distance this does
    not collapse when every point has a twin."""
    k = dist.shape[1]
    return 0.5 * float(np.sqrt(np.pi / k)) * float(np.median(dist[:, -1]))


#: At the time limit, region growing skips the regions holding less than this share of the points
#: of all regions (the long tail of small faces of a many-plane object).
DEADLINE_SHARE = 0.01


def _grow_segments(ctx: _Context, eps: float, rng: np.random.Generator,
                   deadline: Deadline | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Region growing = connected components of the accepted k-NN edges between flat, same-side
    points (normals within θ, each end within ε of the other's tangent plane), then the planar
    segments of each region of at least the minimum support, biggest region first, and the
    pieces: regions too small to be a plane alone (sample indices each). Once ``deadline`` has
    expired, regions holding less than ``DEADLINE_SHARE`` of the points of all regions are
    skipped: the long tail of small faces, not the faces that bound the object."""
    m = len(ctx.points)
    rows = np.repeat(np.arange(m), ctx.idx.shape[1])
    cols = ctx.idx.ravel()
    nr, nc = ctx.normals[rows], ctx.normals[cols]
    diff = ctx.points[cols] - ctx.points[rows]
    accept = (
        ctx.same.ravel() & ctx.flat[rows] & ctx.flat[cols]
        & ctx.angle.passes(np.einsum("ij,ij->i", nr, nc))
        & (np.abs(np.einsum("ij,ij->i", nr, diff)) <= eps)
        & (np.abs(np.einsum("ij,ij->i", nc, diff)) <= eps)
    )
    region = _components(m, rows[accept], cols[accept])
    region[~ctx.flat] = -1
    sizes = np.bincount(region[region >= 0], minlength=m)
    order = np.argsort(region, kind="stable")
    starts = np.searchsorted(region[order], np.arange(m + 1))
    big = np.flatnonzero(sizes >= ctx.min_support)
    segments: list[np.ndarray] = []
    tail = DEADLINE_SHARE * float(sizes[big].sum())
    for r in big[np.argsort(-sizes[big], kind="stable")]:  # loop over regions (few)
        if sizes[r] < tail and expired(deadline):
            return segments, []
        segments.extend(_segments_of_region(ctx, order[starts[r]:starts[r + 1]], eps, rng))
    # regions too small to be a plane alone may be pieces of one (the feet of a table's legs):
    # their points within ε of the plane through their centroid along their mean normal (a few
    # points fix no tilt) are kept for merging
    pieces: list[np.ndarray] = []
    small = np.flatnonzero((sizes >= ctx.min_piece) & (sizes < ctx.min_support))
    for r in small[np.argsort(-sizes[small], kind="stable")]:  # loop over small regions
        region = order[starts[r]:starts[r + 1]]
        n = _principal(ctx.normals[region])
        r_n = ctx.points[region] @ n
        inside = region[np.abs(r_n - r_n.mean()) <= eps]
        if len(inside) >= ctx.min_piece:
            pieces.append(inside)
    return segments, pieces


def _merged_planes(ctx: _Context, segments: list[np.ndarray], pieces: list[np.ndarray],
                   eps: float, narrow: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Sample labels and outward plane rows after merging near-coplanar segments and pieces. A
    plane needs a segment or at least two pieces: a lone piece is a speck (a flat-looking patch of
    a curved surface), several coplanar ones are a face seen in parts. ``narrow``: the first fit of
    each segment uses its normals too, not its positions alone (faces that may be as narrow as the
    noise, as the leftover pass finds; on a faceted curve the normals would make every facet fit)."""
    is_piece = np.r_[np.zeros(len(segments), dtype=bool), np.ones(len(pieces), dtype=bool)]
    segments = segments + pieces
    if not segments:
        return np.full(len(ctx.points), -1), np.zeros((0, 4))
    seg_eqs = np.zeros((len(segments), 4))
    labels = np.full(len(ctx.points), -1)
    for s, members in enumerate(segments):  # loop over segments (few)
        if narrow:  # a strip as narrow as the noise has no position tilt: its normals give it
            nrm, d = _fit_like(ctx.points[members], ctx.outward[members], ctx.outward[members].sum(axis=0), ctx.noise)
        else:
            nrm, d = _orient(*fit_plane(ctx.points[members]), ctx.outward[members])
        seg_eqs[s] = (*nrm, d)
        labels[members] = s
    noise = _noise(ctx.points, ctx.outward, labels, seg_eqs, ctx.side)
    seg_eqs = _refit(ctx.points, labels, seg_eqs, None, ctx.outward, noise, ctx.side)
    group = _merge(ctx.points, ctx.outward, labels, seg_eqs, eps, noise, ctx.side, ctx.config)
    labels = np.where(labels >= 0, group[np.maximum(labels, 0)], -1)
    eqs = _refit(ctx.points, labels, seg_eqs[np.unique(group, return_index=True)[1]], None, ctx.outward, noise,
                 ctx.side)
    keep = (np.bincount(group, ~is_piece) > 0) | (np.bincount(group, is_piece) >= 2)
    return _compact(labels, eqs, keep)
