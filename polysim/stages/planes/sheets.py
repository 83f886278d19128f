"""Parallel sheets closer than the noise: one plane fitted across two faces, two planes on one face.

When the noise is as wide as the gap between parallel, same-facing faces (a table's top side and
the legs' outer faces just inside it), region growing joins them into one blended plane; and a
noisy face's points can end up in two planes, each holding one side of the noise sheet. Both are
told apart by the offset of the points from the plane averaged over their neighbours *along* the
plane: averaging over m neighbours shrinks the noise by √m, so the offsets of a single face
collapse onto one value while two faces keep two clusters, as far apart as the faces.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtr

from polysim.geometry.frames import plane_basis
from polysim.stages.planes.fitting import _components, _is_curved

#: Neighbours along the plane whose offsets are averaged (count): the averaged noise is 1/√SMOOTH
#: of the point noise.
SMOOTH = 24

#: Two clusters of averaged offsets further apart than this many noise σ are two faces (their
#: single-face spread is about 2/√SMOOTH ≈ 0.4 σ) ...
SHEET_GAP = 1.5

#: ... when the mean normals of the two clusters are within this angle (degrees) ...
SHEET_ANGLE = 1.0

#: ... and the two clusters' own offsets leave less than this multiple of the squared residual
#: that one linear ramp of offsets over the plane leaves (a leaning face is such a ramp; a step
#: between faces is not, save where a strip as narrow as the smoothing blurs it).
SHEET_RAMP = 2.0


def truncated_sigma(abs_residuals: np.ndarray, cut: float, cap: float) -> float:
    """σ of zero-mean Gaussian noise from the |residuals| of the points kept within ``cut`` of
    their plane: the median of a truncated Gaussian is smaller than 0.6745 σ, so the plain MAD of
    such points underestimates noise as wide as the cut. Capped at ``cap`` when the kept residuals
    are about uniform (noise much wider than the cut)."""
    if not len(abs_residuals) or cut <= 0:
        return 0.0
    q = float(np.median(abs_residuals)) / cut
    if q >= 0.499:
        return cap
    lo, hi = 1e-3, 60.0  # x = cut / σ; g(x) = P(|r| < q·cut) - P(|r| < cut) / 2 rises through 0
    for _ in range(60):  # bisection on a monotone function (60 halvings)
        x = 0.5 * (lo + hi)
        g = (2 * ndtr(q * x) - 1) - 0.5 * (2 * ndtr(x) - 1)
        lo, hi = (x, hi) if g < 0 else (lo, x)
    return min(cut / (0.5 * (lo + hi)), cap)


def _smoothed(points: np.ndarray, normal: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets of ``points`` from the plane (n, d) and their mean over each point's ``SMOOTH``
    nearest neighbours along the plane."""
    r = points @ normal - d
    uv = points @ plane_basis(normal).T
    k = min(SMOOTH, len(points))
    _, idx = cKDTree(uv).query(uv, k)
    return r, r[idx.reshape(len(points), -1)].mean(axis=1)


def _otsu(values: np.ndarray, min_size: int) -> np.ndarray | None:
    """Mask of the upper class of the two-class split of ``values`` with the largest between-class
    variance, both classes at least ``min_size``; None when no such split exists."""
    n = len(values)
    if n < 2 * min_size:
        return None
    order = np.argsort(values, kind="stable")
    v = values[order]
    c = np.cumsum(v)
    left = np.arange(1, n)
    between = (c[:-1] - left * c[-1] / n) ** 2 / (left * (n - left))
    between[(left < min_size) | (n - left < min_size)] = -1.0
    cut = int(np.argmax(between))
    if between[cut] < 0:
        return None
    upper = np.zeros(n, dtype=bool)
    upper[order[cut + 1:]] = True
    return upper


