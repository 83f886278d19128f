"""Physics checks of a collision asset in MuJoCo: GJK-friendly convexity per part and drop tests.

``check_asset(path)`` reads an MJCF (.xml), URDF, glTF (.glb), ``.polytopes.json``, a mesh file or
a folder of part meshes; ``check_parts(parts)`` takes ``trimesh`` parts; ``quick_check(parts)`` is
the short version ``polysim reconstruct`` prints. Every threshold is a fraction of the object's
bounding-box diagonal (or a time in seconds), so scaling or moving an asset does not change a verdict,
except that MuJoCo's soft contacts penetrate by an absolute ~0.1 mm at rest (default ``solref``),
which matters only for objects a few millimetres across.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from exporters.common import fmt_floats as _fmt

from polysim.errors import PolysimError, printable
from polysim.geometry.polytope import Polytope

ORIENTATIONS = ("flat", "edge", "corner", "random")


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds of ``polysim check``. Lengths are fractions of the object's bbox diagonal.

    convex_tol: a vertex may lie outside a face plane of its part by this much (fraction of the
        part's diagonal) and the part still counts as convex.
    duplicate_tol: two vertices closer than this (fraction of the part's diagonal) are duplicates.
    min_face_area: smallest allowed triangle area as a fraction of diagonal²; the absolute floor is
        MuJoCo's ``mjMINVAL`` (1e-15), below which MuJoCo treats a face as degenerate.
    max_vertices, max_faces: per-part budget (64: the PhysX GPU convex limit); faces are polygons
        (coplanar triangles merged).
    warn_thinness: in-sphere radius / largest extent (diameter) below which a part is flagged
        thin (1/100, PhysX's thin-part warning); a warning, not a failure: hand-made assets such as
        a tray's walls sit just under it and simulate fine.
    min_thinness: the same ratio below which a part is a sliver and fails (1/500: contacts on
        such a part jitter and GJK loses precision).
    orientations: drop-test starts: "flat" (as authored), "edge" (45° about x), "corner" (a body
        diagonal pointing down), "random" (``n_random`` uniform rotations from ``random_state``).
    drop_height: gap between the lowest point and the floor at release.
    duration: simulated seconds per drop; rest_window: the final seconds judged "at rest".
    settle_speed: the object is settled once |v_com| + |ω|·diag/2 stays below this (diag per s).
    max_rest_penetration, max_peak_penetration: floor penetration at rest / at any time.
    max_drift, max_jitter: frame travel and its standard deviation over the rest window.
    max_energy_gain: rise of kinetic + potential energy above its starting value, as a fraction of
        m·g·diag (a passive drop must never gain energy beyond numerical noise).
    max_height_diff, max_angle_diff: comparison mode, resting frame height (fraction of diagonal)
        and orientation (degrees) against the reference, judged on ``compare_orientations``.
    density: kg/length³ for assets without mass (meshes, parts, massless URDF links).
    """

    convex_tol: float = 1e-6
    duplicate_tol: float = 1e-9
    min_face_area: float = 1e-12
    max_vertices: int = 64
    max_faces: int = 64
    warn_thinness: float = 0.01
    min_thinness: float = 0.002
    orientations: tuple[str, ...] = ORIENTATIONS
    n_random: int = 1
    random_state: int = 0
    drop_height: float = 0.05
    duration: float = 3.0
    rest_window: float = 1.0
    timestep: float = 0.002
    settle_speed: float = 0.01
    max_rest_penetration: float = 0.01
    max_peak_penetration: float = 0.1
    max_drift: float = 1e-3
    max_jitter: float = 5e-4
    max_energy_gain: float = 1e-3
    max_height_diff: float = 0.02
    max_angle_diff: float = 5.0
    compare_orientations: tuple[str, ...] = ("flat",)
    density: float = 1000.0


