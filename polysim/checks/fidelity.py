"""Fidelity: how well a set of convex parts reproduces the input it was made from.

Physics checks say whether an asset simulates; these say whether it is the object. Every length is
a fraction of the input's bounding-box diagonal:

* input → parts: distance of every input point to the surface of the parts' union (mean, p95,
  max). Outliers make the max large, so it is reported, not judged.
* parts → input: distance of evenly spread samples of the union's surface to the nearest input
  point (mean, p95, max); a part in empty space, or a face where the input has none, shows here.
* coverage: the share of input points within ``fit_tolerance`` of the union's surface.
* volume IoU: the union against the input's own target volume (signed distances from its oriented
  points, ``polysim.volume``), counted on that volume's grid nodes. A hollow shell of plates lies
  on the surface yet encloses almost none of the volume.
* mesh IoU: for a mesh input that bounds a solid, the union against the mesh's solid on the same
  grid, inside/outside by generalised winding numbers (``igl``), so open visual meshes work too.

Everything is seeded and vectorised (``igl`` AABB trees, k-d trees), so the same parts and input
give the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Sequence

import igl
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from polysim.errors import PolysimError
from polysim.evaluation.shapes import sample_triangles
from polysim.geometry.cloud import PointCloud
from polysim.geometry.polytope import Polytope
from polysim.stages.open_scan import (OpenScan, closed_cloud, closed_scan, enclosed, extract_closed_planes,
                                      find_open_sides, with_assumed)
from polysim.stages.volume import TargetVolume

#: Inside a closed surface its generalised winding number is 1, outside 0.
WINDING_INSIDE = 0.5


@dataclass(frozen=True)
class FidelityThresholds:
    """What ``polysim check --against`` demands. Lengths are fractions of the input's diagonal.

    fit_tolerance: an input point within this distance of the union's surface is covered.
    max_mean_distance, max_p95_distance: input → parts, mean and 95th percentile.
    max_empty_p95: parts → input, 95th percentile (parts or faces where the input has nothing).
    The four lengths grow with the input's noise: each is at least ``noise_scale`` (below) times
    the fit band ε the plane extraction measured (3σ of the points around their planes).
    noise_scale: (fit, mean, p95, empty) multiples of ε.
    min_coverage: share of input points that must be covered (outliers are the rest).
    min_volume_iou: IoU of the union with the input's target volume (judged when the input has no
        mesh solid: for a mesh the solid itself is the truth, and the target built from its samples
        loses thin walls, as a tray's).
    min_mesh_iou: IoU of the union with a mesh input's solid.
    surface_samples: samples on the union's surface for parts → input (count; seeded).
    min_solid_fraction: a mesh whose winding-number solid fills less than this share of its
        bounding box bounds no solid (an open sheet); it then gets no mesh IoU.
    """

    fit_tolerance: float = 0.01
    max_mean_distance: float = 0.01
    max_p95_distance: float = 0.02
    max_empty_p95: float = 0.03
    min_coverage: float = 0.9
    min_volume_iou: float = 0.8
    min_mesh_iou: float = 0.8
    noise_scale: tuple[float, float, float, float] = (1.0, 0.5, 1.0, 1.5)
    surface_samples: int = 20_000
    min_solid_fraction: float = 1e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "noise_scale":
                if len(value) != 4 or not all(np.isfinite(v) and v >= 0 for v in value):
                    raise PolysimError(f"fidelity noise_scale must be 4 numbers >= 0, got {value!r}")
                continue
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise PolysimError(f"fidelity threshold {f.name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class Distances:
    """Summary of a set of distances (fractions of the diagonal)."""

    mean: float
    p95: float
    max: float

    @classmethod
    def of(cls, values: np.ndarray) -> "Distances":
        return cls(float(values.mean()), float(np.percentile(values, 95)), float(values.max()))


@dataclass(frozen=True)
class Fidelity:
    """The measures of :func:`measure` and the thresholds they missed (``failures``)."""

    points: int
    diagonal: float
    band: float  # the input's fit band ε (fraction of the diagonal) the length thresholds grow with
    fit_tolerance: float  # the coverage distance used (fraction of the diagonal)
    input_to_parts: Distances
    parts_to_input: Distances
    coverage: float
    volume_iou: float
    mesh_iou: float | None  # None: the input is not a mesh, or bounds no solid
    failures: tuple[str, ...]
    distances: np.ndarray | None = field(default=None, compare=False, repr=False)  # per input point (ground: NaN)
    ground_points: int = 0  # input points of a ground sheet, not the object's (not judged)
    closed_sides: tuple[str, ...] = ()  # sides of an open scan closed by assumption (``polysim.stages.open_scan``)

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_dict(self, digits: int = 6) -> dict:
        """Plain JSON values rounded to ``digits`` significant digits (stable across reruns)."""
        def r(v):
            return None if v is None else float(f"{v:.{digits}g}")

        out = asdict(self)
        out.pop("distances")
        for key in ("input_to_parts", "parts_to_input"):
            out[key] = {k: r(v) for k, v in out[key].items()}
        for key in ("diagonal", "band", "fit_tolerance", "coverage", "volume_iou", "mesh_iou"):
            out[key] = r(out[key])
        out["failures"] = list(self.failures)
        out["closed_sides"] = list(self.closed_sides)
        out["passed"] = self.passed
        return out

    def measures(self) -> str:
        """The measures in one line."""
        mesh = "" if self.mesh_iou is None else f", mesh IoU {self.mesh_iou:.3f}"
        ground = f", {self.ground_points} ground points left out" if self.ground_points else ""
        return (f"input->parts mean {self.input_to_parts.mean:.2%} p95 {self.input_to_parts.p95:.2%} "
                f"of diag, parts->input p95 {self.parts_to_input.p95:.2%}, coverage "
                f"{self.coverage:.1%}, volume IoU {self.volume_iou:.3f}{mesh}{ground}")


def _concatenated(parts: Sequence[trimesh.Trimesh]) -> tuple[np.ndarray, np.ndarray]:
    merged = trimesh.util.concatenate(list(parts))
    return np.asarray(merged.vertices, np.float64), np.asarray(merged.faces, np.int64)


def distance_to_union(parts: Sequence[trimesh.Trimesh], points: np.ndarray) -> np.ndarray:
    """(n,) distance of each point to the boundary of the parts' union, without a boolean union:
    outside every part, the distance to the nearest part; inside, the depth in the part it is
    deepest in (exact for one part, a lower bound where parts overlap). A boolean union of parts
    that touch keeps or drops the wall between them depending on float rounding (a file's float32
    parts and their float64 originals differed by 20% on a real scan); this does not."""
    outside = np.full(len(points), np.inf)
    depth = np.zeros(len(points))
    covered = np.zeros(len(points), dtype=bool)
    for part in parts:  # a loop over the (few) parts; each query is vectorised over the points
        sq, _, _ = igl.point_mesh_squared_distance(points, np.asarray(part.vertices, np.float64),
                                                   np.asarray(part.faces, np.int64))
        dist = np.sqrt(np.maximum(sq, 0.0))
        within = part_inside(part, points)
        outside = np.where(within, outside, np.minimum(outside, dist))
        depth = np.where(within, np.maximum(depth, dist), depth)
        covered |= within
    return np.where(covered, depth, outside)


def inside(vertices: np.ndarray, faces: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(n,) bool: the generalised winding number of the mesh at each query exceeds one half (its
    magnitude: a mesh wound inward still has an inside)."""
    w = igl.fast_winding_number(np.ascontiguousarray(vertices, np.float64),
                                np.ascontiguousarray(faces, np.int64), np.ascontiguousarray(queries, np.float64))
    return np.abs(w) > WINDING_INSIDE


