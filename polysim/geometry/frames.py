"""Plane frames: in-plane axes of a plane, the planes of a box, points moved onto their planes."""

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
