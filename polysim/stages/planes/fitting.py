"""Plane fits weighted by the measured noise of positions and normals, and per-plane statistics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from polysim.geometry.frames import plane_basis


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through ``points``: unit normal n (sign arbitrary) and offset d = n·c."""
    c = points.mean(axis=0)
    q = points - c
    w, v = np.linalg.eigh(q.T @ q)
    n = v[:, 0]
    return n, float(n @ c)


def local_pca(points: np.ndarray, idx: np.ndarray,
              use: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of each point's neighbourhood (itself + ``idx``, or only the neighbours where the (m, k)
    bool ``use`` holds): unit normals (unoriented), surface variation λ0/(λ0+λ1+λ2) and the noise
    variance along the normal (λ0 corrected for the three fitted degrees of freedom)."""
    nb = np.concatenate([points[:, None, :], points[idx]], axis=1)
    w = np.ones(nb.shape[:2]) if use is None else np.concatenate([np.ones((len(idx), 1)), use], axis=1)
    count = w.sum(axis=1)
    mean = np.einsum("nk,nki->ni", w, nb) / count[:, None]
    q = (nb - mean[:, None, :]) * np.sqrt(w)[..., None]
    cov = np.einsum("nki,nkj->nij", q, q) / count[:, None, None]
    w, v = np.linalg.eigh(cov)
    w = np.maximum(w, 0.0)
    total = w.sum(axis=1)
    curvature = np.divide(w[:, 0], total, out=np.zeros(len(w)), where=total > 0)
    return v[:, :, 0], curvature, w[:, 0] * count / np.maximum(count - 3, 1)


def _is_curved(pts: np.ndarray, n: np.ndarray, d: float, eps: float, frac: float) -> bool:
    """True when a quadratic height field over the plane explains clearly more than the plane:
    the mark of a strip cut out of a curved surface rather than a flat face. Region growing calls
    it on flat points only, since crease points within ε of the plane would look like a bend."""
    if len(pts) < 12:
        return False
    uv = (pts - pts.mean(axis=0)) @ plane_basis(n).T
    uv /= max(float(np.abs(uv).max()), 1e-300)
    r = pts @ n - d
    a, b = uv[:, 0], uv[:, 1]
    design = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], axis=1)
    coef, *_ = np.linalg.lstsq(design, r, rcond=None)
    lin = r - design[:, :3] @ np.linalg.lstsq(design[:, :3], r, rcond=None)[0]
    quad = r - design @ coef
    explained = float(np.mean(lin**2) - np.mean(quad**2))
    return explained > (frac * eps) ** 2


def _orient(n: np.ndarray, d: float, normals: np.ndarray) -> tuple[np.ndarray, float]:
    """Flip (n, d) so that n agrees on average with the oriented point normals of its support."""
    if normals is not None and len(normals) and float((normals @ n).sum()) < 0:
        return -n, -d
    return n, d


def _components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Connected-component label of each of ``n`` nodes of the undirected graph with edges (i, j)."""
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