def part_inside(part: trimesh.Trimesh, queries: np.ndarray) -> np.ndarray:
    """(n,) bool: inside one part; a closed convex part by its face planes (the same answer as its
    winding number, without the per-query sum over faces), any other by :func:`inside`."""
    if not (part.is_watertight and part.is_convex):
        return inside(part.vertices, part.faces, queries)
    normal = np.asarray(part.face_normals, np.float64)
    offset = np.einsum("ij,ij->i", normal, np.asarray(part.triangles_center, np.float64))
    # coplanar triangles share one plane (to 1e-12 of the part's size; the outermost kept)
    scale = max(float(np.abs(part.vertices).max()), 1e-300)
    _, group = np.unique(np.round(np.column_stack([normal, offset / scale]) * 1e12), axis=0, return_inverse=True)
    group = group.reshape(-1)
    first = np.full(group.max() + 1, len(group))
    np.minimum.at(first, group, np.arange(len(group)))
    widest = np.full(len(first), -np.inf)
    np.maximum.at(widest, group, offset)
    normal, offset = normal[first], widest
    out = np.empty(len(queries), dtype=bool)
    for start in range(0, len(queries), 65536):  # blocks bound memory
        block = np.asarray(queries[start:start + 65536], np.float64)
        out[start:start + 65536] = (block @ normal.T <= offset).all(axis=1)  # the same test as max(value - offset) <= 0, cheaper
    return out


