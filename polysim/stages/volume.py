"""Target volume (paper §3.4.1): a signed distance grid of the solid, interpolated.

Two ways to build it, both selectable through :class:`VolumeConfig`:

* ``surface="poisson"`` (the paper's): screened Poisson reconstruction (pymeshlab) of the given
  oriented points, then signed distances to that mesh on the grid (unsigned distance from a k-d tree
  of dense mesh samples, sign from Embree ray parity).
* ``surface="points"``: no mesh at all; unsigned distance from a k-d tree of the oriented points and
  the sign from a vote of the ``k`` nearest points' outward normals (``n·(x - p)``). On the noise-free
  structured cloud O_s this is exact away from sampling gaps and takes a fraction of a second.

``source`` says which points the pipeline feeds in: the whole structured cloud ("object", one volume
shared by all clusters) or each cluster's points ("cluster", one volume per cluster, as in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from polysim.errors import PolysimError
from polysim.util.deadline import Deadline, expired


@dataclass(frozen=True)
class TargetVolume:
    """Signed distance to the target surface sampled on a regular grid, negative inside.

    Attributes:
        origin: (3,) coordinates of grid node (0, 0, 0), input units.
        spacing: grid step, input units.
        values: (nx, ny, nz) float64 signed distances at the nodes (negative inside the solid).
    """

    origin: np.ndarray
    spacing: float
    values: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Trilinearly interpolated signed distance at (n, 3) points; outside the grid, the
        nearest node's value plus the distance to the grid box (so far points read as outside)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        shape = np.array(self.values.shape)
        g = (pts - self.origin) / self.spacing
        gc = np.clip(g, 0.0, shape - 1.0)
        i0 = np.minimum(np.floor(gc).astype(np.int64), shape - 2)
        t = gc - i0
        v = self.values
        out = np.zeros(len(pts))
        for dx in (0, 1):
            wx = t[:, 0] if dx else 1.0 - t[:, 0]
            for dy in (0, 1):
                wy = t[:, 1] if dy else 1.0 - t[:, 1]
                for dz in (0, 1):
                    wz = t[:, 2] if dz else 1.0 - t[:, 2]
                    out += wx * wy * wz * v[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        return out + np.linalg.norm((g - gc) * self.spacing, axis=1)

    def inside(self, points: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """(n,) bool: signed distance below ``tolerance``."""
        return self(points) < tolerance

    @property
    def nodes(self) -> np.ndarray:
        """(nx*ny*nz, 3) coordinates of the grid nodes, C order (matches ``values.ravel()``)."""
        return grid_nodes(self.origin, self.spacing, self.values.shape)


@dataclass(frozen=True)
class VolumeConfig:
    """How the target volume is built.

    Attributes:
        source: "object" (one volume from the whole structured cloud O_s, shared by every cluster;
            a cluster alone is an open patch) or "cluster" (one volume per cluster from its own
            points, the paper's §3.4.1).
        surface: "points" (k-d tree distance, sign by a normal vote of the nearest oriented points)
            or "poisson" (screened Poisson mesh via pymeshlab, signed distance to it).
        spacing: grid step as a fraction of the object's bounding-box diagonal (dimensionless).
        margin: empty border added around the points' bounding box, fraction of the diagonal.
        k: nearest points voting for the sign (``surface="points"``).
        poisson_depth: octree depth of the screened Poisson reconstruction (``surface="poisson"``).
        thin_below: walls thinner than this many grid steps (two opposite-facing sheets, see
            :func:`wall_thickness`) get a finer grid, else a plate falls between two node layers
            and its inside is lost; 0 turns this off. Measured in steps of ``spacing``: a 1 %-thick
            plate is 0.4, the thinnest walls of the test solids 0.85 (a roof's eaves) to 1.75.
        thin_cells: grid steps across such a wall after refinement (count).
        max_nodes: largest grid (node count) the thin-wall refinement may ask for; it bounds the
            time and memory of very thin walls (a 1 %-thick plate needs ~2.5 M nodes).
    """

    source: str = "object"
    surface: str = "points"
    spacing: float = 0.012
    margin: float = 0.04
    k: int = 6
    poisson_depth: int = 7
    thin_below: float = 0.75
    thin_cells: float = 2.5
    max_nodes: int = 3_000_000

    def __post_init__(self) -> None:
        if self.source not in ("object", "cluster"):
            raise PolysimError(f"volume.source must be 'object' or 'cluster', got {self.source!r}")
        if self.surface not in ("points", "poisson"):
            raise PolysimError(f"volume.surface must be 'points' or 'poisson', got {self.surface!r}")
        if not (0.0 < self.spacing < 0.5):
            raise PolysimError(f"volume.spacing must be in (0, 0.5) of the diagonal, got {self.spacing}")
        if not (self.thin_below >= 0.0 and self.thin_cells > 0.0 and self.max_nodes >= 8):
            raise PolysimError("volume.thin_below must be >= 0, thin_cells > 0 and max_nodes >= 8, got "
                               f"{self.thin_below}, {self.thin_cells}, {self.max_nodes}")


def solid_target(inside: np.ndarray, origin: np.ndarray, spacing: float) -> TargetVolume:
    """The target volume of a voxelised solid (``inside``: bool grid of cell centres, ``origin``
    the centre of cell (0, 0, 0)): the signed distance between cell centres of the two sides,
    negative inside. A mesh's own solid needs no rebuilding from samples of its surface."""
    from scipy import ndimage

    out = ndimage.distance_transform_edt(~inside, sampling=spacing)
    depth = ndimage.distance_transform_edt(inside, sampling=spacing)
    return TargetVolume(np.asarray(origin, dtype=np.float64), float(spacing), np.where(inside, -depth, out))


def grid_nodes(origin: np.ndarray, spacing: float, shape: tuple[int, ...]) -> np.ndarray:
    """(prod(shape), 3) node coordinates of a regular grid, C order."""
    axes = [origin[i] + spacing * np.arange(shape[i]) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def grid_for(lo: np.ndarray, hi: np.ndarray, spacing: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Origin and node count of a grid with step ``spacing`` covering the box [lo, hi]."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    shape = np.maximum(np.ceil((hi - lo) / spacing).astype(np.int64) + 1, 2)
    centre = 0.5 * (lo + hi)
    origin = centre - 0.5 * spacing * (shape - 1)
    return origin, tuple(int(s) for s in shape)


def wall_thickness(points: np.ndarray, normals: np.ndarray, reach: float, k: int = 24,
                   sample: int = 5000, share: float = 0.05, support: int = 4) -> float:
    """Thickness of the object's thin walls (input units), inf when it has none thinner than ``reach``.

    A wall is two opposite-facing sheets (normals more than 120° apart): for every sampled point,
    the median depth ``(p - q)·n_p`` behind it of the opposite-facing points ``q`` among its ``k``
    neighbours within ``reach``, when there are at least ``support`` of them (a stray outlier
    with a random normal is not a sheet). The cloud is thinned to ``sample`` points first (a
    stride, so it is deterministic), which keeps neighbourhoods wider than a dense scan's spacing.
    The answer is the median of the depths found, when at least ``share`` of the points
    lie on such a wall: the acute eaves of a roof (between 1 and 5 % of a house's points) do not count.
    """
    step = max(1, len(points) // int(sample))
    pts, nrm = points[::step], normals[::step]
    k = int(min(k, len(pts)))
    if k < 2:
        return float("inf")
    dist, idx = cKDTree(pts).query(pts, k=k, distance_upper_bound=reach)
    found = np.isfinite(dist)
    idx = np.where(found, idx, 0)
    depth = np.einsum("ij,ikj->ik", nrm, pts[:, None, :] - pts[idx])
    facing = np.einsum("ij,ikj->ik", nrm, nrm[idx])
    behind = found & (facing < -0.5) & (depth > 0.0)
    walled = behind.sum(axis=1) >= support
    thin = np.nanmedian(np.where(behind[walled], depth[walled], np.nan), axis=1)
    if len(thin) < max(1, share * len(pts)):
        return float("inf")
    return float(np.median(thin))


def grid_spacing(points: np.ndarray, normals: np.ndarray, lo: np.ndarray, hi: np.ndarray, diag: float,
                 config: "VolumeConfig") -> float:
    """Grid step (input units): ``config.spacing`` of ``diag``; on walls thinner than ``thin_below``
    steps, ``thin_cells`` steps across them, but never so fine that the box [lo, hi] holds more
    than ``max_nodes`` nodes. The wall search reaches ``max(thin_cells, thin_below)`` default steps."""
    spacing = config.spacing * diag
    if config.thin_below <= 0.0:
        return spacing
    thickness = wall_thickness(points, normals, reach=max(config.thin_cells, config.thin_below) * spacing)
    if not thickness < config.thin_below * spacing:
        return spacing
    floor = float(np.prod(np.maximum(hi - lo, 1e-12 * diag)) / config.max_nodes) ** (1.0 / 3.0)
    return float(min(spacing, max(thickness / config.thin_cells, floor)))


#: Band nodes whose sign the normal vote decides are queried in this many interleaved rounds, the
#: time limit read between rounds: a cut leaves decided nodes spread evenly over the surface.
BAND_ROUNDS = 16


def signed_distance_from_points(points: np.ndarray, normals: np.ndarray, origin: np.ndarray,
                                spacing: float, shape: tuple[int, ...], k: int = 6,
                                thin_walls: bool = False, deadline: Deadline | None = None) -> np.ndarray:
    """Signed distance (negative inside) on a grid to a surface given by oriented samples.

    Nodes within two cells (or three sample gaps) of a sample (the band): exact distance to the
    nearest sample and the sign from a distance-weighted vote of the ``k`` nearest samples'
    ``n·(x - p)`` (a single flipped normal cannot flip a node). Farther nodes: a Euclidean distance transform
    gives the distance (to the mean sample of the nearest occupied cell, within a cell); they form
    connected regions that do not touch the surface, and each region takes the majority sign of
    the band nodes nearest to its nodes, so a few wrong band nodes near an edge cannot flip a
    region. This costs O(nodes) instead of a k-d tree search per far node.

    ``thin_walls``: only the samples facing the same way as the one whose tangent plane is nearest
    vote. Beside a wall thinner than the neighbourhood the far sheet's samples are among the ``k``
    nearest, and their large ``n·(x - p)`` outvoted the near sheet (nodes a tenth of a thickness
    above a plate read inside); the nearest sample alone fails where the near sheet has a gap.

    ``deadline``: the band is voted in ``BAND_ROUNDS`` interleaved rounds; once it has expired the
    band nodes not yet voted take the sign of the nearest voted node, as far nodes do.
    """
    from scipy.ndimage import distance_transform_edt

    shape = tuple(int(s) for s in shape)
    cell = np.clip(np.rint((points - origin) / spacing).astype(np.int64), 0, np.array(shape) - 1)
    flat = np.ravel_multi_index(cell.T, shape)
    occupied, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    mean_p = np.zeros((len(occupied), 3))
    np.add.at(mean_p, inverse, points)
    mean_p /= counts[:, None]
    rep = np.full(int(np.prod(shape)), -1, dtype=np.int64)
    rep[occupied] = np.arange(len(occupied))
    empty = np.ones(shape, dtype=bool)
    empty.flat[occupied] = False
    cells, nearest = distance_transform_edt(empty, return_indices=True)
    nodes = grid_nodes(origin, spacing, shape)
    r = rep[np.ravel_multi_index(tuple(nearest.reshape(3, -1)), shape)]
    values = np.linalg.norm(nodes - mean_p[r], axis=1)
    # The band must close the gaps between samples, or inside and outside regions would touch.
    tree = cKDTree(points)
    gap = float(np.percentile(tree.query(points[:: max(1, len(points) // 5000)], k=2)[0][:, 1], 90))
    in_band = cells.ravel() <= max(2.0, 3.0 * gap / spacing)
    band = np.flatnonzero(in_band)
    k = int(min(max(k, 1), len(points)))
    sign = np.ones(len(nodes))
    voted = np.zeros(len(nodes), dtype=bool)
    for start in range(BAND_ROUNDS):  # interleaved rounds, so a cut leaves the voted nodes spread evenly
        if start and expired(deadline):
            break
        rows = band[start::BAND_ROUNDS]
        sign[rows], values[rows] = _band_vote(tree, points, normals, nodes[rows], k, thin_walls)
        voted[rows] = True
    if not voted.all():
        from scipy.ndimage import label

        _, to_band = distance_transform_edt(~voted.reshape(shape), return_indices=True)
        far_sign = sign[np.ravel_multi_index(tuple(to_band.reshape(3, -1)), shape)]
        if not in_band.all():  # regions away from the surface: the majority of their nearest band nodes
            comp, _ = label(~in_band.reshape(shape))
            comp = comp.ravel()
            vote = np.bincount(comp, weights=far_sign)
            far = ~in_band
            sign[far] = np.where(vote[comp[far]] < 0.0, -1.0, 1.0)
        late = in_band & ~voted  # band nodes the time limit left: their nearest voted node's sign
        sign[late] = far_sign[late]
    return sign * values


def _band_vote(tree: cKDTree, points: np.ndarray, normals: np.ndarray, nodes: np.ndarray, k: int,
               thin_walls: bool) -> tuple[np.ndarray, np.ndarray]:
    """(sign, distance) of band ``nodes``: the distance-weighted vote of the ``k`` nearest samples'
    ``n·(x - p)`` and the distance to the nearest one (see :func:`signed_distance_from_points`)."""
    dist, idx = tree.query(nodes, k=k)
    dist = dist.reshape(len(nodes), k)
    idx = idx.reshape(len(nodes), k)
    side = np.einsum("qkj,qkj->qk", nodes[:, None, :] - points[idx], normals[idx])
    weights = 1.0 / (dist + 1e-12 + dist[:, :1])
    if thin_walls:  # the sheet whose tangent plane is nearest decides (robust to sampling gaps)
        ref = idx[np.arange(len(idx)), np.abs(side).argmin(axis=1)]
        weights *= np.einsum("qkj,qj->qk", normals[idx], normals[ref]) > 0.0
    return np.where((side * weights).sum(axis=1) < 0.0, -1.0, 1.0), dist[:, 0]


def poisson_mesh(points: np.ndarray, normals: np.ndarray, depth: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Screened Poisson surface (pymeshlab) of oriented points: (vertices, faces)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, dtype=np.float64),
                               v_normals_matrix=np.ascontiguousarray(normals, dtype=np.float64)))
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), preclean=True, threads=1)
    mesh = ms.current_mesh()
    return np.asarray(mesh.vertex_matrix(), dtype=np.float64), np.asarray(mesh.face_matrix(), dtype=np.int64)


def signed_distance_from_mesh(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray,
                              resolution: float) -> np.ndarray:
    """Signed distance (negative inside) of ``queries`` to a closed triangle mesh.

    Magnitude from a k-d tree of mesh samples ``resolution`` apart (error below ``resolution``),
    sign from ray parity (trimesh/Embree), which needs a watertight mesh (Poisson output is).
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    count = int(np.clip(mesh.area / resolution**2 * 2.0, 1000, 400_000))
    samples = np.vstack([vertices, mesh.sample(count, seed=0)])
    dist, _ = cKDTree(samples).query(queries)
    inside = mesh.contains(queries)
    return np.where(inside, -dist, dist)


def build_target_volume(points: np.ndarray, normals: np.ndarray, config: VolumeConfig = VolumeConfig(),
                        scale: float | None = None, bounds: np.ndarray | None = None,
                        deadline: Deadline | None = None) -> TargetVolume:
    """The target volume V of the solid sampled by ``points`` (with outward ``normals``).

    Args:
        points, normals: (n, 3) oriented surface samples (the structured cloud O_s or a cluster O_c).
        config: grid step / margin (fractions of ``scale``), thin-wall refinement and the surface
            method.
        scale: the object's bounding-box diagonal (input units); defaults to that of ``points``.
            Pass the whole object's diagonal for per-cluster volumes so all grids share one step.
        bounds: (2, 3) box the grid must cover; defaults to the points' bounding box.
        deadline: the run's time limit. Once it has expired the grid keeps the default step (no
            thin-wall refinement) and the band vote stops early (:func:`signed_distance_from_points`);
            the "poisson" surface is not interruptible.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 4 or nrm.shape != pts.shape:
        raise PolysimError(f"target volume needs >= 4 oriented points, got {len(pts)}")
    lo, hi = (pts.min(axis=0), pts.max(axis=0)) if bounds is None else (np.asarray(bounds[0]), np.asarray(bounds[1]))
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if scale is None else float(scale)
    if not diag > 0.0:
        raise PolysimError("target volume: the points span no volume")
    margin = config.margin * diag
    spacing = config.spacing * diag if expired(deadline) else grid_spacing(pts, nrm, lo - margin, hi + margin,
                                                                           diag, config)
    origin, shape = grid_for(lo - margin, hi + margin, spacing)
    if config.surface == "points":
        values = signed_distance_from_points(pts, nrm, origin, spacing, shape, config.k,
                                             thin_walls=spacing < config.spacing * diag, deadline=deadline)
    else:
        nodes = grid_nodes(origin, spacing, shape)
        vertices, faces = poisson_mesh(pts, nrm, config.poisson_depth)
        if len(faces) == 0:
            raise PolysimError(f"Poisson reconstruction of {len(pts)} points produced no surface")
        values = signed_distance_from_mesh(vertices, faces, nodes, 0.5 * spacing)
    return TargetVolume(origin=origin, spacing=float(spacing), values=values.reshape(shape))