# 4 s: a part released on a tilted face tumbles before it rests (the demo bracket needs ~2.5 s)
QUICK = CheckConfig(orientations=("flat", "corner"), duration=4.0, rest_window=0.5)


# ---------------------------------------------------------------------------- the asset model
@dataclass(frozen=True)
class Geom:
    """One collision geom in the asset's frame: a mesh (vertices, faces) or a MuJoCo primitive."""

    name: str
    kind: str  # "mesh" or a MuJoCo primitive type name ("box", "sphere", ...)
    pos: np.ndarray
    quat: np.ndarray  # w x y z
    size: np.ndarray
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    mesh_id: int = -1
    friction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.005, 0.0001]))

    def surface(self) -> trimesh.Trimesh:
        """A mesh of the geom's surface in the asset frame (primitives tessellated)."""
        if self.kind == "mesh":
            mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        elif self.kind == "box":
            mesh = trimesh.creation.box(extents=2 * self.size[:3])
        elif self.kind == "sphere":
            mesh = trimesh.creation.icosphere(2, radius=self.size[0])
        elif self.kind == "ellipsoid":
            mesh = trimesh.creation.icosphere(2)
            mesh.apply_scale(self.size[:3])
        elif self.kind in ("capsule", "cylinder"):
            make = trimesh.creation.capsule if self.kind == "capsule" else trimesh.creation.cylinder
            mesh = make(height=2 * self.size[1], radius=self.size[0])
            if self.kind == "capsule":
                mesh.apply_translation((0, 0, -self.size[1]))  # trimesh capsules start at z=0
        else:
            raise PolysimError(f"geom {self.name!r}: unsupported collision type {self.kind!r}")
        if self.kind != "mesh":
            transform = np.eye(4)
            transform[:3, :3] = Rotation.from_quat(self.quat, scalar_first=True).as_matrix()
            transform[:3, 3] = self.pos
            mesh.apply_transform(transform)
        return mesh


@dataclass(frozen=True)
class Asset:
    """A rigid collision model: geoms in one frame plus mass properties (None: from geoms)."""

    name: str
    geoms: tuple[Geom, ...]
    mass: float | None = None
    com: np.ndarray | None = None
    inertia: np.ndarray | None = None  # (3, 3) about the centre of mass, asset-frame axes
    issues: tuple[str, ...] = ()

    @property
    def points(self) -> np.ndarray:
        return np.vstack([g.surface().vertices for g in self.geoms])

    @property
    def diagonal(self) -> float:
        pts = self.points
        return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))


def asset_from_parts(parts: Sequence[trimesh.Trimesh], name: str = "parts", density: float = 1000.0) -> Asset:
    """Parts as mesh geoms with the union's mass properties (overlaps counted once)."""
    from exporters.inertia import union_mass_properties

    if len(parts) == 0:
        raise PolysimError(f"{name}: no parts to check")
    geoms = tuple(
        Geom(p.metadata.get("name", f"part{i:02d}"), "mesh", np.zeros(3), np.array([1.0, 0, 0, 0]),
             np.zeros(3), np.asarray(p.vertices, float), np.asarray(p.faces, np.int64), i)
        for i, p in enumerate(parts))
    try:
        props = union_mass_properties(parts, density=density)
    except PolysimError:
        return Asset(name, geoms)  # not closed: MuJoCo computes mass from the geoms
    return Asset(name, geoms, props.mass, props.com, props.inertia)


_PRIMITIVES = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
               int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
               int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid", int(mujoco.mjtGeom.mjGEOM_MESH): "mesh"}


