"""A mesh read as the solid it bounds: inside/outside from the generalised winding number.

Visual meshes are rarely clean (open seams, duplicate vertices, internal faces, several
overlapping bodies, self-intersections); the generalised winding number (libigl's fast winding
number) still says which points are inside, so the solid is a voxel grid of winding-number tests
plus the mesh's own surface where it borders that solid. Flat regions of the mesh are kept as
coplanar face groups (planes the decomposition prefers to cut along). Meshes with more faces than
``SolidConfig.max_faces`` are first reduced by quadric edge collapse, which keeps sharp edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from polysim.io._common import RawMesh, fail

#: Meshes with fewer triangles get the exact winding number (the fast one is slower on them).
EXACT_WINDING_FACES = 2000
#: The inside test is first evaluated on every COARSE-th cell of the grid.
COARSE = 4


@dataclass(frozen=True)
class SolidConfig:
    """How finely the solid is sampled.

    Attributes:
        resolution: grid cells along the bounding-box diagonal (count); the cell edge is
            ``diagonal / resolution``.
        max_cells: the grid never has more cells than this (count); the cell grows instead.
        surface_density: surface samples per cell-edge squared of mesh area (count).
        max_surface: at most this many surface samples (count).
        max_faces: meshes with more triangles are reduced to this many first (count).
        plane_angle: faces whose normals differ by less than this are coplanar (degrees).
        plane_offset: ... and whose planes lie within this distance (fraction of the diagonal).
        min_plane_area: a coplanar group is a plane when it covers this fraction of the area.
        max_planar_groups: a mesh with at most this many coplanar groups is flat-faced (count).
    """

    resolution: int = 120
    max_cells: int = 1_500_000
    surface_density: float = 1.0
    max_surface: int = 40_000
    max_faces: int = 20_000
    plane_angle: float = 1.0
    plane_offset: float = 2e-4
    min_plane_area: float = 0.002
    max_planar_groups: int = 64


@dataclass(frozen=True)
class MeshSolid:
    """The solid of a mesh, sampled.

    Attributes:
        name: the file stem.
        vertices, faces: the (welded, possibly reduced) mesh the solid was computed from.
        diagonal: the bounding-box diagonal of the mesh (input units).
        origin: (3,) centre of grid cell (0, 0, 0); spacing: the cell edge (input units).
        inside: (nx, ny, nz) bool, cell centres with winding number > 1/2.
        outside_distance: (nx, ny, nz) float32, distance of each cell centre to the nearest cell
            that is inside or holds a surface point (0 there), input units.
        surface: (n, 3) points of the mesh surface that border the solid (vertices and samples).
        surface_normals: (n, 3) their unit normals pointing away from the solid.
        boundary: (n,) bool, True for points on the solid's boundary (not on faces inside it).
        planes: (k, 4) ``nx ny nz d`` of the mesh's coplanar face groups, largest area first.
        info: what preparation did (faces read, used, reduced, watertight, volume).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    diagonal: float
    origin: np.ndarray
    spacing: float
    inside: np.ndarray
    outside_distance: np.ndarray
    surface: np.ndarray
    surface_normals: np.ndarray
    boundary: np.ndarray
    planes: np.ndarray
    info: dict = field(default_factory=dict, compare=False)

    @property
    def volume(self) -> float:
        """Volume of the solid (input units cubed), from the grid."""
        return float(self.inside.sum()) * self.spacing**3

    def winding(self, points: np.ndarray) -> np.ndarray:
        """(n,) generalised winding number of ``points`` with respect to the mesh."""
        return winding_number(self.vertices, self.faces, points)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(n,) True where ``points`` are inside the solid (winding number > 1/2)."""
        return self.winding(points) > 0.5

    def cell_centres(self, index: np.ndarray) -> np.ndarray:
        """(n, 3) centres of grid cells given as (n, 3) integer indices."""
        return self.origin + np.asarray(index, dtype=np.float64) * self.spacing


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Magnitude of the generalised winding number (libigl) of each point: exact for small meshes,
    the fast (Barnes-Hut) approximation for large ones, where it is cheaper; chunked to bound memory.
    The magnitude, because a mesh wound inward (as visual meshes often are) still bounds a solid.
    Rounded to 1e-9: libigl's sums differ in their last bits from one call to the next within a
    process, and comparisons of them (which side of a face is inside) must repeat."""
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(q))
    evaluate = igl.winding_number if len(f) < EXACT_WINDING_FACES else igl.fast_winding_number
    step = 200_000
    for start in range(0, len(q), step):
        out[start:start + step] = evaluate(v, f, q[start:start + step])
    return np.abs(np.round(out, 9))


