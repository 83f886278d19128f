"""Plane extraction (paper §3.1): fitted planes and a plane label per input point.

The paper segments with a neural network, DBSCAN and RANSAC per cluster. No such network exists
here, so planes are found by region growing on the k-NN graph instead (seeded by low-curvature
points, edges accepted by normal angle and distance to the tangent plane), a fit or RANSAC per grown
region (curved regions are recognised and left unassigned), merging of near-coplanar segments and of
small coplanar pieces, local reassignment of every point to its best nearby plane within ε,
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

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from polysim.geometry.cloud import PointCloud
from polysim.geometry.frames import plane_basis
from polysim.errors import PolysimError
from polysim.io.normals import estimate_normals, knn, orient_normals, unit_vectors


@dataclass(frozen=True)
class Planes:
    """Planes fitted to a cloud.

    Attributes:
        equations: (k, 4) rows ``nx ny nz d``; ``n`` is a unit normal pointing out of the solid and
            the plane is ``n·x = d`` (the solid side is ``n·x <= d``).
        labels: (n,) int64, the plane index of each input point, -1 for outliers.
    """

    equations: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.equations)


@dataclass(frozen=True)
class PlaneConfig:
    """Parameters of :func:`extract_planes`. Lengths are fractions of the bounding-box diagonal D
    unless said otherwise, so results do not depend on the input's units or position.

    Attributes:
        k_neighbors: size of the k-NN graph used for normals, curvature and region growing (count).
        max_detect_points: detection runs on a random subsample of at most this many points; all
            points are then assigned to the planes found (count).
        epsilon: floor of the inlier tolerance ε (fraction of D). The tolerance used is
            ``clip(noise_multiple · σ, epsilon, max_epsilon)`` with σ the robust (MAD) residual of the
            points around their planes, so it follows the noise of the scan.
        noise_multiple: ε as a multiple of the estimated noise σ (dimensionless; 3 keeps ~99 % of
            Gaussian noise).
        max_epsilon: cap of ε (fraction of D); the authors' 0.02 on a unit cube is 0.0115 D.
        normal_angle: cap of the normal tolerance θ (degrees): the maximal angle between
            neighbouring normals in region growing and between a flat point's normal and its plane.
            θ is ``clip(noise_multiple · median angle between neighbouring flat normals,
            min_normal_angle, normal_angle)``, so clean scans separate faces meeting at small
            dihedral angles while noisy ones still grow.
        min_normal_angle: floor of θ (degrees).
        curvature_multiple: a point seeds region growing when its surface variation
            λ0/(λ0+λ1+λ2) is at most ``max(curvature_floor, curvature_multiple · median)``
            (dimensionless; the median is the flat-surface noise level on piecewise-planar objects).
        curvature_floor: see ``curvature_multiple`` (dimensionless surface variation).
        region_fraction: a grown region is one plane when at least this fraction of it lies within
            ε of its least-squares plane; otherwise RANSAC looks for planes inside it (fraction).
        ransac_hypotheses: plane hypotheses (point + its normal) per RANSAC round (count).
        ransac_probe: hypotheses are scored on a random subset of at most this many points of the
            region (count); the winner is then refined on all of them.
        curved_fraction: a segment is curved (rejected) when a quadratic height field explains a
            residual RMS above ``curved_fraction · ε`` that the plane does not (dimensionless).
        merge_angle: two segments merge when their outward normals differ by less than this
            (degrees) and one plane fitted to both raises neither one's RMS residual by more than
            ``merge_distance · ε`` (in quadrature).
        merge_distance: see ``merge_angle`` (multiple of ε; ε is 3σ of the noise, so 0.35 lets the
            joint plane add about one noise σ).
        min_points: minimum support of a plane, as an absolute count; the bound used is
            ``max(min_points, min_fraction · n_detect)`` (count).
        min_fraction: see ``min_points`` (fraction of the detection sample's size).
        min_piece_points: minimum size of each connected piece of a plane's support, as an
            absolute count; the bound used is ``max(min_piece_points, min_piece_fraction ·
            n_detect)``. Lower than the plane's minimum support, so a face made of several small
            pieces (the feet of four table legs) survives while stray specks do not (count).
        min_piece_fraction: see ``min_piece_points`` (fraction of the detection sample's size).
        min_area: minimum area covered by a plane's support (fraction of D²), measured on an
            occupancy grid with cell size the point spacing (estimated from the distance to the
            k-th neighbour, so duplicated points do not shrink it to zero).
        redundant_fraction: a plane is dropped when more than this fraction of its points also lie
            within ε of another plane found among their neighbours (fraction): such a plane was fitted
            across a corner of real faces. A face narrower than 2ε / redundant_fraction cannot be
            told from that and is dropped too.
        assign_neighbors: number of nearest detection-sample points whose planes a point may join
            in the final assignment (count).
        side_angle: two points face the same way when their outward normals (the cloud's, or
            estimated and oriented ones) are within this angle (degrees). Only same-facing
            neighbours enter a point's PCA and region growing, and a point only joins a plane whose
            outward normal is within this angle of its own (degrees; below 90 so that perpendicular
            faces at a crease and the two sides of a thin plate stay apart).
        min_side_neighbors: a point with fewer same-facing neighbours among its k has no
            trustworthy PCA and does not seed region growing (count).
        trust_orientation: whether the side tests use the signs of the normals (True) or only
            their lines (False). None (default) trusts the normals a cloud carries unless its
            ``meta["normals"]`` says ``"estimated"``: estimated normals flip on thin plates and
            acute wedges, where a signed test would split one face into two opposite planes.
        use_file_groups: when True and the cloud carries ``plane_labels`` (vg/bvg files), use the
            file's plane groups instead of detecting planes: each group is refitted by least squares,
            near-coplanar groups are merged as above and the file's labels are kept.
    """

    k_neighbors: int = 12
    max_detect_points: int = 40_000
    epsilon: float = 0.004
    noise_multiple: float = 3.0
    max_epsilon: float = 0.02
    normal_angle: float = 20.0
    min_normal_angle: float = 3.0
    curvature_multiple: float = 3.0
    curvature_floor: float = 0.002
    region_fraction: float = 0.9
    ransac_hypotheses: int = 64
    ransac_probe: int = 4096
    curved_fraction: float = 0.2
    merge_angle: float = 5.0
    merge_distance: float = 0.35
    min_points: int = 30
    min_fraction: float = 0.001
    min_piece_points: int = 8
    min_piece_fraction: float = 0.0002
    min_area: float = 1e-4
    redundant_fraction: float = 0.7
    assign_neighbors: int = 8
    side_angle: float = 45.0
    min_side_neighbors: int = 4
    trust_orientation: bool | None = None
    use_file_groups: bool = True

    def __post_init__(self) -> None:
        if self.k_neighbors < 3 or self.max_detect_points < 100 or self.assign_neighbors < 1:
            raise PolysimError("PlaneConfig: k_neighbors >= 3, assign_neighbors >= 1 and max_detect_points >= 100 needed")
        if not 0 < self.epsilon <= self.max_epsilon:
            raise PolysimError("PlaneConfig: need 0 < epsilon <= max_epsilon")
        if not 0 < self.min_normal_angle <= self.normal_angle < 90 or not 0 <= self.merge_angle < 90:
            raise PolysimError("PlaneConfig: angles must be in degrees within (0, 90)")


# ----------------------------------------------------------------------------- small geometry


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


def _orient(n: np.ndarray, d: float, normals: np.ndarray) -> tuple[np.ndarray, float]:
    """Flip (n, d) so that n agrees on average with the oriented point normals of its support."""
    if normals is not None and len(normals) and float((normals @ n).sum()) < 0:
        return -n, -d
    return n, d


def _components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Connected-component label of each of ``n`` nodes of the undirected graph with edges (i, j)."""
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


# ----------------------------------------------------------------------------- segment fitting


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


def _is_curved(pts: np.ndarray, n: np.ndarray, d: float, eps: float, frac: float) -> bool:
    """True when a quadratic height field over the plane explains clearly more than the plane:
    the mark of a strip cut out of a curved surface rather than a flat face. Called on flat points
    only, since crease points within ε of the plane would look like a bend."""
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


def _principal(normals: np.ndarray) -> np.ndarray:
    """The mean direction of unit normals up to sign (principal axis of Σ n nᵀ), signed to agree
    with their sum: the same for oriented normals, still meaningful when some are flipped."""
    v = np.linalg.eigh(normals.T @ normals)[1][:, 2]
    return -v if v @ normals.sum(axis=0) < 0 else v


def _fit_like(points: np.ndarray, normals: np.ndarray, ref: np.ndarray, noise: _Noise) -> tuple[np.ndarray, float]:
    """Plane through ``points`` fitted on positions and outward ``normals`` weighted by ``noise``
    (see ``_fit_system``), its normal's sign chosen to agree with the reference direction ``ref``."""
    c = points.mean(axis=0)
    q = points - c
    n = np.linalg.eigh(_fit_system(q.T @ q, normals.T @ normals, noise))[1][:, 0]
    n = -n if n @ ref < 0 else n
    return n, float(n @ c)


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


def _segments_of_region(ctx: _Context, region: np.ndarray, eps: float,
                        rng: np.random.Generator) -> list[np.ndarray]:
    """Planar segments (sample indices) inside one grown region: the whole region when one plane
    fits it, else sequential RANSAC; curved pieces are rejected."""
    cfg = ctx.config
    pts, nrm, flat = ctx.points[region], ctx.normals[region], ctx.flat[region]
    n, d = _fit_like(pts, nrm, _principal(nrm), ctx.noise)
    n, d, mask = _refine(pts, nrm, flat, n, d, eps, ctx.angle, ctx.noise)
    if mask.mean() >= cfg.region_fraction and not _is_curved(pts[mask & flat], n, d, eps, cfg.curved_fraction):
        return [region[mask]]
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
        if len(members) < ctx.min_support or _is_curved(ctx.points[members[ctx.flat[members]]], n, d, eps, cfg.curved_fraction):
            failures += 1
            continue
        failures = 0
        segments.append(members)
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


# ----------------------------------------------------------------------------- assignment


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
    random2 = (_POSITION_MARGIN**2 * noise.position**2 / np.maximum(w[..., 1], 1e-300)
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


def _compact(labels: np.ndarray, eqs: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop planes not in ``keep``, renumber by decreasing support, relabel points."""
    counts = np.bincount(labels[labels >= 0], minlength=len(eqs))
    kept = np.flatnonzero(keep & (counts > 0))
    kept = kept[np.argsort(-counts[kept], kind="stable")]
    remap = np.full(len(eqs) + 1, -1)
    remap[kept] = np.arange(len(kept))
    return remap[labels], eqs[kept]


# ----------------------------------------------------------------------------- public API


def match_planes(true_eqs: np.ndarray, true_centroids: np.ndarray, found_eqs: np.ndarray,
                 diagonal: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compare found planes with reference planes (for tests and benchmarks).

    For each reference plane: the index of the found plane nearest in angle and offset, the angle
    between their oriented normals (degrees) and the found plane's distance from the reference
    face's centroid (fraction of ``diagonal``; measured at the centroid so that a small tilt of a
    face far from the origin does not count as an offset).
    """
    if len(found_eqs) == 0:
        k = len(true_eqs)
        return np.full(k, -1), np.full(k, 180.0), np.full(k, np.inf)
    ang = np.degrees(np.arccos(np.clip(true_eqs[:, :3] @ found_eqs[:, :3].T, -1.0, 1.0)))
    off = np.abs(true_centroids @ found_eqs[:, :3].T - found_eqs[:, 3]) / diagonal
    best = np.argmin(ang + 1000.0 * off, axis=1)
    rows = np.arange(len(true_eqs))
    return best, ang[rows, best], off[rows, best]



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


def _signed(cloud: PointCloud, config: PlaneConfig) -> bool:
    """Whether the signs of the cloud's normals are trusted (``PlaneConfig.trust_orientation``)."""
    if config.trust_orientation is not None:
        return config.trust_orientation
    return cloud.normals is not None and cloud.meta.get("normals") != "estimated"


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


def _grow_segments(ctx: _Context, eps: float, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Region growing = connected components of the accepted k-NN edges between flat, same-side
    points (normals within θ, each end within ε of the other's tangent plane), then the planar
    segments of each region of at least the minimum support, biggest region first, and the
    pieces: regions too small to be a plane alone (sample indices each)."""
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
    for r in big[np.argsort(-sizes[big], kind="stable")]:  # loop over regions (few)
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
                   eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample labels and outward plane rows after merging near-coplanar segments and pieces. A
    plane needs a segment or at least two pieces: a lone piece is a speck (a flat-looking patch of
    a curved surface), several coplanar ones are a face seen in parts."""
    is_piece = np.r_[np.zeros(len(segments), dtype=bool), np.ones(len(pieces), dtype=bool)]
    segments = segments + pieces
    if not segments:
        return np.full(len(ctx.points), -1), np.zeros((0, 4))
    seg_eqs = np.zeros((len(segments), 4))
    labels = np.full(len(ctx.points), -1)
    for s, members in enumerate(segments):  # loop over segments (few)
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


def _settle(ctx: _Context, labels: np.ndarray, eqs: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Assignment, noise-adapted ε, splitting into connected pieces and minimum support, refits."""
    config = ctx.config
    k = len(eqs)
    labels = _assign_local(ctx, labels, eqs, eps)
    noise = _noise(ctx.points, ctx.outward, labels, eqs, ctx.side)
    eqs = _refit(ctx.points, labels, eqs, _interior(labels, ctx.idx, ctx.same), ctx.outward, noise, ctx.side)
    noise = _noise(ctx.points, ctx.outward, labels, eqs, ctx.side)
    eps = float(np.clip(config.noise_multiple * noise.position, config.epsilon, config.max_epsilon))
    labels = _assign_local(ctx, _assign_free(ctx, labels, eqs, eps), eqs, eps)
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


def extract_planes(cloud: PointCloud, config: PlaneConfig = PlaneConfig(),
                   random_state: int | np.random.Generator | None = 0) -> Planes:
    """Detect the planes of ``cloud`` and label each point with its plane (-1 = outlier).

    Planes are oriented outward by the sign of the mean dot product of the point normals of their
    support with the plane normal (normals are estimated when the cloud has none). A point only
    joins a plane whose outward normal is within ``side_angle`` of its own, so the two sides of a
    thin plate and the faces at a crease never take each other's points. The result is
    deterministic for a given ``random_state`` and does not change when the cloud is scaled or moved.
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
    ctx, eps = _detection_context(pts[sample], normals[sample], _signed(cloud, config), config)
    labels, eqs = _merged_planes(ctx, *_grow_segments(ctx, eps, rng), eps)
    if not len(eqs):
        return Planes(np.zeros((0, 4)), np.full(n, -1, dtype=np.int64))
    labels, eqs, eps = _settle(ctx, labels, eqs, eps)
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
