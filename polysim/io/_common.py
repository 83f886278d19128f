"""What every reader shares: the raw results readers hand to ``load``, error helpers, atomic writes.

Readers never build a ``PointCloud`` themselves: they return a ``RawCloud`` (points with optional
normals and plane groups) or a ``RawMesh`` (vertices and triangles), and ``polysim.io.load`` does the
checks every format needs (finite rows, enough points), sampling, and normals in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from polysim.util.atomic import atomic_write  # noqa: F401  (re-exported: readers' writers use it)
from polysim.errors import PolysimError

#: Declared element counts above this are refused outright (a lying header must not make us try).
MAX_ITEMS = 500_000_000


@dataclass(frozen=True)
class RawCloud:
    """Points read from a point-cloud file, before validation.

    Attributes:
        points: (n, 3) float64.
        normals: (n, 3) float64 as stored (not necessarily unit or oriented), or None.
        plane_labels: (n,) int64 group index per point (-1 = none), or None.
        plane_params: (k, 4) float64 ``a b c d`` with ``a·x + b·y + c·z + d = 0`` per group as stored
            (all zero when the file does not carry them), or None.
        meta: format details worth keeping (counts, dropped groups, ...).
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    plane_labels: np.ndarray | None = None
    plane_params: np.ndarray | None = None
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RawMesh:
    """A triangle mesh read from a mesh file: (v, 3) float64 vertices, (f, 3) int64 triangles."""

    vertices: np.ndarray
    faces: np.ndarray
    meta: dict = field(default_factory=dict)


def fail(path: Path | str, problem: str) -> PolysimError:
    """The one error readers raise: ``<file>: <problem>`` on one line."""
    return PolysimError(f"{path}: {' '.join(str(problem).split())}")


def parse_count(path: Path, text: str, what: str) -> int:
    """A non-negative integer count from a header field, or a clear error."""
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise fail(path, f"malformed header: {what} {text!r} is not an integer") from None
    if value < 0:
        raise fail(path, f"malformed header: {what} is negative ({value})")
    if value > MAX_ITEMS:
        raise fail(path, f"malformed header: {what} {value} exceeds the supported maximum {MAX_ITEMS}")
    return value


def check_room(path: Path, count: int, what: str, needed: int, available: int) -> None:
    """Refuse a declared count the remaining bytes cannot hold, before anything is allocated."""
    if needed > available:
        raise fail(
            path,
            f"truncated or lying header: {count} {what} need {needed} bytes but only {available} remain",
        )


def parse_floats(path: Path, tokens: list[str] | list[bytes], what: str) -> np.ndarray:
    """Tokens to float64, naming the first token that is not a number."""
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise fail(path, f"{what}: {bad!r} is not a number") from None


def parse_ints(path: Path, tokens: list[str] | list[bytes], what: str) -> np.ndarray:
    """Tokens to int64, naming the first token that is not an integer."""
    try:
        return np.array(tokens, dtype=np.int64)
    except (ValueError, OverflowError):
        bad = next(t for t in tokens if not _is_int(t))
        raise fail(path, f"{what}: {bad!r} is not an integer") from None


def _is_float(token: str | bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _is_int(token: str | bytes) -> bool:
    try:
        value = int(token)
    except ValueError:
        return False
    return abs(value) < 2**63


def triangulate_fans(path: Path, polygons: list[np.ndarray] | np.ndarray, n_vertices: int) -> np.ndarray:
    """Polygons (each an index array) to triangles by fans from their first vertex, vectorised per size.

    Polygons are grouped by vertex count so that each group becomes one (m, k) array; indices outside
    ``[0, n_vertices)`` are an error. Polygons with fewer than 3 vertices are dropped.
    """
    if isinstance(polygons, np.ndarray):
        groups = [polygons] if polygons.size else []
    else:
        sizes = np.fromiter((len(p) for p in polygons), dtype=np.int64, count=len(polygons))
        groups = []
        for k in np.unique(sizes):
            members = np.flatnonzero(sizes == k)
            try:
                groups.append(np.array([polygons[i] for i in members], dtype=np.int64).reshape(len(members), int(k)))
            except OverflowError:  # an index beyond int64 (OBJ indices are Python ints)
                raise fail(path, f"face index out of range (the file has {n_vertices} vertices)") from None
    triangles = []
    for poly in groups:
        k = poly.shape[1]
        if k < 3:
            continue
        if poly.min() < 0 or poly.max() >= n_vertices:
            raise fail(path, f"face index out of range (the file has {n_vertices} vertices)")
        fan = np.stack([np.repeat(poly[:, :1], k - 2, axis=1), poly[:, 1:-1], poly[:, 2:]], axis=2)
        triangles.append(fan.reshape(-1, 3))
    if not triangles:
        return np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(triangles).astype(np.int64)
