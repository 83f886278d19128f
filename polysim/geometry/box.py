"""Parts that the clipping box closed, moved back to where the points end."""

from __future__ import annotations

import numpy as np

from polysim.geometry.polytope import Polytope
from polysim.geometry.vertices import checked_polytope


def close_open_sides(poly: Polytope, bounds: np.ndarray, box: np.ndarray,
                     min_width: float = 0.0) -> Polytope | None:
    """A part (``poly``) closed by a face of the clipping box ``bounds`` is closed at the points' own bounding
    box ``box`` on that side instead; None when that leaves it thinner than ``min_width`` (input
    units) across a moved face.

    A facet on the clipping box means no fitted plane bounds the part there: the scan is open on
    that side (a LiDAR building has no floor). The box lies ``Config.margin`` beyond the points, so
    the part would reach past the object; the points' extent is the best guess of where it ends.
    A part that becomes a sliver (a slab under the only plane found in a thin plate's merged
    sheets, closed at the points just below that plane) was shaped by the box, not the data, and
    is dropped. Parts bounded by fitted planes on every side (closed scans) are returned unchanged.
    """
    planes = np.asarray(poly.planes)
    clip = Polytope.box(bounds[0], bounds[1]).planes
    tol = 1e-9 * float(np.linalg.norm(bounds[1] - bounds[0]))
    on_box = (np.abs(planes[:, None, :3] - clip[None, :, :3]).max(axis=2) <= 1e-9) \
        & (np.abs(planes[:, None, 3] - clip[None, :, 3]) <= tol)  # (k, 6)
    rows, sides = np.nonzero(on_box)
    if not len(rows):
        return poly
    moved = planes.copy()
    moved[rows, 3] = Polytope.box(box[0], box[1]).planes[sides, 3]
    closed = checked_polytope(Polytope(moved))
    if closed.is_empty:
        return None
    across = closed.vertices @ clip[sides, :3].T  # extent along each moved face's normal
    if np.any(across.max(axis=0) - across.min(axis=0) < min_width):
        return None
    return closed
