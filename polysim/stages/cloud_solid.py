"""A point cloud's solid for the mesh decomposition, where its fitted planes do not explain it.

Curved surfaces in a scan (fillets, cylinders, a roof's rounded ridge) leave points no plane
explains, and the polytope search over the fitted planes then misses or overshoots them. The cloud
still says what is inside: a target volume (``polysim.stages.volume``) built from the whole cloud,
plane inliers moved onto their plane and off-plane points kept where they lie on a surface (dense
enough; isolated outliers dropped), is a voxel solid like a mesh's. Its samples and fitted planes
make a :class:`polysim.io.mesh_solid.MeshSolid`, so ``polysim.stages.mesh_decompose`` fits parts to
it within the same ``tolerance`` (fraction of the diagonal) as a mesh: tangent-plane hulls where
the surface is curved, cuts along the fitted planes where it is flat.

Open sheets in the cloud (a terrain or backdrop around the object, a scan's ground) bound no
volume, but the sign vote puts a slab behind them inside. Every axis ray from inside a closed
sampled surface leaves through samples facing its way (:func:`escapes`); so voted-inside nodes
whose rays escape are outside, except one escape for nodes off the surface (a scan without a
floor), and nodes next to those stay inside (thin walls). Samples that then border no inside
node are not its surface.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from polysim.errors import PolysimError
from polysim.geometry.cloud import PointCloud
from polysim.io.mesh_solid import MeshSolid
from polysim.stages.planes import Planes
from polysim.stages.volume import TargetVolume, VolumeConfig, build_target_volume
from polysim.util.deadline import Deadline

#: Off-plane points whose ``SPREAD_K``-th neighbour is farther than ``SPREAD_LIMIT`` times the
#: cloud's median such distance are outliers, not surface.
SPREAD_K = 8
SPREAD_LIMIT = 3.0
#: Axis rays an inside node off the surface may escape along (of six): a scan's missing floor.
ESCAPES = 1
#: A sample faces an axis direction when its normal's component along it exceeds this.
FACING = 0.2
#: Samples farther than this many cells from every inside node border no part of the solid.
BORDER_CELLS = 1.5


def escapes(cells: np.ndarray, normals: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(shape) int8: of the six axis rays from each cell, how many leave the grid without passing
    a sample that faces along them (within a cell; the cell itself counts). A ray from inside a
    closed sampled surface leaves it through samples facing its way; a ray behind an open sheet
    or along it does not."""
    out = np.zeros(shape, dtype=np.int8)
    for axis in range(3):
        for sign in (1.0, -1.0):
            occupied = np.zeros(shape, dtype=bool)
            occupied[tuple(cells[sign * normals[:, axis] > FACING].T)] = True
            occupied = ndimage.binary_dilation(occupied)  # samples about a cell apart leave no holes
            if sign > 0:  # a facing sample at or beyond the cell along +axis
                seen = np.flip(np.maximum.accumulate(np.flip(occupied, axis), axis=axis), axis)
            else:
                seen = np.maximum.accumulate(occupied, axis=axis)
            out += ~seen
    return out


def surface_samples(cloud: PointCloud, planes: Planes) -> tuple[np.ndarray, np.ndarray]:
    """(points, outward normals) of the cloud's surface: plane inliers projected onto their plane
    (the plane's normal, signed as the point's), off-plane points kept where the cloud is dense
    around them (``SPREAD_K``/``SPREAD_LIMIT``)."""
    pts = np.asarray(cloud.points, dtype=np.float64)
    nrm = np.asarray(cloud.normals, dtype=np.float64)
    labels = np.asarray(planes.labels)
    on = labels >= 0
    eq = np.asarray(planes.equations, dtype=np.float64).reshape(-1, 4)[labels[on]]
    moved = pts.copy()
    moved[on] -= (np.einsum("ij,ij->i", pts[on], eq[:, :3]) - eq[:, 3])[:, None] * eq[:, :3]
    normals = nrm.copy()
    sign = np.where(np.einsum("ij,ij->i", nrm[on], eq[:, :3]) < 0.0, -1.0, 1.0)
    normals[on] = sign[:, None] * eq[:, :3]
    k = int(min(SPREAD_K + 1, len(pts)))
    spread = cKDTree(pts).query(pts, k=k)[0][:, -1]
    keep = on | (spread <= SPREAD_LIMIT * float(np.median(spread)))
    return moved[keep], normals[keep]