def union_inside(parts: Sequence[trimesh.Trimesh], queries: np.ndarray) -> np.ndarray:
    """(n,) bool: inside at least one part (winding numbers, so a part need not be convex)."""
    hit = np.zeros(len(queries), dtype=bool)
    for part in parts:  # a loop over the (few) parts; each test is vectorised over the queries
        lo, hi = part.bounds
        box = np.all((queries >= lo) & (queries <= hi), axis=1)
        if box.any():
            hit[box] |= part_inside(part, queries[box])
    return hit


def boundary_samples(parts: Sequence[trimesh.Trimesh], verts: np.ndarray, faces: np.ndarray, count: int,
                     diag: float, step: float = 1e-5) -> np.ndarray:
    """Seeded samples of the union's surface: ``count`` samples of the parts' surfaces (vertices,
    faces), keeping those that bound the union: just behind them inside a part, just in front
    outside every part (``step`` of the diagonal). Faces inside other parts, and faces where two
    parts touch, are not surface."""
    samples, face = sample_triangles(verts, faces, count, np.random.default_rng(0))
    tri = verts[faces[face]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    delta = step * diag * normal
    real = union_inside(parts, samples - delta) & ~union_inside(parts, samples + delta)
    return samples[real] if real.any() else samples


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    either = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / either) if either else 0.0


def target_volume(cloud: PointCloud, config=None, scan: OpenScan | None = None) -> tuple[TargetVolume, float]:
    """The input's own solid as ``polysim reconstruct`` builds it (planes, structuring, the whole
    object's signed-distance volume; ``config``: a ``polysim.config.Config``, default settings
    when None), seeded with 0, and the fit band ε of its planes (input units). Raw noisy points
    with outliers make a poor volume: thin plates fall between grid nodes and stray normals flip
    nodes, so the structured samples are used. An open scan (``scan``) is closed first, as the
    pipeline closes it (``polysim.stages.open_scan``)."""
    from polysim.config import Config
    from polysim.geometry.frames import projected_inliers
    from polysim.solvers.problem import object_target
    from polysim.stages.planes import extract_planes
    from polysim.stages.structure import structure

    config = Config() if config is None else config
    scan = closed_scan(len(cloud)) if scan is None else scan
    cloud = closed_cloud(cloud, scan, config.normals)
    planes = extract_closed_planes(cloud, scan, extract_planes, config.planes, random_state=np.random.default_rng(0))
    if len(planes) == 0:
        raise PolysimError(f"{cloud.name}: no planes found, no target volume to compare with")
    structured = structure(cloud, planes, config.structure)
    volume = enclosed(object_target(structured, with_assumed(projected_inliers(cloud, planes), scan), config.volume,
                                    cloud.diagonal), cloud.points, scan)
    return volume, float(structured.epsilon)


def mesh_solid(cloud: PointCloud) -> tuple[np.ndarray, np.ndarray] | None:
    """The (vertices, faces) of a mesh input (``polysim.io.load`` keeps them in ``meta``), else None."""
    if cloud.meta.get("source") != "mesh" or "mesh_vertices" not in cloud.meta:
        return None
    return np.asarray(cloud.meta["mesh_vertices"], np.float64), np.asarray(cloud.meta["mesh_faces"], np.int64)


