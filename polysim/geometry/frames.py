"""Plane frames: in-plane axes of a plane, the planes of a box, points moved onto their planes, and
the centred unit-diagonal frame the stages work in."""

from __future__ import annotations

import numpy as np

from polysim.errors import PolysimError
from polysim.geometry.cloud import PointCloud


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes u, v for a unit ``normal``, chosen deterministically."""
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(normal)))] = 1.0
    u = np.cross(normal, axis)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def box_planes(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(6, 4) the planes of the box ``[lo, hi]`` in the order -x, +x, -y, +y, -z, +z (outward)."""
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise PolysimError(f"polytope: box needs finite lo < hi, got {lo.tolist()} and {hi.tolist()}")
    eye = np.eye(3)
    rows = []
    for a in range(3):
        rows.append(np.r_[-eye[a], -lo[a]])
        rows.append(np.r_[eye[a], hi[a]])
    return np.array(rows)


def projected_inliers(cloud: PointCloud, planes) -> tuple[np.ndarray, np.ndarray] | None:
    """Every input point that belongs to a plane (``planes.labels``), moved onto it
    (``planes.equations``), with the plane's normal: samples as dense as the scan and as flat as
    the planes, for the whole-object target volume.

    None when the input had no normals (``meta["normals"] == "estimated"``): orienting estimated
    normals can flip a whole plane of an open scan (a floorless building's wall), and dense samples
    of a flipped plane would carve it out of the volume. Input normals that were only re-signed
    where they disagreed (``file-reoriented``: every cloud with outliers) are kept.
    """
    if cloud.meta.get("normals") == "estimated":
        return None
    labels = np.asarray(planes.labels)
    on = labels >= 0
    eqs = np.asarray(planes.equations, dtype=np.float64)[labels[on]]
    pts = cloud.points[on]
    return pts - (np.einsum("ij,ij->i", pts, eqs[:, :3]) - eqs[:, 3])[:, None] * eqs[:, :3], eqs[:, :3]


def unit_frame(cloud: PointCloud) -> tuple[PointCloud, np.ndarray, float]:
    """The cloud moved and scaled so that its bounding box is centred on the origin with a unit
    diagonal (normals unchanged), and the ``centre`` and ``scale`` that map it back:
    ``x = x_unit * scale + centre``. Computed in halves, so no coordinate overflows."""
    lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
    centre, half = 0.5 * lo + 0.5 * hi, 0.5 * hi - 0.5 * lo
    top = float(np.max(half))
    scale = 2.0 * top * float(np.linalg.norm(half / top)) if top > 0 else 1.0
    equations = cloud.plane_equations
    if equations is not None:  # n·x = d  ->  n·x_unit = (d - n·centre) / scale
        equations = np.column_stack([equations[:, :3], (equations[:, 3] - equations[:, :3] @ centre) / scale])
    meta = dict(cloud.meta)
    if meta.get("mesh_vertices") is not None:  # a sampled mesh's own solid, judged by fidelity
        meta["mesh_vertices"] = (np.asarray(meta["mesh_vertices"], dtype=np.float64) - centre) / scale
    unit = PointCloud((cloud.points - centre) / scale, cloud.normals, cloud.plane_labels, equations, cloud.name, meta)
    return unit, centre, scale


def planes_from_unit_frame(equations: np.ndarray | None, centre: np.ndarray, scale: float) -> np.ndarray | None:
    """Plane rows ``nx ny nz d`` found in :func:`unit_frame`'s frame, in the input's frame."""
    if equations is None or len(equations) == 0:
        return equations
    return np.column_stack([equations[:, :3], equations[:, 3] * scale + equations[:, :3] @ centre])