@dataclass(frozen=True)
class _Gate:
    """Do two unit normals agree: dot product at least ``cos``, or with ``signed`` False its
    absolute value (normals whose orientation cannot be trusted, such as estimated ones, which
    flip on thin plates and acute wedges)."""

    cos: float
    signed: bool = True

    def passes(self, dots: np.ndarray) -> np.ndarray:
        return (dots if self.signed else np.abs(dots)) >= self.cos

    def aligned(self, normals: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """``normals`` flipped towards ``ref`` when signs carry no information."""
        return normals if self.signed else normals * np.where(normals @ ref < 0, -1.0, 1.0)[:, None]


def _fit_like(points: np.ndarray, normals: np.ndarray, ref: np.ndarray, noise: _Noise) -> tuple[np.ndarray, float]:
    """Plane through ``points`` fitted on positions and outward ``normals`` weighted by ``noise``
    (see ``_fit_system``), its normal's sign chosen to agree with the reference direction ``ref``."""
    c = points.mean(axis=0)
    q = points - c
    n = np.linalg.eigh(_fit_system(q.T @ q, normals.T @ normals, noise))[1][:, 0]
    n = -n if n @ ref < 0 else n
    return n, float(n @ c)


def _outer_sums(vectors: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """(k, 3, 3) sum of v vᵀ over the vectors of each label (labels in 0..k-1), by bincount."""
    out = np.zeros((k, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            out[:, a, b] = out[:, b, a] = np.bincount(labels, vectors[:, a] * vectors[:, b], minlength=k)
    return out


def _moments(points: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per label 0..k-1 (points with label -1 are ignored): count (k,), mean (k, 3) and centred
    scatter matrix (k, 3, 3), by bincount, so no loop over points."""
    use = labels >= 0
    lab, pts = labels[use], points[use]
    count = np.bincount(lab, minlength=k).astype(float)
    sums = np.stack([np.bincount(lab, pts[:, a], minlength=k) for a in range(3)], axis=1)
    mean = sums / np.maximum(count, 1)[:, None]
    return count, mean, _outer_sums(pts - mean[lab], lab, k)


_CONDITIONED = np.radians(0.5)  # a position fit this sure of its normal can reveal normals' bias


# normals that scatter (estimated ones) also lean: their bias is taken as at least this fraction
# of their per-point scatter; exact normals (mesh samples) scatter by nothing and are not doubted
_BIAS_PER_SCATTER = 0.5


# a plane's own normals are taken as biased only when its position fit is surer than the
# disagreement by this factor (the fit's nominal error ignores noise along the face, which on a
# face a few noise widths wide inflates it severalfold)
_POSITION_MARGIN = 5.0


@dataclass(frozen=True)
class _Noise:
    """Noise of the labelled points around their planes: σ of the distances (length), σ of each
    tangential component of a point normal's deviation from the plane normal (radians), and the
    systematic angle between a plane's mean point normal and its position fit (radians; normals
    estimated with wide neighbourhoods lean towards the neighbouring faces)."""

    position: float
    normal: float
    bias: float = 0.0


def _noise(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, eqs: np.ndarray, gate: _Gate) -> _Noise:
    """Robust (median-based) noise levels of positions and normals around the planes.

    The bias is the median, over planes whose position fit pins the normal to within
    ``_CONDITIONED`` radians, of the angle between that fit and the mean normal (of the normals
    that pass ``gate``) in excess of both estimates' random errors; 0
    when no plane is that well conditioned."""
    sel = labels >= 0
    if not sel.any():
        return _Noise(1.0, np.inf)
    cos = np.einsum("ij,ij->i", normals[sel], eqs[labels[sel], :3])
    # |t|² of a 2-D Gaussian deviation with per-axis σ has median 2 ln 2 · σ²
    sigma_n = max(np.sqrt(float(np.median(np.maximum(1.0 - cos**2, 0.0))) / (2.0 * np.log(2.0))), 1e-4)
    sigma_p = max(robust_sigma(residuals(points, labels, eqs)[sel]), 1e-9)
    k = len(eqs)
    count, _, scatter = _moments(points, labels, k)
    nsum = _normal_sums(normals, labels, eqs, _Noise(sigma_p, sigma_n), gate)
    w, v = np.linalg.eigh(scatter)
    n_pos = v[:, :, 0]
    n_nrm = np.linalg.eigh(nsum)[1][:, :, 2]
    used = np.trace(nsum, axis1=1, axis2=2)
    se_pos = sigma_p / np.sqrt(np.maximum(w[:, 1], 1e-300))
    ok = (count >= 3) & (used >= 3) & (se_pos <= _CONDITIONED)
    if not ok.any():
        return _Noise(sigma_p, sigma_n, _BIAS_PER_SCATTER * sigma_n)
    delta2 = 1.0 - np.einsum("ij,ij->i", n_pos[ok], n_nrm[ok]) ** 2
    excess = np.maximum(delta2 - se_pos[ok] ** 2 - sigma_n**2 / used[ok], 0.0)
    return _Noise(sigma_p, sigma_n, max(float(np.sqrt(np.median(excess))), _BIAS_PER_SCATTER * sigma_n))


def _normal_sums(normals: np.ndarray | None, labels: np.ndarray, eqs: np.ndarray, noise: _Noise | None,
                 gate: _Gate) -> np.ndarray:
    """(k, 3, 3) Σ n_i n_iᵀ per plane over the labelled points whose outward normal n_i lies within
    ``gate`` of the plane normal and within ``max(3 σ_nrm, 1°)`` of the mean direction of those
    normals. Zero without normals.

    The second test drops the normals of another face (points of a 27° slope next to a plinth's top)
    without hiding a bias: it is centred on the normals' own mean, not on the current plane, so
    normals that all lean still count and ``_fit_system`` can see the lean."""
    k = len(eqs)
    if normals is None or noise is None or not np.isfinite(noise.normal):
        return np.zeros((k, 3, 3))
    sel = labels >= 0
    lab, nrm = labels[sel], normals[sel]
    good = gate.passes(np.einsum("ij,ij->i", nrm, eqs[lab, :3]))
    sums = _outer_sums(nrm[good], lab[good], k)
    mean = np.linalg.eigh(sums)[1][:, :, 2]
    cos = np.abs(np.einsum("ij,ij->i", nrm, mean[lab]))
    good &= 1.0 - cos**2 <= max(3.0 * noise.normal, np.radians(1.0)) ** 2
    return _outer_sums(nrm[good], lab[good], k)


def _fit_system(scatter: np.ndarray, normal_sums: np.ndarray, noise: _Noise | None) -> np.ndarray:
    """The matrices whose smallest eigenvectors are the plane normals minimising
    ``Σ (n·x - d)²/σ_pos² + Σ |n × n_i|² · w`` (see ``_refit``), for stacks (..., 3, 3) of centred
    position scatters and normal sums.

    The per-normal weight is ``w = 1/(σ_nrm² + N·b²)``, so N normals never count for more than their
    bias b allows. b is the cloud's bias, or this plane's own when its mean normal and its position
    fit disagree by more than ``_POSITION_MARGIN`` times the position fit's nominal error (and three
    times the normals'): a face whose normals all lean then follows its positions, while a narrow
    face, whose position fit is loose, keeps its normals."""
    if noise is None or not np.isfinite(noise.normal):
        return scatter
    used = np.trace(normal_sums, axis1=-2, axis2=-1)
    w, v = np.linalg.eigh(scatter)
    n_pos = v[..., :, 0]
    n_nrm = np.linalg.eigh(normal_sums)[1][..., :, 2]
    delta2 = np.maximum(1.0 - np.einsum("...i,...i->...", n_pos, n_nrm) ** 2, 0.0)
    # the spread across the face, less the noise's own share of it, is what pins the tilt: a strip
    # as narrow as the noise (a thin plate's edge) pins none
    random2 = (_POSITION_MARGIN**2 * noise.position**2 / np.maximum(w[..., 1] - w[..., 0], 1e-300)
               + 9.0 * noise.normal**2 / np.maximum(used, 1.0))
    bias2 = np.where(delta2 > random2, np.maximum(delta2, noise.bias**2), noise.bias**2)
    weight = 1.0 / (noise.normal**2 + used * bias2)
    return scatter / noise.position**2 - normal_sums * weight[..., None, None]


def _refit(points: np.ndarray, labels: np.ndarray, old: np.ndarray, interior: np.ndarray | None = None,
           normals: np.ndarray | None = None, noise: _Noise | None = None, gate: _Gate = _Gate(1.0)) -> np.ndarray:
    """Refit of each plane on its labelled points, keeping the orientation of ``old``.

    Without ``normals`` this is least squares on the positions. With the points' outward normals
    and their ``noise``, the normal n minimises ``Σ (n·x - d)²/σ_pos² + w Σ |n × n_i|²``: the
    positions and the normals, each weighted by its own noise (and the normals' bias, see
    ``_fit_system``). On a narrow face (a 0.05-tall plate
    edge) the positions barely fix the tilt about the long axis while good normals do; with noisy
    normals the positions dominate. Normals far from the current plane are left out of the normal
    term (``_normal_sums``).

    ``interior`` (bool per point) restricts the position term to points away from their plane's
    border: the border mixes in points of the neighbouring face that noise pushed closer to this
    plane, which would bias the offset and tilt. Planes with too few interior points use all theirs.
    """
    eqs = old.copy()
    k = len(old)
    use = labels >= 0
    if interior is not None:
        enough = np.bincount(labels[use & interior], minlength=k) >= 3
        use &= interior | ~enough[np.maximum(labels, 0)]
    count, mean, scatter = _moments(points, np.where(use, labels, -1), k)
    ok = count >= 3
    system = _fit_system(scatter, _normal_sums(normals, labels, old, noise, gate), noise)
    n = np.linalg.eigh(system[ok])[1][:, :, 0]
    n *= np.where(np.einsum("ij,ij->i", n, old[ok, :3]) < 0, -1.0, 1.0)[:, None]
    eqs[ok, :3] = n
    eqs[ok, 3] = np.einsum("ij,ij->i", n, mean[ok])
    return eqs


def _interior(labels: np.ndarray, neighbours: np.ndarray, same: np.ndarray) -> np.ndarray:
    """True for labelled points whose same-facing neighbours (``same`` (n, k) bool) all carry the
    same label. Neighbours on a perpendicular face or the far side of a plate do not count: they
    could never have joined this plane, and counting them would shrink a narrow face (a table
    leg's side) to a line whose tilt the fit cannot see."""
    return (labels >= 0) & ((labels[neighbours] == labels[:, None]) | ~same).all(axis=1)


def occupied_cells(points: np.ndarray, labels: np.ndarray, eqs: np.ndarray, cell: float,
                   anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells of side ``cell`` on each plane (axes from ``plane_basis``, origin at ``anchor``)
    holding at least one of its labelled points: (plane (c,), integer cell coordinates (c, 2))."""
    sel = labels >= 0
    if not sel.any():
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64)
    lab = labels[sel]
    basis = np.stack([plane_basis(e[:3]) for e in eqs])  # (k, 2, 3)
    uv = np.floor(np.einsum("nij,nj->ni", basis[lab], points[sel] - anchor) / cell).astype(np.int64)
    lo = uv.min(axis=0)
    span = uv.max(axis=0) - lo + 1
    # one int64 key per (plane, u, v): a 1-D unique sorts far faster than rows
    keys = np.unique((lab * span[0] + (uv[:, 0] - lo[0])) * span[1] + (uv[:, 1] - lo[1]))
    plane, rest = np.divmod(keys, span[0] * span[1])
    u, v = np.divmod(rest, span[1])
    return plane, np.stack([u + lo[0], v + lo[1]], axis=1)


def residuals(points: np.ndarray, labels: np.ndarray, eqs: np.ndarray) -> np.ndarray:
    """Signed distance of every labelled point to its plane (0 for unlabelled points)."""
    lab = np.maximum(labels, 0)
    r = np.einsum("ij,ij->i", points, eqs[lab, :3]) - eqs[lab, 3]
    return np.where(labels >= 0, r, 0.0)


def robust_sigma(residuals: np.ndarray) -> float:
    """Noise level from residuals: 1.4826 · median |r| (the MAD of a zero-centred sample)."""
    return 1.4826 * float(np.median(np.abs(residuals))) if len(residuals) else 0.0


def _compact(labels: np.ndarray, eqs: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop planes not in ``keep``, renumber by decreasing support, relabel points."""
    counts = np.bincount(labels[labels >= 0], minlength=len(eqs))
    kept = np.flatnonzero(keep & (counts > 0))
    kept = kept[np.argsort(-counts[kept], kind="stable")]
    remap = np.full(len(eqs) + 1, -1)
    remap[kept] = np.arange(len(kept))
    return remap[labels], eqs[kept]
