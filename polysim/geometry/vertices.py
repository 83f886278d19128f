"""Vertex enumeration that does not give up: pycddlib first, Qhull's half-space intersection second."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope


def polytope_of(planes: np.ndarray, key: Sequence[tuple[int, int]], bounds: np.ndarray,
                interior: np.ndarray | None = None) -> Polytope:
    """The polytope of oriented plane ids ``(plane id, ±1)`` clipped to ``bounds`` (a solver's box),
    reduced to its facet planes, with its mesh checked (see :func:`checked_polytope`)."""
    rows = np.array([planes[p] * s for p, s in key], dtype=np.float64)
    return checked_polytope(Polytope(rows).clipped(bounds[0], bounds[1]), interior)


def qhull_vertices(planes: np.ndarray, interior: np.ndarray | None = None) -> np.ndarray | None:
    """Vertices of ``{x : n·x <= d}`` by Qhull's half-space intersection around ``interior``
    (default: a Chebyshev centre from a plain LP); None when there is no interior or Qhull fails.
    A second, independent vertex enumeration to cross-check pycddlib with."""
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection, QhullError

    n, d = planes[:, :3], planes[:, 3]
    if interior is None:  # max r s.t. n·x + r <= d
        res = linprog([0, 0, 0, -1], A_ub=np.hstack([n, np.ones((len(n), 1))]), b_ub=d,
                      bounds=[(None, None)] * 3 + [(0, None)], method="highs-ds")
        if res.status != 0 or not res.x[3] > 0:
            return None
        interior = res.x[:3]
    try:
        return HalfspaceIntersection(np.hstack([n, -d[:, None]]), np.asarray(interior, dtype=np.float64)).intersections
    except QhullError:
        return None


def checked_polytope(poly: Polytope, interior: np.ndarray | None = None) -> Polytope:
    """``poly`` reduced to its facet planes; when pycddlib/HiGHS fail on a near-degenerate plane
    set, the same solid rebuilt from :func:`qhull_vertices`. Raises PolysimError when both fail."""
    try:
        if poly.is_empty:
            return poly
        reduced = poly.without_redundant()
        reduced.mesh()
        return reduced
    except PolysimError:
        pass
    verts = qhull_vertices(np.asarray(poly.planes), interior)
    if verts is None:
        raise PolysimError(f"cannot enumerate the vertices of a {len(poly.planes)}-plane polytope")
    hull = Polytope.from_points(verts)
    hull.mesh()
    return hull