def _mean_direction(normals: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Mean of the point normals (flipped towards ``ref``, as estimated ones may be), or ``ref``."""
    total = (normals * np.where(normals @ ref < 0, -1.0, 1.0)[:, None]).sum(axis=0)
    size = float(np.linalg.norm(total))
    return total / size if size > 0 else ref


def two_sheets(points: np.ndarray, normals: np.ndarray, ref: np.ndarray, sigma: float, min_size: int,
               bend: float) -> np.ndarray | None:
    """Mask of the points of the second of two parallel faces among ``points``, or None when they
    are one face: the split of their smoothed offsets along the mean of their outward ``normals``
    (about ``ref``) whose two sides' mean offsets differ by more than ``SHEET_GAP`` σ, each side at
    least ``min_size``, their mean normals parallel, their offsets two steps rather than one ramp,
    and neither side bent (a quadratic height field explaining an RMS above ``bend``: the middle
    and the ends of one bent face also split their offsets). The direction comes from the normals
    because a plane fitted to the positions of two faces tilts to hide the step between them."""
    if len(points) < 2 * min_size:
        return None
    normal = _mean_direction(normals, ref)
    r, s = _smoothed(points, normal, float(np.mean(points @ normal)))
    upper = _otsu(s, min_size)
    if upper is None or r[upper].mean() - r[~upper].mean() <= SHEET_GAP * sigma:
        return None
    # the two sides of a bend face different ways; two parallel faces do not
    if _mean_direction(normals[upper], normal) @ _mean_direction(normals[~upper], normal) < np.cos(
            np.radians(SHEET_ANGLE)):
        return None
    # normals that all lean (estimated ones on a small face) make one face look like a ramp of
    # offsets: two constant offsets must explain the smoothed ones better than one ramp does
    uv = points @ plane_basis(normal).T
    design = np.c_[np.ones(len(s)), uv]
    ramp = float(np.mean((s - design @ np.linalg.lstsq(design, s, rcond=None)[0]) ** 2))
    step = float(np.var(s[upper]) * upper.sum() + np.var(s[~upper]) * (~upper).sum()) / len(s)
    if step >= SHEET_RAMP * ramp:
        return None
    for part in (upper, ~upper):
        if _is_curved(points[part], normal, float(np.mean(points[part] @ normal)), bend, 1.0):
            return None
    return upper


def split_blended(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, eqs: np.ndarray, sigma: float,
                  min_size: int, bend: float) -> tuple[np.ndarray, np.ndarray]:
    """Every plane whose support holds two parallel faces (``two_sheets``) split in two, each part
    keeping the plane's normal (a narrow face's positions fix no tilt) at its own mean offset; the
    new planes are appended (labels and rows)."""
    labels = labels.copy()
    rows = list(eqs)
    for p in range(len(eqs)):  # loop over planes (few)
        members = np.flatnonzero(labels == p)
        upper = two_sheets(points[members], normals[members], eqs[p, :3], sigma, min_size, bend)
        if upper is None:
            continue
        n = eqs[p, :3]
        rows[p] = np.r_[n, float(np.mean(points[members[~upper]] @ n))]
        rows.append(np.r_[n, float(np.mean(points[members[upper]] @ n))])
        labels[members[upper]] = len(rows) - 1
    return labels, np.array(rows).reshape(-1, 4)


def merge_sheets(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, eqs: np.ndarray, eps: float, sigma: float,
                 angle: float, min_size: int, bend: float) -> np.ndarray:
    """Group index per plane after joining parallel planes facing the same way (outward normals
    within ``angle`` degrees, signs compared even when the cloud's are not trusted, so the two
    sides of a thin plate never join; each plane within ``eps`` of the other's centroid) whose
    pooled points are one face by ``two_sheets``: the two sides of one noisy face, which a
    distance test alone keeps apart."""
    k = len(eqs)
    use = labels >= 0
    count = np.bincount(labels[use], minlength=k)
    centroid = np.stack([np.bincount(labels[use], points[use, a], minlength=k) for a in range(3)],
                        axis=1) / np.maximum(count, 1)[:, None]
    near = np.abs(centroid @ eqs[:, :3].T - eqs[:, 3][None, :])  # [i, j]: centroid of i to plane j
    same = eqs[:, :3] @ eqs[:, :3].T >= np.cos(np.radians(angle))
    i, j = np.nonzero(np.triu(same & (near <= eps) & (near.T <= eps), 1) & (count[:, None] > 0) & (count > 0))
    ok = np.zeros(len(i), dtype=bool)
    for e, (a, b) in enumerate(zip(i, j)):  # loop over candidate pairs (few)
        pooled = (labels == a) | (labels == b)
        ok[e] = two_sheets(points[pooled], normals[pooled], eqs[a, :3], sigma, min_size, bend) is None
    return _components(k, i[ok], j[ok])