def _inside_grid(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, spacing: float,
                 shape: tuple[int, int, int], near: np.ndarray) -> np.ndarray:
    """(shape) bool winding number > 1/2 at cell centres, coarse to fine: the winding number is
    evaluated on every ``COARSE``-th cell, and at every cell only in blocks that are near the
    surface (``near``) or whose coarse corners disagree; other blocks take their corners' value."""
    b = COARSE
    cshape = tuple(int(np.ceil(s / b)) + 1 for s in shape)
    cgrid = np.stack(np.meshgrid(*[np.arange(c) * b for c in cshape], indexing="ij"), axis=-1).reshape(-1, 3)
    coarse = (winding_number(vertices, faces, origin + cgrid * spacing) > 0.5).reshape(cshape)
    nb = tuple(c - 1 for c in cshape)
    corners = np.stack([coarse[i:i + nb[0], j:j + nb[1], k:k + nb[2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pad = [(0, n * b - s) for n, s in zip(nb, shape)]
    near_blocks = np.pad(near, pad).reshape(nb[0], b, nb[1], b, nb[2], b).any(axis=(1, 3, 5))
    uncertain = near_blocks | (corners.min(axis=0) != corners.max(axis=0))
    fine = np.repeat(np.repeat(np.repeat(corners[0], b, 0), b, 1), b, 2)
    mask = np.repeat(np.repeat(np.repeat(uncertain, b, 0), b, 1), b, 2)
    idx = np.argwhere(mask)
    fine[mask] = winding_number(vertices, faces, origin + idx * spacing) > 0.5
    return fine[: shape[0], : shape[1], : shape[2]]


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bitwise-duplicate vertices welded, unused vertices and zero-area triangles dropped."""
    used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
    verts, weld = np.unique(vertices[used], axis=0, return_inverse=True)
    tri = weld.reshape(-1)[inverse].reshape(-1, 3)
    p = verts[tri]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    diag = float(np.linalg.norm(np.ptp(verts, axis=0)))
    keep = (area2 > 1e-14 * diag * diag) & (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return verts, tri[keep]


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices merged per grid cell of edge ``cell`` (their mean), triangles that collapse dropped:
    a linear-time first reduction of huge meshes; no vertex moves more than a cell diagonal."""
    key = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    count = np.bincount(group)
    merged = np.column_stack([np.bincount(group, vertices[:, k]) for k in range(3)]) / count[:, None]
    tri = group[faces]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return merged, tri[keep]


def reduce_mesh(vertices: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge collapse to about ``target`` triangles, keeping boundaries and sharp edges
    (quadrics weighted to preserve planes and normals)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(target), preserveboundary=True,
                                                preservenormal=True, planarquadric=True, autoclean=True)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def coplanar_planes(vertices: np.ndarray, faces: np.ndarray, config: SolidConfig) -> np.ndarray:
    """(k, 4) planes of the mesh's coplanar face groups, largest first: all of them when there are
    at most ``max_planar_groups`` (a flat-faced mesh), else those covering at least
    ``min_plane_area`` of its area. Faces group by their (sign-canonical) normal and offset."""
    p = vertices[faces]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2.0 * area, 1e-300)[:, None]
    first = np.argmax(np.abs(normal) > 1e-9, axis=1)  # canonical sign: first non-zero component > 0
    normal *= np.sign(normal[np.arange(len(normal)), first])[:, None]
    offset = np.einsum("ij,ij->i", normal, p.mean(axis=1))
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    angle = np.radians(config.plane_angle)
    key = np.column_stack([np.round(normal / angle), np.round(offset / (config.plane_offset * diag))]).astype(np.int64)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    total = np.bincount(group, area)
    big = np.argsort(-total, kind="stable")
    if len(big) > config.max_planar_groups:
        big = big[total[big] >= config.min_plane_area * area.sum()]
    planes = []
    for g in big:  # area-weighted normal and offset of the group
        m = group == g
        n = (normal[m] * area[m, None]).sum(axis=0)
        n /= np.linalg.norm(n)
        planes.append([*n, float(np.sum(area[m] * (p[m].mean(axis=1) @ n)) / total[g])])
    return np.array(planes, dtype=np.float64).reshape(-1, 4)


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic area-proportional samples (points, their triangle): each triangle gets its share
    rounded, placed on a fixed low-discrepancy pattern."""
    p = vertices[faces]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    share = np.floor(np.cumsum(area) / area.sum() * count + 0.5).astype(np.int64)
    per = np.diff(np.concatenate([[0], share]))
    tri = np.repeat(np.arange(len(faces)), per)
    k = np.arange(len(tri)) - np.repeat(np.cumsum(per) - per, per)
    r1 = np.mod(0.5 + k * 0.6180339887498949, 1.0)  # golden-ratio sequence inside each triangle
    r2 = np.mod(0.5 + k * 0.7548776662466927, 1.0)
    flip = r1 + r2 > 1.0
    r1, r2 = np.where(flip, 1.0 - r1, r1), np.where(flip, 1.0 - r2, r2)
    pts = p[tri, 0] + r1[:, None] * (p[tri, 1] - p[tri, 0]) + r2[:, None] * (p[tri, 2] - p[tri, 0])
    return pts, tri


def mesh_solid(mesh: RawMesh, name: str | Path = "mesh", config: SolidConfig | None = None) -> MeshSolid:
    """The solid of ``mesh``: cleaned (and reduced when large), voxelised by winding number, with
    its bordering surface points and its coplanar face groups.

    Raises:
        PolysimError: when the mesh encloses no volume (every winding number below 1/2).
    """
    config = SolidConfig() if config is None else config
    vertices, faces = clean_mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    if len(faces) == 0:
        raise fail(name, "the mesh has no triangle of non-zero area")
    info = {"faces_read": int(len(mesh.faces)), "reduced": False}
    if len(faces) > config.max_faces:  # cells of half the grid's edge first, then quadrics keep the sharp edges
        cell = 0.5 * float(np.linalg.norm(np.ptp(vertices, axis=0))) / config.resolution
        vertices, faces = clean_mesh(*cluster_vertices(vertices, faces, cell))
        if len(faces) > config.max_faces:
            vertices, faces = clean_mesh(*reduce_mesh(vertices, faces, config.max_faces))
        info["reduced"] = True
    info["faces_used"] = int(len(faces))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    spacing = diag / config.resolution
    extent = hi - lo
    cells = np.prod(np.ceil(extent / spacing) + 3)
    if cells > config.max_cells:
        spacing *= (cells / config.max_cells) ** (1.0 / 3.0)
    shape = tuple(int(s) for s in np.ceil(extent / spacing) + 3)  # one empty layer around the mesh
    origin = lo - (np.array(shape) * spacing - extent) / 2.0 + 0.5 * spacing
    area = float(0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                               vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1).sum())
    count = int(min(config.max_surface, max(1000, config.surface_density * area / spacing**2)))
    pts, face_of = _surface_samples(vertices, faces, count)
    near = np.zeros(shape, dtype=bool)
    cell = np.clip(np.rint((np.vstack([vertices, pts]) - origin) / spacing).astype(np.int64), 0, np.array(shape) - 1)
    near[tuple(cell.T)] = True
    near = ndimage.binary_dilation(near)
    inside = _inside_grid(vertices, faces, origin, spacing, shape, near)
    if not inside.any():
        raise fail(name, "the mesh encloses no volume (a flat or open sheet: no point is inside it)")
    watertight = is_watertight(faces)
    # a face borders the solid when one of its sides is inside; its outward side is the other one
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    c = tri.mean(axis=1)
    delta = 0.25 * spacing
    side = winding_number(vertices, faces, np.vstack([c + delta * normal, c - delta * normal])).reshape(2, -1)
    border = side.max(axis=0) > 0.5
    outward = np.where((side[0] <= side[1])[:, None], normal, -normal)
    vnormal = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vnormal, faces[border, k], outward[border])
    used = np.linalg.norm(vnormal, axis=1) > 0.0
    vnormal[used] /= np.linalg.norm(vnormal[used], axis=1)[:, None]
    keep = border[face_of]
    surface = np.vstack([vertices[used], pts[keep]])
    surface_normals = np.vstack([vnormal[used], outward[face_of[keep]]])
    outer = (side[0] > 0.5) != (side[1] > 0.5)  # the solid on one side only: its true boundary
    on_outer = np.zeros(len(vertices), dtype=bool)
    on_outer[faces[outer].reshape(-1)] = True
    boundary = np.concatenate([on_outer[used], outer[face_of[keep]]])
    touched = inside.copy()  # distances to the solid count from its surface too (walls thinner than a cell)
    cell = np.clip(np.rint((surface - origin) / spacing).astype(np.int64), 0, np.array(shape) - 1)
    touched[tuple(cell.T)] = True
    outside_distance = ndimage.distance_transform_edt(~touched, sampling=spacing).astype(np.float32)
    if len(surface) < 4:
        raise fail(name, "the mesh's solid has too few surface points")
    signed = float(np.einsum("ij,ij->i", vertices[faces[:, 0]],
                             np.cross(vertices[faces[:, 1]], vertices[faces[:, 2]])).sum() / 6.0)
    info.update(volume=float(inside.sum()) * spacing**3, signed_volume=abs(signed), area=area,
                watertight=watertight, cells=int(np.prod(shape)), spacing=spacing)
    planes = coplanar_planes(vertices, faces, config)
    info["planar"] = bool(len(planes) <= config.max_planar_groups and
                          len(coplanar_planes(vertices, faces, SolidConfig(min_plane_area=0.0))) <= config.max_planar_groups)
    return MeshSolid(str(Path(str(name)).stem), vertices, faces, diag, origin, float(spacing), inside,
                     outside_distance, surface, surface_normals, boundary, planes, info)


def is_watertight(faces: np.ndarray) -> bool:
    """True when every edge is shared by exactly two triangles with opposite directions."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fwd = edges[:, 0] < edges[:, 1]
    key = np.where(fwd[:, None], edges, edges[:, ::-1])
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts != 2):
        return False
    balance = np.bincount(inverse.reshape(-1), np.where(fwd, 1, -1), minlength=len(uniq))
    return bool(np.all(balance == 0))


def load_mesh_solid(path: str | Path, config: SolidConfig | None = None) -> MeshSolid:
    """Read a mesh file and return its solid; a clear one-line error when the file is not a mesh."""
    from polysim.io import check_mesh, read_raw

    raw = read_raw(path)
    if not isinstance(raw, RawMesh):
        raise fail(path, "is a point cloud, not a mesh")
    check_mesh(path, raw)
    try:
        return mesh_solid(raw, path, config)
    except MemoryError:
        raise fail(path, "not enough memory to voxelise the mesh") from None


def is_mesh_file(path: str | Path) -> bool:
    """True when ``path`` holds a mesh (by extension; PLY by its header's face element)."""
    suffix = Path(path).suffix.lower()
    if suffix in (".obj", ".stl", ".off", ".glb", ".gltf"):
        return True
    if suffix == ".ply":
        try:
            head = Path(path).read_bytes()[:4096]
        except OSError:
            return False
        end = head.find(b"end_header")
        return bool(end > 0 and b"element face" in head[:end] and not b"element face 0" in head[:end])
    return False


__all__ = ["SolidConfig", "MeshSolid", "mesh_solid", "load_mesh_solid", "winding_number", "is_mesh_file"]