def asset_from_mujoco(path: Path) -> Asset:
    """The collision geoms of an MJCF or URDF file (MuJoCo's own parser), in the world frame at
    ``qpos0``, and the composite mass of its bodies. Floors (planes, height fields) are ignored."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        spec.compiler.fusestatic = False  # URDF links stay bodies, with their inertials
        model = spec.compile()
    except Exception as exc:
        raise PolysimError(f"{path}: MuJoCo cannot compile it: {' '.join(str(exc).split())}") from exc
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    # express everything in the frame of the free body when there is one (the object's own frame)
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    frame_pos, frame_rot = np.zeros(3), np.eye(3)
    if free:
        body = model.jnt_bodyid[free[0]]
        frame_pos, frame_rot = data.xpos[body].copy(), data.xmat[body].reshape(3, 3).copy()

    def local(points: np.ndarray) -> np.ndarray:
        return (points - frame_pos) @ frame_rot

    geoms, issues, users = [], [], {}
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue  # visual only
        kind = _PRIMITIVES.get(int(model.geom_type[g]))
        if kind is None:
            continue  # planes and height fields are the world, not the object
        rot = frame_rot.T @ data.geom_xmat[g].reshape(3, 3)
        pos = local(data.geom_xpos[g])
        name = model.geom(g).name or f"geom{g}"
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.ravel())
        if kind == "mesh":
            m = model.geom_dataid[g]
            users.setdefault(m, []).append(name)
            v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
            f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
            verts = model.mesh_vert[v0:v0 + nv].astype(np.float64) @ rot.T + pos
            geoms.append(Geom(name, kind, pos, quat, model.geom_size[g].copy(),
                              verts, model.mesh_face[f0:f0 + nf].astype(np.int64), int(m),
                              model.geom_friction[g].copy()))
        else:
            geoms.append(Geom(name, kind, pos, quat, model.geom_size[g].copy(), friction=model.geom_friction[g].copy()))
    for m, names in users.items():
        if len(names) > 1:
            issues.append(f"mesh asset {model.mesh(m).name!r} shared by collision geoms {', '.join(names)} "
                          "(MuJoCo hulls each asset once: give every part its own mesh)")
    if not geoms:
        raise PolysimError(f"{path}: no collision geoms found")
    mass = float(model.body_mass[1:].sum())
    if mass <= 0:
        return Asset(Path(path).stem, tuple(geoms), issues=tuple(issues))
    xipos = local(data.xipos)
    com = (model.body_mass[1:, None] * xipos[1:]).sum(axis=0) / mass
    inertia = np.zeros((3, 3))
    for b in range(1, model.nbody):  # parallel-axis sum over the (few) bodies
        rot = frame_rot.T @ data.ximat[b].reshape(3, 3)
        r = xipos[b] - com
        inertia += rot @ np.diag(model.body_inertia[b]) @ rot.T
        inertia += model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return Asset(Path(path).stem, tuple(geoms), mass, com, inertia, tuple(issues))


def load_asset(path, density: float = 1000.0) -> Asset:
    """Any supported asset file or folder as an ``Asset`` (see the module doc for formats)."""
    from exporters import read_parts

    path = Path(path)
    if not path.exists():
        raise PolysimError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix.lower() in (".xml", ".urdf", ".mjcf"):
        return asset_from_mujoco(path)
    return asset_from_parts(read_parts(path), path.name.split(".")[0] or "parts", density)


# ---------------------------------------------------------------------------- convexity report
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


def part_report(mesh: trimesh.Trimesh, name: str, config: CheckConfig = CheckConfig()) -> PartReport:
    """Convexity, closure, winding, degeneracy, budget and thinness of one collision mesh."""
    verts = np.asarray(mesh.vertices, np.float64)
    if len(verts):  # centred: every measure is translation-invariant, and qhull keeps its digits far out
        verts = verts - (0.5 * verts.min(axis=0) + 0.5 * verts.max(axis=0))
    faces = np.asarray(mesh.faces, np.int64)
    diag = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0))) if len(verts) else 0.0
    if len(verts) < 4 or len(faces) < 4 or diag <= 0:
        return PartReport(name, len(verts), len(faces), len(faces), False, False, 0.0, np.inf, 0,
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
    convexity_error = float(max(outside.max(), 0.0) / diag)
    pairs = cKDTree(verts).query_pairs(config.duplicate_tol * diag)
    duplicates = len({j for _, j in pairs})
    try:
        extreme = trimesh.convex.convex_hull(verts / diag).vertices * diag  # unit scale: trimesh's tolerances
    except Exception:  # flat input: qhull refuses
        extreme = verts
    non_extreme = max(len(verts) - duplicates - len(extreme), 0)
    n_polygons = len(raw.facets) + len(faces) - sum(len(f) for f in raw.facets)
    diameter = float(pdist(extreme).max())  # the farthest pair is a pair of hull vertices
    thinness = Polytope(np.c_[normals, offsets]).inradius / diameter if convexity_error <= config.convex_tol else 0.0
    mj_hull, mj_error = _mujoco_hull_vertices(verts, faces)

    fail = []
    if not closed:
        fail.append("not closed (open or inconsistently wound surface)")
    elif not outward:
        fail.append("faces wound inward (negative volume)")
    if convexity_error > config.convex_tol:
        fail.append(f"not convex: a vertex lies {convexity_error:.2g} x diagonal outside a face plane")
    if duplicates:
        fail.append(f"{duplicates} duplicate vertices")
    if non_extreme:
        fail.append(f"{non_extreme} collinear/coplanar/interior vertices (not hull vertices)")
    if min_area <= max(mujoco.mjMINVAL, config.min_face_area * diag**2):
        fail.append(f"degenerate face: area {min_area:.2g} below MuJoCo's threshold")
    if len(verts) > config.max_vertices:
        fail.append(f"{len(verts)} vertices over the budget of {config.max_vertices}")
    if n_polygons > config.max_faces:
        fail.append(f"{n_polygons} faces over the budget of {config.max_faces}")
    warn = []
    if convexity_error <= config.convex_tol:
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
                      convexity_error, duplicates, non_extreme, min_area / diag**2, thinness,
                      mj_hull, tuple(fail), tuple(warn))


# ---------------------------------------------------------------------------- drop tests
@dataclass(frozen=True)
class DropReport:
    """One drop onto a plane. Lengths are fractions of the diagonal, times in seconds."""

    orientation: str
    settle_time: float  # inf when it never settles
    peak_penetration: float
    rest_penetration: float
    drift: float
    jitter: float
    energy_gain: float  # fraction of m·g·diag
    nonfinite: bool
    warnings: dict[str, int]
    rest_height: float  # frame origin height above the floor / diagonal
    rest_com_height: float  # centre of mass height above the floor, length units
    rest_position: tuple[float, float, float]  # frame origin, length units
    rest_quat: tuple[float, float, float, float]  # frame orientation, w x y z
    failures: tuple[str, ...]

    @property
    def passed(self) -> bool:
        return not self.failures


def _orientations(config: CheckConfig) -> list[tuple[str, np.ndarray]]:
    out = []
    rng = np.random.default_rng(config.random_state)
    for name in config.orientations:
        if name == "flat":
            out.append((name, np.eye(3)))
        elif name == "edge":
            out.append((name, Rotation.from_euler("x", 45, degrees=True).as_matrix()))
        elif name == "corner":  # (1, 1, 1) points straight down
            out.append((name, Rotation.align_vectors([[0, 0, -1]], [[1, 1, 1]])[0].as_matrix()))
        elif name == "random":
            for k in range(config.n_random):
                rot = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
                out.append((f"random{k}" if config.n_random > 1 else "random", rot))
        else:
            raise PolysimError(f"unknown drop orientation {name!r}; choose from {', '.join(ORIENTATIONS)}")
    return out


def drop_scene(asset: Asset, rot: np.ndarray, config: CheckConfig) -> mujoco.MjModel:
    """A floor and the asset on a free body, rotated by ``rot``, its lowest point ``drop_height``
    above the floor. Meshes are inlined; each mesh geom gets its own asset, as MuJoCo needs."""
    pts = asset.points @ rot.T
    diag = asset.diagonal
    pos = np.array([0.0, 0.0, config.drop_height * diag - pts[:, 2].min()])
    quat = Rotation.from_matrix(rot).as_quat(scalar_first=True)
    meshes, geoms = [], []
    for i, g in enumerate(asset.geoms):
        common = f'friction="{_fmt(g.friction)}"'
        if g.kind == "mesh":
            meshes.append(f'<mesh name="m{i}" vertex="{_fmt(g.vertices)}" face="{_fmt(g.faces)}"/>')
            geoms.append(f'<geom type="mesh" mesh="m{i}" {common}/>')
        else:
            geoms.append(f'<geom type="{g.kind}" size="{_fmt(g.size)}" pos="{_fmt(g.pos)}" '
                         f'quat="{_fmt(g.quat)}" {common}/>')
    inertial = ""
    if asset.mass:
        i = asset.inertia
        inertial = (f'<inertial pos="{_fmt(asset.com)}" mass="{asset.mass:.9g}" fullinertia="'
                    f'{_fmt([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])}"/>')
    xml = f"""<mujoco model="drop">
  <option timestep="{config.timestep}"><flag energy="enable"/></option>
  <compiler angle="radian"/>
  <default><geom density="{config.density}"/></default>
  <asset>{''.join(meshes)}</asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    <body name="object" pos="{_fmt(pos)}" quat="{_fmt(quat)}"><freejoint/>{inertial}{''.join(geoms)}</body>
  </worldbody>
</mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def drop_test(asset: Asset, orientation: str, rot: np.ndarray, config: CheckConfig = CheckConfig()) -> DropReport:
    """Release the asset and judge the landing and the rest (see ``CheckConfig``)."""
    diag = asset.diagonal
    try:
        model = drop_scene(asset, rot, config)
    except Exception as exc:
        msg = f"MuJoCo cannot build the drop scene: {str(exc).splitlines()[0]}"
        return DropReport(orientation, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, False, {},
                          np.nan, np.nan, (np.nan,) * 3, (np.nan,) * 4, (msg,))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    body = model.body("object").id
    mass = float(model.body_mass[body])
    steps = int(round(config.duration / model.opt.timestep))
    frame = np.zeros((steps, 3))
    speed = np.zeros(steps)
    penetration = np.zeros(steps)
    energy = np.zeros(steps)
    e0 = float(data.energy.sum())
    nonfinite = False
    for k in range(steps):  # a loop over time steps (the simulation itself), not over points
        mujoco.mj_step(model, data)
        if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
            nonfinite = True
            frame, speed, penetration, energy = frame[:k], speed[:k], penetration[:k], energy[:k]
            break
        frame[k] = data.xpos[body]
        speed[k] = np.linalg.norm(data.qvel[:3]) + np.linalg.norm(data.qvel[3:6]) * diag / 2
        if data.ncon:
            penetration[k] = max(0.0, -float(data.contact.dist[:data.ncon].min()))
        energy[k] = data.energy.sum()
    warnings = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}
    dt = model.opt.timestep
    window = max(1, int(round(config.rest_window / dt)))
    moving = np.flatnonzero(speed >= config.settle_speed * diag)
    settle = (moving[-1] + 1) * dt if len(moving) else 0.0
    if nonfinite or (len(moving) and moving[-1] >= len(speed) - 1):
        settle = np.inf
    rest = frame[-window:] if len(frame) else np.full((1, 3), np.nan)
    drift = float(np.linalg.norm(rest[-1] - rest[0]) / diag)
    jitter = float(rest.std(axis=0).max() / diag)
    peak = float(penetration.max() / diag) if len(penetration) else np.inf
    rest_pen = float(penetration[-window:].mean() / diag) if len(penetration) else np.inf
    gain = float((energy.max() - e0) / (mass * 9.81 * diag)) if len(energy) else np.inf
    quat = tuple(float(v) for v in data.xquat[body])

    fail = []
    if nonfinite:
        fail.append("simulation blew up (NaN/inf state)")
    if warnings:
        fail.append("MuJoCo warnings: " + ", ".join(f"{k} x{v}" for k, v in warnings.items()))
    if settle > config.duration - config.rest_window:
        fail.append(f"does not settle within {config.duration - config.rest_window:g} s")
    if peak > config.max_peak_penetration:
        fail.append(f"peak penetration {peak:.2g} x diagonal > {config.max_peak_penetration:g}")
    if rest_pen > config.max_rest_penetration:
        fail.append(f"resting penetration {rest_pen:.2g} x diagonal > {config.max_rest_penetration:g}")
    if drift > config.max_drift:
        fail.append(f"drifts {drift:.2g} x diagonal in the last {config.rest_window:g} s")
    if jitter > config.max_jitter:
        fail.append(f"jitters {jitter:.2g} x diagonal at rest")
    if gain > config.max_energy_gain:
        fail.append(f"gains energy ({gain:.2g} x m·g·diagonal)")
    return DropReport(orientation, float(settle), peak, rest_pen, drift, jitter, gain, nonfinite,
                      warnings, float(data.xpos[body][2] / diag), float(data.xipos[body][2]), tuple(float(v) for v in data.xpos[body]),
                      quat, tuple(fail))


