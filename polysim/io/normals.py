"""Normal estimation (PCA on k nearest neighbours) and consistent outward orientation.

Orientation works in three steps, because the classic propagation over a Riemannian graph (Hoppe et
al.) flips whole faces when it crosses a sharp crease, where neighbouring normals are perpendicular
and the sign of their dot product is noise:

1. **Patches.** k-NN edges join two points only when their normals are nearly parallel, each lies
   near the other's tangent plane (so the two sides of a thin plate stay apart) and both have
   normals that agree with their neighbourhood (PCA blends at creases and plate rims are left out). Signs are propagated
   over a minimum spanning tree of that graph (weights ``1 - |n_i·n_j|``), which is reliable because
   no edge crosses a crease. Each connected patch is then consistent up to one global sign.
2. **Outside test per patch.** The points are splatted into a voxel grid, the empty space connected to
   the grid border is the exterior (flood fill), and the rest of the empty space is the interior. Each
   point votes for the side of its normal that reaches the exterior (probing at two distances); a
   patch of at least ``min_patch`` points takes the sign of its votes.
3. **Small and undecided patches**, in this order: agree with the decided normals around them
   (normals blended across a crease are positive mixes of the faces' outward normals; repeated ring
   by ring), else their own votes, else look along the normal for the opposite sheet of a thin
   plate, else point away from the cloud's centroid.

Every length is relative to the mean point spacing, so scaling or moving the cloud changes nothing.
Closed internal cavities (a hollow ball) are out of scope: their surfaces would be turned outward of
the void's complement. Known weak spots: plates thinner than ~4 point spacings and acute wedges
(roof eaves), where PCA normals blend both sides (measured in ``tests/test_normals.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from polysim.errors import PolysimError


@dataclass(frozen=True)
class NormalConfig:
    """Parameters of normal estimation and orientation.

    Attributes:
        k: neighbours per point for PCA and for the patch graph (count).
        patch_angle: largest angle between the normals of two points joined in one patch (degrees).
        tangent_angle: largest elevation of a neighbour above a point's tangent plane for the two to
            be joined (degrees); keeps the two sides of thin plates in different patches.
        reliable_angle: a point joins a patch only if the mean angle between its normal line and its
            neighbours' is below this (degrees); PCA normals near creases and thin edges are blends.
        cell_spacings: voxel cell edge of the outside test, in mean point spacings.
        probe_cells: distances at which each point probes the grid along ± its normal (cells).
        min_patch: patches with fewer points (count) take their sign from the decided patches
            around them rather than from their own, noisier, outside votes.
        consensus_rounds: passes of that neighbour consensus (count); each pass decides one more
            ring of small patches next to decided ones.
        min_voting: a patch where fewer than this fraction of the points see anything but exterior
            on both sides (an open scan) takes the sign of its escape rays instead of its outside
            votes, when they agree by at least this fraction of its points.
        max_cells: upper bound on the voxel grid size (cells); larger clouds get coarser cells.
        cells_per_point: the grid also stays under this many cells per point (but at least 2^18
            cells), so a small cloud with a far outlier costs milliseconds and a few MB, not a
            max_cells grid (count).
        noise_spread: PCA neighbourhoods of a noisy cloud grow past ``k`` points until they are
            this many times wider than the noise is thick (ratio of standard deviations;
            ``estimate_normals``).
        max_k: most neighbours per point of those grown neighbourhoods (count).
        refits: reweighted PCA refits per normal of a grown neighbourhood, neighbours weighted by
            their distance to the point's tangent plane (count; ``estimate_normals``).
        chunk: points per batch in the k-NN and PCA passes (bounds memory to ~chunk·k·100 bytes).
    """

    k: int = 16
    patch_angle: float = 30.0
    tangent_angle: float = 30.0
    reliable_angle: float = 15.0
    cell_spacings: float = 4.0
    probe_cells: tuple[float, ...] = (2.5, 4.5)
    min_patch: int = 10
    consensus_rounds: int = 8
    min_voting: float = 0.1
    max_cells: int = 1 << 23
    cells_per_point: int = 256
    noise_spread: float = 2.75
    max_k: int = 128
    refits: int = 3
    chunk: int = 1 << 16


def _check_points(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """(points moved to the bbox centre and divided by the bbox size, that size).

    Working in a unit frame keeps squared distances and covariances finite for any input scale or
    offset (1e-3 or 1e300 units, 1e6 offsets) and makes every decision scale invariant.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PolysimError(f"normals: points must be an (n, 3) array, got shape {pts.shape}")
    if len(pts) < 4:
        raise PolysimError(f"normals: need at least 4 points, got {len(pts)}")
    if k < 3:
        raise PolysimError(f"normals: k must be at least 3, got {k}")
    if not np.all(np.isfinite(pts)):
        raise PolysimError("normals: points contain NaN or infinite coordinates")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(np.max(0.5 * hi - 0.5 * lo))  # halves first: no overflow near the float64 limit
    if not size > 0.0:
        raise PolysimError("normals: all points coincide")
    return (pts - (0.5 * lo + 0.5 * hi)) / size, size


