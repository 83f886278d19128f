"""Parameters of the exact solver (plane arrangement + minimum set cover)."""

from __future__ import annotations

from dataclasses import dataclass

from polysim.errors import PolysimError

TIE_BREAKS = ("min_overlap", "max_volume")


@dataclass(frozen=True)
class ExactConfig:
    """Parameters of :func:`polysim.solvers.exact.solve_cluster`. Lengths are relative to the problem
    (its ``epsilon`` or the target volume's grid step), volumes to the problem box or to the target's
    inside volume, so scaling or moving the input changes no decision.

    Attributes:
        neighbour_planes: in a cluster problem, also cut by the planes adjacent (in G_N) to the
            cluster's planes, so a part can be closed by a neighbouring cluster's plane (bool).
        surface_band: half-width of the band around the target surface where a sample counts as on
            the surface, neither inside nor outside; multiple of ``max(epsilon, volume spacing)``.
        min_cell_volume: a cell smaller than this is never split (fraction of the problem box's
            volume); a cut leaving a child below a tenth of it is not made (no slivers).
        min_points: surface points deeper than ``epsilon`` inside a cell that make it mixed, and
            the support a plane needs to be preferred as a splitting plane (count).
        min_gain: a cut without point support is made only if it lowers the cell's inside/outside
            impurity (Gini, volume-weighted) by at least this fraction of the cell's volume.
        quadrature: sample points per tetrahedron of a cell (a fixed Halton rule), used to label
            cells and score parts (count).
        inside_fraction: a cell is inside when at least this fraction of its volume is (fraction).
        refine_inside: split inside cells by every plane that cuts them, so any convex part bounded
            by the planes is a union of cells (bool; off = only the adaptive BSP cells).
        max_cells: budget of cells; refinement stops (with a message) when reached (count).
        max_outside: a candidate may have at most this fraction of its volume outside the target.
        negligible_volume: an inside cell may stay uncovered at a cost of its volume divided by this
            fraction of the target's inside volume, in parts (so a cell of this size costs one part);
            outside volume a part adds costs the same.
        time_limit: wall-clock limit of the integer program (seconds); at the limit the best cover
            found is used, without one the greedy cover (both reported).
        leaf_planes: a whole-object problem with more planes is split into boxes of at most this
            many planes, each solved alone, and the pieces a seam cut from one part are glued back
            (``partition``); 0 never splits (count).
        tie_break: among covers with the fewest parts, ``"min_overlap"`` takes the least overlap
            (parts then often only touch: a staircase as three disjoint blocks) and ``"max_volume"``
            the largest parts (each part as big as it can be, overlapping its neighbours, so their
            union has no internal seams). Default ``"max_volume"``: same part counts and IoU as
            ``"min_overlap"`` in the benchmark, but touching parts left seams that raised the surface
            distance (stairs 0.0061 vs 0.0001 of the diagonal), and mass properties are computed on
            the union, so overlap costs nothing downstream.
    """

    neighbour_planes: bool = True
    surface_band: float = 0.5
    min_cell_volume: float = 1e-6
    min_points: int = 3
    min_gain: float = 0.01
    quadrature: int = 8
    inside_fraction: float = 0.5
    refine_inside: bool = True
    max_cells: int = 20_000
    max_outside: float = 0.02
    negligible_volume: float = 0.002
    time_limit: float = 10.0
    tie_break: str = "max_volume"
    leaf_planes: int = 24

    def __post_init__(self) -> None:
        if self.tie_break not in TIE_BREAKS:
            raise PolysimError(f"exact.tie_break must be one of {', '.join(TIE_BREAKS)}, got {self.tie_break!r}")
        checks = {
            "surface_band": self.surface_band >= 0.0,
            "min_cell_volume": 0.0 <= self.min_cell_volume < 1.0,
            "min_points": self.min_points >= 1,
            "min_gain": self.min_gain >= 0.0,
            "quadrature": self.quadrature >= 1,
            "inside_fraction": 0.0 < self.inside_fraction < 1.0,
            "max_cells": self.max_cells >= 1,
            "max_outside": 0.0 <= self.max_outside < 1.0,
            "negligible_volume": self.negligible_volume > 0.0,
            "time_limit": self.time_limit > 0.0,
            "leaf_planes": isinstance(self.leaf_planes, int) and self.leaf_planes >= 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise PolysimError(f"exact config: invalid value for {', '.join(bad)}")