def solid_of(target: TargetVolume, points: np.ndarray, normals: np.ndarray, planes: np.ndarray,
             name: str, diagonal: float) -> MeshSolid:
    """The :class:`MeshSolid` of a target volume: its nodes are the cells (inside where the signed
    distance is negative), ``points``/``normals`` its surface and ``planes`` its cut candidates."""
    spacing = float(target.spacing)
    shape = np.array(target.values.shape)
    cell = np.clip(np.rint((points - target.origin) / spacing).astype(np.int64), 0, shape - 1)
    occupied = np.zeros(target.values.shape, dtype=bool)
    occupied[tuple(cell.T)] = True
    occupied = ndimage.binary_dilation(occupied)
    vote = np.asarray(target.values) < 0.0
    leaks = escapes(cell, normals, target.values.shape)
    # enclosed on all sides, or off the surface and open on one (a floorless scan's inside); the
    # surface's own cells next to those are inside too (walls thinner than a few cells)
    kept = vote & ((leaks == 0) | ((leaks <= ESCAPES) & ~occupied))
    inside = kept | (vote & ndimage.binary_dilation(kept, iterations=2))
    if not inside.any():
        raise PolysimError(f"{name}: the cloud encloses no volume")
    near = ndimage.distance_transform_edt(~inside)[tuple(cell.T)] <= BORDER_CELLS
    points, normals, cell = points[near], normals[near], cell[near]
    touched = inside.copy()
    touched[tuple(cell.T)] = True
    outside = ndimage.distance_transform_edt(~touched, sampling=spacing).astype(np.float32)
    return MeshSolid(name, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), float(diagonal),
                     np.asarray(target.origin, dtype=np.float64), spacing, inside, outside, points, normals,
                     np.ones(len(points), dtype=bool), planes,
                     {"planar": False, "watertight": False, "source": "cloud"})


def misfit(parts: list, solid: MeshSolid, tolerance: float) -> float:
    """How much of the solid the parts (closed meshes) miss or overshoot by more than ``tolerance``
    (input units): the cells farther than that from the solid's boundary on the wrong side of the
    parts' union, as a fraction of the solid's cells."""
    from polysim.checks.fidelity import union_inside

    inner = ndimage.distance_transform_edt(solid.inside, sampling=solid.spacing) > tolerance
    outer = ndimage.distance_transform_edt(~solid.inside, sampling=solid.spacing) > tolerance
    far = np.argwhere(inner | outer)
    covered = union_inside(parts, solid.cell_centres(far))
    wrong = np.count_nonzero(covered != solid.inside[tuple(far.T)])
    return float(wrong / max(1, np.count_nonzero(solid.inside)))


def cloud_solid(cloud: PointCloud, planes: Planes, volume: VolumeConfig, diagonal: float,
                deadline: Deadline | None = None) -> MeshSolid:
    """The solid the cloud bounds (module docstring) on ``volume``'s grid, its fitted planes
    largest first as cuts."""
    points, normals = surface_samples(cloud, planes)
    target = build_target_volume(points, normals, volume, scale=diagonal, deadline=deadline)
    labels = np.asarray(planes.labels)
    count = np.bincount(labels[labels >= 0], minlength=len(planes))
    order = np.argsort(-count, kind="stable")
    return solid_of(target, points, normals, np.asarray(planes.equations, dtype=np.float64)[order], cloud.name,
                    diagonal)


__all__ = ["cloud_solid", "escapes", "misfit", "solid_of", "surface_samples"]