def knn(points: np.ndarray, k: int, chunk: int = 1 << 16, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances (n, k) float64 and indices (n, k) int64 of each point's k nearest points (itself first)."""
    tree = cKDTree(points) if tree is None else tree
    k = min(k, len(points))
    dist = np.empty((len(points), k))
    index = np.empty((len(points), k), dtype=np.int64)
    for start in range(0, len(points), chunk):
        d, i = tree.query(points[start : start + chunk], k=k)
        dist[start : start + chunk] = d.reshape(-1, k)
        index[start : start + chunk] = i.reshape(-1, k)
    return dist, index


def _spread_signs(points: np.ndarray, normals: np.ndarray, sample: np.ndarray, sample_signs: np.ndarray,
                  sample_confident: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """Signs and confidence of every point from those of the points ``sample`` (indices; they keep
    theirs). Each other point looks at its nearest samples with a normal line within 30° of its own
    (not the other face at a crease, whose normal is perpendicular), and the one whose tangent plane
    passes closest to it decides (on a thin plate the nearest sample may lie on the other sheet; one
    on its own sheet has ~0 offset).

    8 neighbours, then 32 for the points whose best offset is over 4x the median (no sample of their
    own sheet among the 8): nearly the accuracy of 32 for all at a third of its time.
    """
    at, oriented = points[sample], normals[sample] * sample_signs[:, None]
    tree = cKDTree(at)
    signs = np.empty(len(points))
    sure = np.empty(len(points), dtype=bool)
    offset = np.zeros(len(points))

    def decide(rows: np.ndarray, k: int) -> None:
        for start in range(0, len(rows), chunk):
            r = rows[start : start + chunk]
            p, n = points[r], normals[r]
            _, idx = tree.query(p, k=min(k, len(at)))
            idx = idx.reshape(len(p), -1)
            off = np.abs(np.einsum("ikj,ikj->ik", oriented[idx], p[:, None, :] - at[idx]))
            aligned = np.abs(np.einsum("ij,ikj->ik", n, oriented[idx])) >= np.cos(np.radians(30.0))
            off = np.where(aligned, off, np.inf)
            pick = np.where(aligned.any(axis=1), np.argmin(off, axis=1), 0)  # none aligned: the nearest
            best = idx[np.arange(len(p)), pick]
            signs[r] = np.where(np.einsum("ij,ij->i", n, oriented[best]) < 0.0, -1.0, 1.0)
            sure[r] = sample_confident[best]
            offset[r] = off[np.arange(len(p)), pick]

    rest = np.ones(len(points), dtype=bool)
    rest[sample] = False
    signs[sample], sure[sample] = sample_signs, sample_confident
    decide(np.flatnonzero(rest), 8)
    finite = rest & np.isfinite(offset)
    limit = 4.0 * float(np.median(offset[finite])) if finite.any() else np.inf
    decide(np.flatnonzero(rest & ~(offset <= limit)), 32)
    return signs, sure


def mean_spacing(points: np.ndarray, k: int = 8) -> float:
    """Mean distance from a point to its nearest distinct neighbour (length units of ``points``).

    Exact duplicates are skipped so that a doubled cloud has the same spacing as the original.
    """
    pts, size = _check_points(points, 3)
    dist, _ = knn(pts, min(k, len(pts)))
    return _spacing_from(dist) * size


def estimate_normals(points: np.ndarray, k: int = 16, chunk: int = 1 << 16, noise_spread: float = 2.75,
                     max_k: int = 128, refits: int = 3) -> np.ndarray:
    """Unit normals (n, 3) from PCA of each point's nearest neighbours; signs are arbitrary.

    The eigenvector of the smallest eigenvalue of the neighbourhood covariance, computed in batches
    (batched covariance + ``np.linalg.eigh``) so memory stays bounded for 1M+ points. The
    neighbourhood holds ``k`` points on a clean cloud and more on a noisy one
    (:func:`noise_scaled_k`), up to ``max_k``: a neighbourhood not much wider than the noise is
    thick and its normal is noise. Grown neighbourhoods reach across creases, so each of their fits
    is redone ``refits`` times with the neighbours weighted by their distance to the point's current
    tangent plane (Gaussian, 1.5 noise widths): near a crease or the rim of a thin leg the
    neighbours on the other face stop pulling the normal into a blend of the two. Signs are made deterministic (largest component positive); use
    ``orient_normals`` for outward.
    """
    pts, _ = _check_points(points, k)
    tree = cKDTree(pts)
    base = min(k, len(pts))
    k, noise = noise_scaled_k(pts, k, noise_spread, max_k, tree)
    refits = refits if k > base else 0
    chunk = max(1024, chunk * 16 // k)  # memory per batch stays that of 16 neighbours
    out = np.empty_like(pts)
    for start in range(0, len(pts), chunk):
        here = pts[start : start + chunk]
        _, idx = tree.query(here, k=k)
        nbr = pts[idx]
        weight = np.ones(idx.shape)
        for refit in range(refits + 1):
            centre = np.einsum("nk,nki->ni", weight, nbr) / weight.sum(axis=1)[:, None]
            spread = (nbr - centre[:, None, :]) * np.sqrt(weight)[..., None]
            normal = np.linalg.eigh(np.einsum("nki,nkj->nij", spread, spread))[1][:, :, 0]
            if refit < refits:
                height = np.einsum("nj,nkj->nk", normal, nbr - here[:, None, :]) / noise
                weight = np.exp(-0.5 * np.minimum(height**2, 50.0))
                weight[:, 0] = 1.0  # the point itself: never an all-zero neighbourhood
        out[start : start + chunk] = normal
    biggest = np.take_along_axis(out, np.argmax(np.abs(out), axis=1)[:, None], axis=1)
    return out * np.where(biggest < 0, -1.0, 1.0)


#: ``noise_scaled_k`` measures the noise on an evenly strided sample of at most this many points.
NOISE_SAMPLE = 20_000


def noise_scaled_k(points: np.ndarray, k: int, noise_spread: float, max_k: int,
                   tree: cKDTree | None = None) -> tuple[int, float]:
    """(Neighbours per point, ``k`` to ``max_k``, for PCA normals whose neighbourhoods are
    ``noise_spread`` times wider (in-plane standard deviation) than thick; the weighting width of
    the refits: 1.5 noise standard deviations).

    Both widths are medians over a strided sample of the ``k``-neighbour PCA: the square roots of
    the middle and the smallest eigenvalue. The width grows like the square root of the neighbour
    count, so the count is scaled by the square of the missing ratio; a clean cloud keeps ``k``.
    """
    pts = np.asarray(points, dtype=np.float64)
    k = min(k, len(pts))
    tree = cKDTree(pts) if tree is None else tree
    sample = pts[:: max(1, len(pts) // NOISE_SAMPLE)]
    _, idx = tree.query(sample, k=k)
    nbr = pts[idx]
    nbr -= nbr.mean(axis=1, keepdims=True)
    values = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", nbr, nbr) / k)
    thick = float(np.median(values[:, 0])) * k / max(k - 3, 1)  # three degrees of freedom fitted
    wide = float(np.median(values[:, 1]))
    if not (wide > 0.0 and thick > 0.0):  # clean, collinear or coincident: nothing to scale by
        return k, 1.0
    scaled = k * noise_spread**2 * thick / wide
    count = int(np.clip(np.ceil(scaled), k, max(k, min(max_k, len(pts)))))
    return count, 1.5 * float(np.sqrt(thick))


#: ``normals_ignore_geometry`` thresholds: how much more concentrated the given normal lines may be
#: than the surface's own, and the fraction of points they may leave more than 60° off it.
MAX_CONCENTRATION_GAIN = 0.3
MAX_DISAGREEMENT = 0.25


def _axial_concentration(lines: np.ndarray) -> float:
    """Largest eigenvalue of the mean of n nᵀ: 1 when every line is parallel, 1/3 when isotropic."""
    return float(np.linalg.eigvalsh(lines.T @ lines / len(lines))[-1])


def normals_ignore_geometry(points: np.ndarray, normals: np.ndarray, k: int = 16, sample: int = 4000) -> bool:
    """Whether the given normals disagree with the points' own surface: on an evenly spaced sample,
    their lines are far more concentrated than the PCA normals of the ``k`` nearest neighbours (all
    ``(0, 0, 1)`` on a box whose walls face sideways) and many are more than 60° off them. Signs do
    not matter (random-sign normals are re-oriented elsewhere); noise spreads both measures alike."""
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(np.max(0.5 * hi - 0.5 * lo)) or 1.0
    unit = (pts - (0.5 * lo + 0.5 * hi)) / size  # in [-1, 1]: no overflow or lost digits at any scale
    index = np.arange(0, len(unit), max(1, len(unit) // sample))
    _, idx = cKDTree(unit).query(unit[index], k=min(k, len(unit)))
    nbr = unit[idx]
    nbr -= nbr.mean(axis=1, keepdims=True)
    surface = np.linalg.eigh(np.einsum("nki,nkj->nij", nbr, nbr))[1][:, :, 0]
    given = np.asarray(normals, dtype=np.float64)[index]
    gain = _axial_concentration(given) - _axial_concentration(surface)
    off = float(np.mean(np.abs(np.einsum("ij,ij->i", surface, given)) < 0.5))
    return gain > MAX_CONCENTRATION_GAIN and off > MAX_DISAGREEMENT


def orient_normals(points: np.ndarray, normals: np.ndarray, k: int = 16, config: NormalConfig | None = None) -> np.ndarray:
    """The same normal lines, each sign chosen to point out of the solid (see the module docstring)."""
    signs, _ = orientation_signs(points, normals, config or NormalConfig(k=k))
    return unit_vectors(normals) * signs[:, None]


#: Clouds above this many points are oriented on an evenly strided subsample of this size and each
#: other point takes the sign of a sample on its own sheet (``_spread_signs``): a third of the time of
#: solving all points, as many normals outward (CHANGELOG.md).
MAX_ORIENT_POINTS = 200_000


def orientation_signs(points: np.ndarray, normals: np.ndarray, config: NormalConfig) -> tuple[np.ndarray, np.ndarray]:
    """(signs (n,) of ±1 to multiply ``normals`` by, confident (n,) bool).

    ``confident`` marks points whose patch was decided by the voxel outside test (not by a fallback);
    ``polysim.io.load`` compares file normals with these only.
    """
    pts, _ = _check_points(points, config.k)
    nrm = unit_vectors(np.asarray(normals, dtype=np.float64))
    if nrm.shape != pts.shape:
        raise PolysimError(f"normals: shape {nrm.shape} does not match points {pts.shape}")
    if len(pts) > MAX_ORIENT_POINTS:
        sample = np.arange(0, len(pts), -(-len(pts) // MAX_ORIENT_POINTS))
        # the raw sample, not ``pts[sample]``: its own unit frame must not be applied on top of the cloud's
        signs, confident = orientation_signs(np.asarray(points)[sample], np.asarray(normals)[sample], config)
        return _spread_signs(pts, nrm, sample, signs, confident, config.chunk)
    tree = cKDTree(pts)
    dist, index = knn(pts, config.k + 1, config.chunk, tree)
    spacing = _spacing_from(dist)
    label, relative = _patches(pts, nrm, dist, index, config)
    oriented = nrm * relative[:, None]
    grid = _VoxelGrid(pts, spacing, config)
    votes = grid.outside_votes(pts, oriented, config.probe_cells)
    n_patches = int(label.max()) + 1
    size = np.bincount(label, minlength=n_patches)
    total = np.bincount(label, votes, minlength=n_patches)
    # Where the exterior leaks in (a scan without a floor, sparse walls) both probes of almost every
    # point of a wall read exterior, and the few votes are noise; its open side still looks into
    # empty space, where a ray meets no other sheet.
    exposed = grid.exposed(pts, oriented, config.probe_cells)
    leaky = np.bincount(label, exposed, minlength=n_patches) > (1.0 - config.min_voting) * size
    if leaky.any():
        rows = np.flatnonzero(leaky[label])
        escape = np.bincount(label[rows], grid.escape_votes(pts[rows], oriented[rows], max(config.probe_cells) + 1.0),
                             minlength=n_patches)
        total = np.where(leaky & (np.abs(escape) >= config.min_voting * size), escape, total)
    patch_sign = np.where(size >= config.min_patch, np.sign(total), 0.0)
    confident = patch_sign[label] != 0

    def settle(evidence_of) -> None:
        """Give undecided patches the sign of the summed evidence of their points (where nonzero)."""
        undecided = patch_sign == 0
        if undecided.any():
            todo = np.flatnonzero(undecided[label])
            summed = np.bincount(label[todo], evidence_of(todo), minlength=n_patches)
            patch_sign[undecided] = np.sign(summed)[undecided]

    def consensus(todo: np.ndarray) -> np.ndarray:
        # Normals blended across a crease are positive mixes of the faces' outward normals, so a
        # small patch agrees with the decided normals around it.
        nbr = index[todo, 1:]
        decided = patch_sign[label[nbr]]
        final = oriented[nbr] * decided[:, :, None]
        return np.einsum("ij,ikj->i", oriented[todo], final)

    for _ in range(config.consensus_rounds):  # ring by ring into strips of small patches
        before = int(np.count_nonzero(patch_sign))
        settle(consensus)
        if np.count_nonzero(patch_sign) == before:
            break
    settle(lambda todo: votes[todo])
    settle(lambda todo: _plate_votes(tree, pts[todo], oriented[todo], spacing, config.probe_cells[-1] * grid.cell))
    settle(lambda todo: np.einsum("ij,ij->i", oriented[todo], pts[todo] - pts.mean(axis=0)))
    patch_sign[patch_sign == 0] = 1.0
    signs = relative * patch_sign[label]
    # Plates thinner than the grid cells read as exterior on both sides (a zero vote, so their patches
    # are not confident), and their two sheets can chain into one patch: there each point looks
    # along its normal for the other sheet.
    blind = np.flatnonzero((votes == 0.0) & ~confident)
    if len(blind):
        plate = _plate_votes(tree, pts[blind], nrm[blind] * signs[blind, None], spacing,
                             config.probe_cells[-1] * grid.cell)
        signs[blind] *= np.where(plate < 0, -1.0, 1.0)
    return signs, confident


#: ``outward_evidence``: clear votes must cover at least this fraction of the points to be used.
MIN_EVIDENCE = 0.05


def outward_evidence(points: np.ndarray, normals: np.ndarray, config: NormalConfig) -> float:
    """The fraction of the clear outside votes that the given normals (signs as they are) pass,
    NaN when too few points give one (fewer than ``MIN_EVIDENCE`` of them).

    A clear vote is a probe pair along the normal that finds the flood-filled exterior on one
    side and enclosed interior on the other. Objects whose walls are thinner than the voxel cells
    (tables, noisy sheets, thin-walled boxes) have no interior cells at all; there the vote is the
    thin-plate test (the opposite sheet behind the point, none ahead). Unlike the full orientation
    (patches, then a sign per patch), this never has to decide a patch whose points vote both
    ways, which is what goes wrong on noisy thin sheets. Clouds over ``MAX_ORIENT_POINTS`` are
    judged on an evenly strided subsample.
    """
    stride = max(1, -(-len(points) // MAX_ORIENT_POINTS))
    pts, _ = _check_points(np.asarray(points)[::stride], config.k)
    nrm = unit_vectors(np.asarray(normals, dtype=np.float64)[::stride])
    tree = cKDTree(pts)
    spacing = _spacing_from(knn(pts, min(config.k + 1, len(pts)), config.chunk, tree)[0])
    grid = _VoxelGrid(pts, spacing, config)
    votes = grid.interior_votes(pts, nrm, config.probe_cells)
    if np.count_nonzero(votes) < MIN_EVIDENCE * len(pts):
        votes = _thin_votes(tree, pts, nrm, np.arange(len(pts)), spacing, config.probe_cells[-1] * grid.cell)
    clear = votes != 0.0
    if np.count_nonzero(clear) < MIN_EVIDENCE * len(pts):
        return float("nan")
    return float(np.mean(votes[clear] > 0.0))


def unit_vectors(vectors: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero), without overflow for huge components."""
    v = np.asarray(vectors, dtype=np.float64)
    biggest = np.max(np.abs(v), axis=1, keepdims=True)
    scaled = v / np.where(biggest > 0, biggest, 1.0)
    length = np.linalg.norm(scaled, axis=1, keepdims=True)
    return scaled / np.where(length > 0, length, 1.0)


def _spacing_from(dist: np.ndarray) -> float:
    """Mean nearest-distinct-neighbour distance from a k-NN distance table (self in column 0)."""
    positive = dist[:, 1:] > 0.0
    rows = positive.any(axis=1)
    if not rows.any():
        raise PolysimError("normals: all points coincide")
    first = dist[:, 1:][rows, np.argmax(positive[rows], axis=1)]
    return float(first.mean())


def _patches(points: np.ndarray, normals: np.ndarray, dist: np.ndarray, index: np.ndarray, config: NormalConfig) -> tuple[np.ndarray, np.ndarray]:
    """Patch label (n,) and relative sign (n,) of ±1 making normals consistent inside each patch."""
    n = len(points)
    i = np.repeat(np.arange(n), index.shape[1] - 1)
    j = index[:, 1:].reshape(-1)
    d = dist[:, 1:].reshape(-1)
    dot = np.einsum("ij,ij->i", normals[i], normals[j])
    offset = points[j] - points[i]
    elevation = np.maximum(np.abs(np.einsum("ij,ij->i", normals[i], offset)), np.abs(np.einsum("ij,ij->i", normals[j], offset)))
    cos_patch = np.cos(np.radians(config.patch_angle))
    # A point whose neighbours' normals scatter (near creases, at the rim of a thin plate) has an
    # unreliable PCA normal; joining through it can chain one face to the far side of a plate.
    agreement = np.abs(dot).reshape(n, -1).mean(axis=1)
    reliable = agreement >= np.cos(np.radians(config.reliable_angle))
    keep = (np.abs(dot) >= cos_patch) & (elevation <= np.sin(np.radians(config.tangent_angle)) * d)
    keep &= reliable[i] & reliable[j]
    i, j, dot = i[keep], j[keep], dot[keep]
    graph = coo_matrix((1.0 - np.abs(dot) + 1e-6, (i, j)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph).tocoo()
    n_patches, label = connected_components(tree, directed=False)
    # Sign parity along the tree by one Dijkstra from a virtual root joined to each patch: weight 2
    # for agreeing edges and 1 for flipping ones, so the path length is odd iff the sign flips.
    agree = np.einsum("ij,ij->i", normals[tree.row], normals[tree.col]) >= 0
    first = np.unique(label, return_index=True)[1]
    rows = np.concatenate([tree.row, np.full(n_patches, n)])
    cols = np.concatenate([tree.col, first])
    weight = np.concatenate([np.where(agree, 2.0, 1.0), np.full(n_patches, 2.0)])
    rooted = coo_matrix((weight, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    length = dijkstra(rooted, directed=False, indices=n)[:n]
    relative = np.where(np.round(length).astype(np.int64) % 2 == 1, -1.0, 1.0)
    return label, relative


class _VoxelGrid:
    """Occupancy of the splatted points, with the exterior found by flood fill from the border."""

    EXTERIOR, OCCUPIED, INTERIOR = 1.0, 0.0, -1.0

    def __init__(self, points: np.ndarray, spacing: float, config: NormalConfig):
        lo, hi = points.min(axis=0), points.max(axis=0)
        cell = config.cell_spacings * spacing
        pad = int(np.ceil(max(config.probe_cells))) + 3
        extent = hi - lo
        # The longest axis alone must fit, then coarsen until the whole grid does: a cloud with a
        # far outlier (1e308 beside a dense cluster) is anisotropic, so one cube-root step is not enough.
        budget = min(config.max_cells, max(1 << 18, config.cells_per_point * len(points)))
        cell = max(cell, float(extent.max()) / budget)
        while (cells := np.prod(np.ceil(extent / cell) + 2 * pad + 1)) > budget:
            cell *= max(1.1, (cells / budget) ** (1.0 / 3.0))
        self.cell = cell
        self.origin = lo - pad * cell
        self.shape = tuple(int(s) for s in np.ceil(extent / cell).astype(np.int64) + 2 * pad + 1)
        counts = np.zeros(self.shape, dtype=np.int32)
        np.add.at(counts, self._cells(points), 1)
        marked = counts > 0
        occupied = ndimage.binary_dilation(marked, structure=np.ones((3, 3, 3), dtype=bool))
        empty_label, _ = ndimage.label(~occupied)
        faces = [empty_label[[0, -1]], empty_label[:, [0, -1]], empty_label[:, :, [0, -1]]]
        border = np.unique(np.concatenate([f.ravel() for f in faces]))
        exterior = np.isin(empty_label, border[border > 0])
        state = np.full(self.shape, self.INTERIOR, dtype=np.float32)
        state[occupied] = self.OCCUPIED
        state[exterior] = self.EXTERIOR
        self.state = state
        self.dense = counts >= 2  # cells of a sheet, not of a lone outlier

    def _cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid index tuple of each point (clamped to the grid)."""
        index = np.floor((points - self.origin) / self.cell).astype(np.int64)
        index = np.clip(index, 0, np.array(self.shape) - 1)
        return index[:, 0], index[:, 1], index[:, 2]

    def outside_votes(self, points: np.ndarray, normals: np.ndarray, probes: tuple[float, ...]) -> np.ndarray:
        """Per point, how strongly ``+normal`` leads outside rather than ``-normal`` (in [-1, 1])."""
        votes = np.zeros(len(points))
        for h in probes:
            ahead = self.state[self._cells(points + h * self.cell * normals)]
            behind = self.state[self._cells(points - h * self.cell * normals)]
            votes += 0.5 * (ahead.astype(np.float64) - behind) / len(probes)
        return votes

    def interior_votes(self, points: np.ndarray, normals: np.ndarray, probes: tuple[float, ...]) -> np.ndarray:
        """Per point, +1 where some probe pair finds exterior ahead and interior behind (and none the
        converse), -1 for the converse, 0 where no probe reaches both (thin walls, open scans)."""
        score = np.zeros(len(points))
        for h in probes:
            ahead = self.state[self._cells(points + h * self.cell * normals)]
            behind = self.state[self._cells(points - h * self.cell * normals)]
            score += ((ahead == self.EXTERIOR) & (behind == self.INTERIOR)).astype(np.float64)
            score -= ((ahead == self.INTERIOR) & (behind == self.EXTERIOR)).astype(np.float64)
        return np.sign(score)

    def exposed(self, points: np.ndarray, normals: np.ndarray, probes: tuple[float, ...]) -> np.ndarray:
        """Per point, whether every probe on both sides reads exterior."""
        out = np.ones(len(points), dtype=bool)
        for h in probes:
            for sign in (1.0, -1.0):
                out &= self.state[self._cells(points + sign * h * self.cell * normals)] == self.EXTERIOR
        return out

    def escape_votes(self, points: np.ndarray, normals: np.ndarray, start: float) -> np.ndarray:
        """Per point, +1 where a ray along ``+normal`` leaves the grid without meeting a sheet (a
        cell of two or more points) and one along ``-normal`` meets one, -1 for the converse, else 0.
        Rays start ``start`` cells out, past the point's own sheet, and step half a cell."""
        hit = np.zeros((2, len(points)), dtype=bool)
        top = np.array(self.shape) * self.cell
        for side, sign in enumerate((1.0, -1.0)):
            for h in np.arange(start, float(np.linalg.norm(self.shape)) + 1.0, 0.5):
                probe = points + sign * h * self.cell * normals - self.origin
                inside = np.all((probe >= 0.0) & (probe < top), axis=1)
                hit[side] |= inside & self.dense[self._cells(probe + self.origin)]
        return hit[1].astype(np.float64) - hit[0]


#: ``_sheet_votes``: neighbours a point compares its own sheet with the opposite one on (count).
SHEET_NEIGHBOURS = 64
#: ... each side needs at least this many of them (count), and the sheets' offset must exceed this
#: many standard errors of the two means (dimensionless).
MIN_SHEET_SIDE, SHEET_SIGNIFICANCE = 4, 3.0


def _sheet_votes(tree: cKDTree, points: np.ndarray, normals: np.ndarray, rows: np.ndarray,
                 chunk: int = 1 << 14) -> np.ndarray:
    """(len(rows),) +1 where the neighbours facing away from the point lie behind the ones facing
    its way (a plate's other sheet is behind it), -1 where ahead, 0 where the offset is not
    significant, NaN where the k nearest hold too few of either (no other sheet in reach).

    Comparing the two means cancels the point's own noise, so a plate thinner than its noise, whose
    two sheets interleave and defeat any probe along one point's normal, still votes."""
    votes = np.zeros(len(rows))
    k = min(SHEET_NEIGHBOURS + 1, len(points))
    for start in range(0, len(rows), chunk):  # blocks bound memory
        r = rows[start:start + chunk]
        idx = tree.query(points[r], k=k)[1].reshape(len(r), -1)[:, 1:]
        facing = np.einsum("ij,ikj->ik", normals[r], normals[idx])
        off = np.einsum("ij,ikj->ik", normals[r], points[idx] - points[r][:, None, :])
        same, away = facing > 0.5, facing < -0.5
        n_same, n_away = same.sum(axis=1), away.sum(axis=1)
        ok = (n_same >= MIN_SHEET_SIDE) & (n_away >= MIN_SHEET_SIDE)
        n_s, n_a = np.maximum(n_same, 1), np.maximum(n_away, 1)
        mean_s = np.where(same, off, 0.0).sum(axis=1) / n_s
        mean_a = np.where(away, off, 0.0).sum(axis=1) / n_a
        var = (np.where(same, (off - mean_s[:, None]) ** 2, 0.0).sum(axis=1)
               + np.where(away, (off - mean_a[:, None]) ** 2, 0.0).sum(axis=1)) / np.maximum(n_same + n_away - 2, 1)
        gap = mean_s - mean_a
        clear = ok & (np.abs(gap) > SHEET_SIGNIFICANCE * np.sqrt(var * (1.0 / n_s + 1.0 / n_a)))
        votes[start:start + chunk] = np.where(clear, np.sign(gap), np.where(ok, 0.0, np.nan))
    return votes


def _thin_votes(tree: cKDTree, points: np.ndarray, normals: np.ndarray, rows: np.ndarray, spacing: float,
                reach: float) -> np.ndarray:
    """The thin-plate vote of the points ``rows``: the two sheets' offset among the neighbours
    (``_sheet_votes``) where the other sheet is among them, else the probes along the normal
    (``_plate_votes``), which noise fools where the sheets interleave."""
    sheet = _sheet_votes(tree, points, normals, rows)
    rest = np.isnan(sheet)
    if rest.any():
        sheet[rest] = _plate_votes(tree, points[rows[rest]], normals[rows[rest]], spacing, reach)
    return sheet


def _plate_votes(tree: cKDTree, points: np.ndarray, normals: np.ndarray, spacing: float, reach: float) -> np.ndarray:
    """+1 where another sheet lies behind the point within ``reach`` and none ahead (a thin plate).

    Probe locations step along ± the normal half a spacing at a time from half a spacing (a plate
    1.5 spacings thick is missed by probes a whole spacing apart); a probe hits a sheet when some
    point is within 0.8 of the probe distance (and 1.5 spacings) of it, which the point's own flat
    sheet, a full probe distance away, never satisfies.
    """
    hit_ahead = np.zeros(len(points), dtype=bool)
    hit_behind = np.zeros(len(points), dtype=bool)
    steps = int(np.clip(np.ceil(2.0 * reach / spacing), 4, 48))  # bounded work when the grid is coarse
    for t in np.linspace(0.5 * spacing, max(reach, 2.0 * spacing), steps):
        radius = min(0.8 * t, 1.5 * spacing)
        hit_ahead |= np.isfinite(tree.query(points + t * normals, k=1, distance_upper_bound=radius)[0])
        hit_behind |= np.isfinite(tree.query(points - t * normals, k=1, distance_upper_bound=radius)[0])
    return hit_behind.astype(np.float64) - hit_ahead
