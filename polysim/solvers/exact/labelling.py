"""Labelling (step 2 of the exact solver): each arrangement cell inside or outside the target, with a confidence.

The inside fraction of a cell is a quadrature of the target's inside indicator (signed distance
< 0) over the cell: a fixed Halton rule on each tetrahedron of a fan over its facets, weighted by
volume, so it is deterministic and converges to the exact integral. The confidence says how far the
fraction is from a coin flip: 1 when all of the cell agrees, 0 at one half.

A grid signed distance blurs the surface by about a grid step, so a thin plate's cell can read 30 %
inside although no surface crosses it. A cell the surface does not cross (not mixed) is therefore
whole on one side, and when surface points lie on its faces their outward normals say which (they
point away from an inside cell) when they agree clearly and the quadrature is unsure; the
quadrature decides the rest. Only mixed cells (the surface
really crosses them) count their fractions as inside and outside volume.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Cell(Protocol):
    """What labelling reads of an arrangement cell (``arrangement.Cell``, which imports this module)."""

    weights: np.ndarray  # quadrature weights
    values: np.ndarray  # the target's signed distance at the quadrature points
    mixed: bool  # the target surface crosses the cell
    votes: np.ndarray  # (inside, outside) surface-point votes
    volume: float


class Arrangement(Protocol):
    """What labelling reads of an arrangement: its cells."""

    cells: Sequence[Cell]

#: A vote labels a pure cell only when (majority - minority) / count reaches this (fraction) ...
DECISIVE_VOTE = 0.5
#: ... and the quadrature is not sure itself (|2·fraction - 1| below this): blur makes thin parts
#: read 10-90 % inside, while a few points near a big cell's edge must not overrule a clear 0 or 1.
FRACTION_SURE = 0.8


@dataclass(frozen=True, eq=False)
class Labels:
    """Per-cell labels of an arrangement (arrays indexed like ``Arrangement.cells``).

    Attributes:
        fraction: (L,) inside volume fraction in [0, 1] (quadrature).
        inside: (L,) bool: the surface-point vote of a pure cell, else ``fraction >= threshold``.
        confidence: (L,) in [0, 1]: the vote's margin over its count, or ``|2·fraction - 1|``.
        mixed: (L,) bool, the target surface crosses the cell.
        volume: (L,) cell volumes, input units cubed.
        inside_part: (L,) volume counted as inside: the whole cell when it is inside and not
            mixed, ``fraction · volume`` when mixed.
        outside_part: (L,) the rest of the volume (``volume - inside_part``).
    """

    fraction: np.ndarray
    inside: np.ndarray
    confidence: np.ndarray
    mixed: np.ndarray
    volume: np.ndarray
    inside_part: np.ndarray
    outside_part: np.ndarray

    @property
    def inside_volume(self) -> float:
        """Inside volume of the target within the arrangement (input units cubed)."""
        return float(self.inside_part.sum())


def inside_fraction(cell: Cell) -> float:
    """Fraction of the cell's volume where the target is inside (signed distance < 0)."""
    total = float(cell.weights.sum())
    return float(cell.weights[cell.values < 0.0].sum() / total) if total > 0 else 0.0


def inside_rule(fraction: np.ndarray, mixed: np.ndarray, votes: np.ndarray, threshold: float,
                min_votes: int) -> tuple[np.ndarray, np.ndarray]:
    """(inside, confidence) per cell: a pure cell whose quadrature is unsure, with at least
    ``min_votes`` surface-point votes and ``DECISIVE_VOTE`` of them net on one side, follows their
    majority; every other cell ``fraction >= threshold``."""
    votes = np.asarray(votes, dtype=np.float64).reshape(-1, 2)
    vote_conf = np.abs(votes[:, 0] - votes[:, 1]) / np.maximum(votes.sum(axis=1), 1.0)
    unsure = np.abs(2.0 * fraction - 1.0) < FRACTION_SURE
    voted = ~mixed & unsure & (votes.sum(axis=1) >= min_votes) & (vote_conf >= DECISIVE_VOTE)
    inside = np.where(voted, votes[:, 0] > votes[:, 1], fraction >= threshold)
    return inside, np.where(voted, vote_conf, np.abs(2.0 * fraction - 1.0))


def cell_is_inside(cell: Cell, threshold: float, min_votes: int) -> bool:
    """:func:`inside_rule` for one cell (the arrangement refines inside cells before labelling)."""
    inside, _ = inside_rule(np.array([inside_fraction(cell)]), np.array([cell.mixed]),
                            np.array([cell.votes]), threshold, min_votes)
    return bool(inside[0])


def label_cells(arrangement: Arrangement, threshold: float, min_votes: int) -> Labels:
    """Inside fraction, label and confidence of every cell (``threshold`` is a fraction; see
    :func:`inside_rule`)."""
    cells = arrangement.cells
    fraction = np.array([inside_fraction(c) for c in cells], dtype=np.float64)
    volume = np.array([c.volume for c in cells], dtype=np.float64)
    mixed = np.array([c.mixed for c in cells], dtype=bool)
    votes = np.array([c.votes for c in cells], dtype=np.float64).reshape(-1, 2)
    inside, confidence = inside_rule(fraction, mixed, votes, threshold, min_votes)
    inside_part = np.where(mixed, fraction, inside.astype(np.float64)) * volume
    return Labels(fraction=fraction, inside=inside, confidence=confidence, mixed=mixed,
                  volume=volume, inside_part=inside_part, outside_part=volume - inside_part)
