"""Found planes against reference planes (plane-extraction tests and benchmarks)."""

from __future__ import annotations

import numpy as np


def match_planes(true_eqs: np.ndarray, true_centroids: np.ndarray, found_eqs: np.ndarray,
                 diagonal: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compare found planes with reference planes.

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