def measure(parts: Sequence[trimesh.Trimesh | Polytope], cloud: PointCloud,
            thresholds: FidelityThresholds = FidelityThresholds(),
            target: tuple[TargetVolume, float] | None = None, mesh_inside: np.ndarray | None = None,
            scan: OpenScan | None = None) -> Fidelity:
    """Every fidelity measure of ``parts`` against ``cloud`` (its points, oriented normals and, for a
    mesh input, its mesh) and the thresholds they miss. ``target``: the input's target volume and
    fit band ε (input units) when already known (else from :func:`target_volume`); ``mesh_inside``:
    the mesh's solid at the target's nodes (bool, ``values``' shape) when already known.

    An open scan (``scan``, else :func:`polysim.stages.open_scan.find_open_sides` of a cloud) is
    judged as the object it was closed to: its ground points are left out, lengths are fractions
    of the object's diagonal, and the assumed sides count as input for parts → input (a floor
    where the scan has none is the closing the summary reports, not a part in empty space).
    """
    meshes = [p.mesh() if isinstance(p, Polytope) else p for p in parts]
    if not meshes:
        raise PolysimError(f"{cloud.name}: no parts to measure")
    points = np.asarray(cloud.points, np.float64)
    solid = mesh_solid(cloud)
    if scan is None:
        scan = find_open_sides(cloud) if solid is None else closed_scan(len(points))
    body = ~scan.ground
    diag = float(np.linalg.norm(np.ptp(points[body], axis=0)))
    if not diag > 0:
        raise PolysimError(f"{cloud.name}: the input has no extent")
    volume, epsilon = target_volume(cloud, scan=scan) if target is None else target
    band = float(epsilon) / diag
    fit = max(thresholds.fit_tolerance, thresholds.noise_scale[0] * band)
    to_parts = distance_to_union(meshes, points) / diag
    samples = boundary_samples(meshes, *_concatenated(meshes), int(thresholds.surface_samples), diag)
    to_input = cKDTree(np.vstack([points[body], scan.fill_points])).query(samples)[0] / diag
    if solid is not None:  # a mesh's solid is not empty space (the union's cracks inside it are not judged)
        to_input[inside(*solid, samples)] = 0.0
    coverage = float(np.mean(to_parts[body] <= fit))

    nodes = volume.nodes
    in_union = union_inside(meshes, nodes)
    volume_iou = _iou(in_union, volume.values.ravel() < 0)
    mesh_iou = None
    if solid is not None:
        in_mesh = inside(*solid, nodes) if mesh_inside is None else np.asarray(mesh_inside, dtype=bool).ravel()
        box = np.prod(np.ptp(solid[0], axis=0).clip(1e-12 * diag))
        if in_mesh.sum() * volume.spacing**3 >= thresholds.min_solid_fraction * box:
            mesh_iou = _iou(in_union, in_mesh)

    result = Fidelity(len(points), diag, band, fit, Distances.of(to_parts[body]), Distances.of(to_input), coverage,
                      volume_iou, mesh_iou, (), np.where(scan.ground, np.nan, to_parts), int(scan.ground.sum()),
                      scan.sides)
    return replace(result, failures=judge(result, thresholds))


def limits(t: FidelityThresholds, band: float) -> tuple[float, float, float, float]:
    """(fit tolerance, max mean, max p95, max empty p95) for an input of fit band ``band``."""
    base = (t.fit_tolerance, t.max_mean_distance, t.max_p95_distance, t.max_empty_p95)
    return tuple(max(b, k * band) for b, k in zip(base, t.noise_scale))


def judge(f: Fidelity, t: FidelityThresholds) -> tuple[str, ...]:
    """The thresholds ``f`` misses, each as a sentence naming the reason."""
    fit, mean, p95, empty = limits(t, f.band)
    fail = []
    if f.input_to_parts.mean > mean:
        fail.append(f"input points lie {f.input_to_parts.mean:.2%} of the diagonal from the parts on "
                    f"average (> {mean:.2%}): the parts are not where the input is")
    if f.input_to_parts.p95 > p95:
        fail.append(f"5% of the input points lie over {f.input_to_parts.p95:.2%} of the diagonal from "
                    f"the parts (> {p95:.2%}): part of the object is missing or misplaced")
    if f.parts_to_input.p95 > empty:
        fail.append(f"5% of the parts' surface lies over {f.parts_to_input.p95:.2%} of the diagonal from "
                    f"any input point (> {empty:.2%}): parts in empty space")
    if f.coverage < t.min_coverage:
        fail.append(f"coverage {f.coverage:.1%} < {t.min_coverage:.0%}: {1 - f.coverage:.1%} of the input "
                    f"points are farther than {fit:.2%} of the diagonal from the parts' surface")
    if f.mesh_iou is None and f.volume_iou < t.min_volume_iou:
        fail.append(f"volume IoU {f.volume_iou:.3f} with the input's solid < {t.min_volume_iou:g}: "
                    "the parts do not fill the object's volume")
    if f.mesh_iou is not None and f.mesh_iou < t.min_mesh_iou:
        fail.append(f"volume IoU {f.mesh_iou:.3f} with the input mesh's solid < {t.min_mesh_iou:g}")
    return tuple(fail)
