"""A gallery of wrong answers: each case is an input cloud and parts that look plausible to a
physics check yet are not the object, with the reason ``check --against`` must give."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from polysim.geometry.cloud import PointCloud
from polysim.io import prepare_cloud
from polysim.geometry.polytope import Polytope
from polysim.evaluation.shapes import TestSolid, get_solid, sample_surface


@dataclass(frozen=True)
class Junk:
    """A wrong answer: parts for ``cloud``, and a phrase its failure message must contain."""

    name: str
    cloud: PointCloud
    parts: list[trimesh.Trimesh]
    reason: str


def cloud_of(solid: TestSolid, n: int = 10_000, seed: int = 0) -> PointCloud:
    """The judged configuration's noise and outliers (0.3% of the diagonal, 1% of the points)."""
    return prepare_cloud(sample_surface(solid, n, 0.003, 0.01, seed))


def star_plate(points: int = 5, outer: float = 0.5, inner: float = 0.2, thickness: float = 0.08) -> TestSolid:
    """A star-shaped plate: a central polygon and one triangular prism per ray (convex parts)."""
    angles = np.pi / 2 + np.arange(2 * points) * np.pi / points
    radius = np.where(np.arange(2 * points) % 2 == 0, outer, inner)
    ring = np.c_[radius * np.cos(angles), radius * np.sin(angles)]
    slab = lambda xy: Polytope.from_points(np.vstack([np.c_[xy, np.zeros(len(xy))],  # noqa: E731
                                                      np.c_[xy, np.full(len(xy), thickness)]]))
    centre = slab(ring[1::2])
    rays = [slab(np.vstack([ring[2 * i], ring[(2 * i - 1) % (2 * points)], ring[2 * i + 1]]))
            for i in range(points)]
    return TestSolid("star_plate", (centre, *rays))


def _box_mesh(lo, hi) -> trimesh.Trimesh:
    return Polytope.box(np.asarray(lo, float), np.asarray(hi, float)).mesh()


def _fit_into(meshes: list[trimesh.Trimesh], lo: np.ndarray, hi: np.ndarray) -> list[trimesh.Trimesh]:
    """The meshes scaled per axis and moved so that their union's box is [lo, hi]."""
    v = np.vstack([m.vertices for m in meshes])
    a, b = v.min(axis=0), v.max(axis=0)
    scale = (hi - lo) / (b - a)
    return [trimesh.Trimesh((m.vertices - a) * scale + lo, m.faces.copy(), process=False) for m in meshes]


def gallery() -> list[Junk]:
    """The six cases of issue 15, each with the reason its failure must name."""
    l_shape = get_solid("l_bracket")
    l_cloud = cloud_of(l_shape)
    lo, hi = l_shape.bounds
    diag = l_shape.diagonal
    box = get_solid("box")
    box_cloud = cloud_of(box)
    blo, bhi = box.bounds
    t = 0.01 * box.diagonal
    shell = [_box_mesh(blo, [bhi[0], bhi[1], blo[2] + t]), _box_mesh([blo[0], blo[1], bhi[2] - t], bhi),
             _box_mesh(blo, [blo[0] + t, bhi[1], bhi[2]]), _box_mesh([bhi[0] - t, blo[1], blo[2]], bhi),
             _box_mesh(blo, [bhi[0], blo[1] + t, bhi[2]]), _box_mesh([blo[0], bhi[1] - t, blo[2]], bhi)]
    shift = 0.05 * diag * np.ones(3) / np.sqrt(3)
    star = star_plate()
    slo, shi = star.bounds
    width = (bhi[0] - blo[0]) / 10
    slivers = [_box_mesh([blo[0] + i * width, blo[1], bhi[2] - 0.002 * box.diagonal],
                         [blo[0] + (i + 0.9) * width, bhi[1], bhi[2]]) for i in range(10)]
    return [
        Junk("different_object", l_cloud, _fit_into([p.mesh() for p in get_solid("table").parts], lo, hi),
             "the parts are not where the input is"),
        Junk("hollow_shell", box_cloud, shell, "do not fill the object's volume"),
        Junk("bounding_box_of_l", l_cloud, [_box_mesh(lo, hi)], "parts in empty space"),
        Junk("shifted_5pct", l_cloud, [trimesh.Trimesh(p.vertices + shift, p.faces.copy(), process=False)
                                       for p in (q.mesh() for q in l_shape.parts)],
             "the parts are not where the input is"),
        Junk("slab_for_star", cloud_of(star), [_box_mesh(slo, shi)], "parts in empty space"),
        Junk("slivers_on_a_face", box_cloud, slivers, "sliver"),
    ]
