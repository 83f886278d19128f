"""Per-part convexity report: is each part a convex mesh MuJoCo's GJK/EPA can use as it is?"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from polysim.checks.config import FLOAT64, CheckConfig
from polysim.geometry.polytope import Polytope


@dataclass(frozen=True)
class PartReport:
    """GJK-friendliness of one collision mesh. ``failures`` says why it does not pass."""

    name: str
    vertices: int
    faces: int  # polygons (coplanar triangles merged)
    triangles: int
    closed: bool
    outward: bool
    volume: float
    convexity_error: float  # largest distance of a vertex outside a face plane / part diagonal
    convexity_tolerance: float  # the most the stored precision allows at that face / part diagonal
    duplicate_vertices: int
    non_extreme_vertices: int  # collinear, coplanar or interior: not vertices of the hull
    min_face_area: float  # smallest triangle area / part diagonal²
    thinness: float  # in-sphere radius / diameter
    mujoco_hull_vertices: int  # -1 when MuJoCo rejects the mesh
    failures: tuple[str, ...]
    warnings: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return not self.failures


def _mujoco_hull_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[int, str]:
    """How many vertices MuJoCo's own hull of this mesh has (or -1 and MuJoCo's complaint)."""
    spec = mujoco.MjSpec()
    mesh = spec.add_mesh(name="part")
    mesh.uservert = np.asarray(vertices, np.float64).ravel().tolist()
    mesh.userface = np.asarray(faces, np.int64).ravel().tolist()
    spec.worldbody.add_body(name="b").add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="part")
    try:
        model = spec.compile()
    except Exception as exc:
        return -1, str(exc).splitlines()[0]
    return int(model.mesh_graph[model.mesh_graphadr[0]]), ""


def convexity_tolerance(tri: np.ndarray, precision: float, diag: float) -> np.ndarray:
    """(F,) how far rounding every coordinate to unit roundoff ``precision`` can put a vertex of a
    convex part outside the plane of each triangle ``tri`` (F, 3, 3): each vertex moves by up to
    δ = √3·precision·M (M: the largest coordinate magnitude, at least the part's diagonal), and the
    triangle's plane tilts by up to 2δ/h (h: its smallest altitude) over the part's extent."""
    magnitude = max(float(np.abs(tri).max()), diag)
    delta = np.sqrt(3.0) * precision * magnitude
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    altitude = area2 / np.maximum(edges.max(axis=1), 1e-300)
    return delta * (2.0 + 2.0 * diag / np.maximum(altitude, 1e-300))


def part_report(mesh: trimesh.Trimesh, name: str, config: CheckConfig = CheckConfig(),
                precision: float = FLOAT64) -> PartReport:
    """Convexity (at the stored ``precision``), closure, winding, degeneracy, budget and thinness
    of one collision mesh."""
    verts = np.asarray(mesh.vertices, np.float64)
    if len(verts):  # centred: every measure is translation-invariant, and qhull keeps its digits far out
        verts = verts - (0.5 * verts.min(axis=0) + 0.5 * verts.max(axis=0))
    faces = np.asarray(mesh.faces, np.int64)
    diag = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0))) if len(verts) else 0.0
    if len(verts) < 4 or len(faces) < 4 or diag <= 0:
        return PartReport(name, len(verts), len(faces), len(faces), False, False, 0.0, np.inf, 0.0, 0,
                          0, 0.0, 0.0, -1, ("fewer than 4 vertices/faces: not a solid",))
    raw = trimesh.Trimesh(verts, faces, process=False)
    volume = float(raw.volume)
    closed = bool(raw.is_watertight and raw.is_winding_consistent)
    outward = closed and volume > 0
    tri = verts[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    min_area = float(0.5 * area2.min())
    good = area2 > 0
    normals = cross[good] / area2[good, None] * (1.0 if volume >= 0 else -1.0)
    offsets = np.einsum("ij,ij->i", normals, tri[good, 0])
    outside = verts @ normals.T - offsets[None, :]  # (V, F): > 0 means outside that face plane
    allowed = np.maximum(convexity_tolerance(tri[good], precision, diag), config.convex_tol * diag)
    worst = int(np.argmax((outside / allowed[None, :]).max(axis=0))) if len(allowed) else 0
    convexity_error = float(max(outside.max(), 0.0) / diag)
    convex_tolerance = float(allowed[worst] / diag) if len(allowed) else 0.0
    convex = bool(np.all(outside <= allowed[None, :]))
    pairs = cKDTree(verts).query_pairs(config.duplicate_tol * diag)
    duplicates = len({j for _, j in pairs})
    try:
        extreme = trimesh.convex.convex_hull(verts / diag).vertices * diag  # unit scale: trimesh's tolerances
    except Exception:  # flat input: qhull refuses
        extreme = verts
    non_extreme = max(len(verts) - duplicates - len(extreme), 0)
    n_polygons = len(raw.facets) + len(faces) - sum(len(f) for f in raw.facets)
    diameter = float(pdist(extreme).max())  # the farthest pair is a pair of hull vertices
    thinness = Polytope(np.c_[normals, offsets]).inradius / diameter if convex else 0.0
    mj_hull, mj_error = _mujoco_hull_vertices(verts, faces)

    fail = []
    if not closed:
        fail.append("not closed (open or inconsistently wound surface)")
    elif not outward:
        fail.append("faces wound inward (negative volume)")
    if not convex:
        fail.append(f"not convex: a vertex lies {convexity_error:.2g} x diagonal outside a face plane "
                    f"(its stored precision allows {convex_tolerance:.2g})")
    if duplicates:
        fail.append(f"{duplicates} duplicate vertices")
    if non_extreme:
        fail.append(f"{non_extreme} collinear/coplanar/interior vertices (not hull vertices)")
    if min_area <= max(mujoco.mjMINVAL, config.min_face_area * diag**2):
        fail.append(f"degenerate face: area {min_area:.2g} below MuJoCo's threshold")
    if config.max_vertices is not None and len(verts) > config.max_vertices:
        fail.append(f"{len(verts)} vertices over the budget of {config.max_vertices}")
    if config.max_faces is not None and n_polygons > config.max_faces:
        fail.append(f"{n_polygons} faces over the budget of {config.max_faces}")
    warn = []
    if convex:
        if thinness < config.min_thinness:
            fail.append(f"sliver: in-sphere radius / extent = {thinness:.2g} < {config.min_thinness:g}")
        elif thinness < config.warn_thinness:
            warn.append(f"thin: in-sphere radius / extent = {thinness:.2g} < {config.warn_thinness:g} "
                        "(PhysX warns about such parts)")
    if mj_hull < 0:
        fail.append(f"MuJoCo rejects the mesh: {mj_error}")
    elif mj_hull != len(verts) - duplicates:
        fail.append(f"MuJoCo re-hulls it: its hull has {mj_hull} vertices, the mesh {len(verts)}")
    return PartReport(name, len(verts), n_polygons, len(faces), closed, outward, volume,
                      convexity_error, convex_tolerance, duplicates, non_extreme, min_area / diag**2, thinness,
                      mj_hull, tuple(fail), tuple(warn))