# ---------------------------------------------------------------------------- whole reports
@dataclass(frozen=True)
class Comparison:
    """Resting pose of the asset against a reference, per drop orientation."""

    orientation: str
    height_diff: float  # |frame height - reference frame height| / diagonal
    angle_diff: float  # degrees between the resting orientations
    judged: bool  # part of the verdict (``CheckConfig.compare_orientations``)
    failures: tuple[str, ...]


@dataclass(frozen=True)
class CheckReport:
    """Everything ``polysim check`` found; ``passed`` only when every check passes."""

    name: str
    diagonal: float
    mass: float | None
    issues: tuple[str, ...]  # asset-level problems (e.g. shared mesh assets)
    parts: tuple[PartReport, ...]
    drops: tuple[DropReport, ...]
    comparisons: tuple[Comparison, ...] = ()
    reference: str | None = None

    @property
    def passed(self) -> bool:
        return (not self.issues and all(p.passed for p in self.parts) and all(d.passed for d in self.drops)
                and all(not c.failures for c in self.comparisons))

    def to_dict(self) -> dict:
        out = asdict(self)
        out["passed"] = self.passed
        return _jsonable(out)

    def to_json(self) -> str:
        # ASCII-only, and DEL (which json leaves raw) escaped too: names from the file cannot drive a terminal
        return json.dumps(self.to_dict(), indent=2, allow_nan=False).replace("\x7f", "\\u007f")

    def table(self) -> str:
        """A readable summary: one line per part and per drop, then the failures."""
        lines = [f"{self.name}: diagonal {self.diagonal:.4g}, mass {self.mass if self.mass is None else round(self.mass, 6)}"]
        lines.append(f"{'part':24s} {'verts':>5s} {'faces':>5s} {'convex err':>10s} {'thin':>7s} {'mj hull':>7s}  result")
        for p in self.parts:
            lines.append(f"{p.name[:24]:24s} {p.vertices:5d} {p.faces:5d} {p.convexity_error:10.2g} "
                         f"{p.thinness:7.3f} {p.mujoco_hull_vertices:7d}  {'ok' if p.passed else 'FAIL'}")
        lines.append(f"{'drop':10s} {'settle s':>8s} {'peak pen':>9s} {'rest pen':>9s} {'drift':>8s} "
                     f"{'jitter':>8s} {'E gain':>8s} {'com z':>8s}  result")
        for d in self.drops:
            lines.append(f"{d.orientation:10s} {d.settle_time:8.3f} {d.peak_penetration:9.2g} "
                         f"{d.rest_penetration:9.2g} {d.drift:8.2g} {d.jitter:8.2g} {d.energy_gain:8.2g} "
                         f"{d.rest_com_height:8.4g}  {'ok' if d.passed else 'FAIL'}")
        for c in self.comparisons:
            lines.append(f"vs {self.reference} [{c.orientation}]: height diff {c.height_diff:.3g} x diag, "
                         f"angle diff {c.angle_diff:.3g} deg  {'ok' if not c.failures else 'FAIL'}"
                         f"{'' if c.judged else ' (not judged)'}")
        problems = [*self.issues, *(f"{p.name}: {f}" for p in self.parts for f in p.failures),
                    *(f"drop {d.orientation}: {f}" for d in self.drops for f in d.failures),
                    *(f"compare {c.orientation}: {f}" for c in self.comparisons for f in c.failures)]
        lines += [f"  - {msg}" for msg in problems]
        lines += [f"  - warning: {p.name}: {w}" for p in self.parts for w in p.warnings]
        lines.append("PASS" if self.passed else "FAIL")
        return "\n".join(printable(line) for line in lines)  # names come from the file: no escapes


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if np.isfinite(v) else (None if np.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(value, np.integer):
        return int(value)
    return value


def _compare(drops: Sequence[DropReport], ref: Sequence[DropReport], diag: float,
             config: CheckConfig) -> tuple[Comparison, ...]:
    out = []
    for d, r in zip(drops, ref):
        height = abs(d.rest_position[2] - r.rest_position[2]) / diag
        q_a = Rotation.from_quat(d.rest_quat, scalar_first=True)
        q_b = Rotation.from_quat(r.rest_quat, scalar_first=True)
        angle = float(np.degrees((q_a.inv() * q_b).magnitude()))
        judged = d.orientation in config.compare_orientations
        fail = []
        if judged and not height <= config.max_height_diff:
            fail.append(f"rests {height:.2g} x diagonal higher/lower than the reference")
        if judged and not angle <= config.max_angle_diff:
            fail.append(f"rests {angle:.3g} degrees away from the reference orientation")
        out.append(Comparison(d.orientation, float(height), angle, judged, tuple(fail)))
    return tuple(out)


def check(asset: Asset, config: CheckConfig = CheckConfig(), reference: Asset | None = None) -> CheckReport:
    """Convexity report of every mesh geom, the drop tests, and optionally the comparison."""
    parts = tuple(part_report(g.surface(), g.name, config) for g in asset.geoms if g.kind == "mesh")
    turns = _orientations(config)
    drops = tuple(drop_test(asset, name, rot, config) for name, rot in turns)
    comparisons: tuple[Comparison, ...] = ()
    if reference is not None:
        ref_drops = [drop_test(reference, name, rot, config) for name, rot in turns]
        comparisons = _compare(drops, ref_drops, asset.diagonal, config)
    return CheckReport(asset.name, asset.diagonal, asset.mass, asset.issues, parts, drops, comparisons,
                       reference.name if reference is not None else None)


def check_parts(parts: Sequence[trimesh.Trimesh], config: CheckConfig = CheckConfig(),
                reference: Sequence[trimesh.Trimesh] | None = None, name: str = "parts") -> CheckReport:
    """``check`` for convex parts given as meshes (mass of their union at ``config.density``)."""
    ref = asset_from_parts(reference, "reference", config.density) if reference is not None else None
    return check(asset_from_parts(parts, name, config.density), config, ref)


def quick_check(parts: Sequence[trimesh.Trimesh], config: CheckConfig = QUICK) -> CheckReport:
    """The short check ``polysim reconstruct`` prints: convexity plus a flat and a corner drop."""
    return check_parts(parts, config)


def check_asset(path, reference=None, config: CheckConfig = CheckConfig()) -> CheckReport:
    """``check`` for an asset on disk, optionally against a reference asset on disk."""
    ref = load_asset(reference, config.density) if reference is not None else None
    return check(load_asset(path, config.density), config, ref)
