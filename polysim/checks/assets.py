"""Collision assets read for the checks (MJCF, URDF, glTF, ``.polytopes.json``, meshes, parts) as one ``Asset``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from polysim.checks.config import FLOAT32, FLOAT64
from polysim.errors import PolysimError
from polysim.geometry.mass import union_mass_properties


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
    precision: float = FLOAT64  # unit roundoff of the stored vertex coordinates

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


def asset_from_parts(parts: Sequence[trimesh.Trimesh], name: str = "parts", density: float = 1000.0,
                     precision: float = FLOAT64) -> Asset:
    """Parts as mesh geoms with the union's mass properties (overlaps counted once); ``precision``:
    the unit roundoff their coordinates were stored with."""
    if len(parts) == 0:
        raise PolysimError(f"{name}: no parts to check")
    geoms = tuple(
        Geom(p.metadata.get("name", f"part{i:02d}"), "mesh", np.zeros(3), np.array([1.0, 0, 0, 0]),
             np.zeros(3), np.asarray(p.vertices, float), np.asarray(p.faces, np.int64), i, precision=precision)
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
                              model.geom_friction[g].copy(), FLOAT32))  # MuJoCo stores float32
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
    exact = path.is_file() and path.name.lower().endswith(".json")
    return asset_from_parts(read_parts(path), path.name.split(".")[0] or "parts", density,
                            FLOAT64 if exact else FLOAT32)
