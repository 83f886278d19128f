"""The point cloud every stage reads: points, optional normals, optional plane groups."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from polysim.errors import PolysimError


_KINDS = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects",
          "M": "dates", "m": "time spans", "V": "records"}


def real_array(values, name: str, what: str) -> np.ndarray:
    """``values`` as a contiguous float64 array, or a ``PolysimError`` that says why it is not one:
    rows of unequal length, or elements that are not real numbers (bools, complex, strings)."""
    try:
        arr = np.asarray(values)
    except (ValueError, TypeError) as exc:
        raise PolysimError(f"{name}: {what} must be an (n, 3) array of numbers (rows of unequal length?)") from exc
    if arr.dtype.kind not in "iuf":
        kind = _KINDS.get(arr.dtype.kind, str(arr.dtype))
        if arr.dtype.kind == "O":
            kind += " (rows of unequal length, or mixed types)"
        raise PolysimError(f"{name}: {what} must be real numbers, got an array of {kind}")
    return np.ascontiguousarray(arr, dtype=np.float64)


@dataclass(frozen=True)
class PointCloud:
    """An oriented (or not yet oriented) point sample of a solid's surface.

    Attributes:
        points: (n, 3) float64 coordinates, in the input's units and frame.
        normals: (n, 3) float64 unit normals pointing out of the solid, or None when unknown.
        plane_labels: (n,) int64 plane-group index per point (-1 = in no group), or None. Set by
            readers of formats that carry plane groups (vg/bvg).
        plane_equations: (k, 4) float64 rows ``nx ny nz d`` with ``n·x = d`` for the groups of
            ``plane_labels``, or None.
        name: a short name for the cloud (the file stem), used for output names.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    plane_labels: np.ndarray | None = None
    plane_equations: np.ndarray | None = None
    name: str = "cloud"
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        pts = real_array(self.points, self.name, "points")
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PolysimError(f"{self.name}: points must be an (n, 3) array, got shape {pts.shape}")
        object.__setattr__(self, "points", pts)
        if self.normals is not None:
            nrm = real_array(self.normals, self.name, "normals")
            if nrm.shape != pts.shape:
                raise PolysimError(f"{self.name}: normals shape {nrm.shape} does not match points {pts.shape}")
            object.__setattr__(self, "normals", nrm)
        if self.plane_labels is not None:
            lab = np.ascontiguousarray(self.plane_labels, dtype=np.int64)
            if lab.shape != (len(pts),):
                raise PolysimError(f"{self.name}: plane_labels shape {lab.shape} does not match {len(pts)} points")
            object.__setattr__(self, "plane_labels", lab)
        if self.plane_equations is not None:
            eq = np.ascontiguousarray(self.plane_equations, dtype=np.float64).reshape(-1, 4)
            object.__setattr__(self, "plane_equations", eq)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding-box diagonal: the scale every threshold is relative to."""
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    def subset(self, index: np.ndarray) -> "PointCloud":
        """The cloud restricted to ``index`` (a boolean mask or integer indices)."""
        return PointCloud(
            self.points[index],
            None if self.normals is None else self.normals[index],
            None if self.plane_labels is None else self.plane_labels[index],
            self.plane_equations,
            self.name,
            dict(self.meta),
        )
