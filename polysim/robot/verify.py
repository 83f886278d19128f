"""Does the new robot behave like the source? Loads in MuJoCo, pybullet and yourdfpy, counts,
forward kinematics of random configurations, and which links touch in the starting pose."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from polysim.errors import PolysimError


@dataclass(frozen=True)
class Contact:
    """Two bodies whose collision geoms overlap in the starting pose."""

    body1: str
    body2: str
    depth: float
    adjacent: bool
    filtered: bool  # MuJoCo skips the pair already (parent-child filter or an explicit exclude)


def mujoco_model(path: Path):
    import mujoco

    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:
        raise PolysimError(f"{path}: MuJoCo cannot load it ({str(exc).splitlines()[0]})") from exc


def start_contacts(path: Path) -> list[Contact]:
    """Overlapping body pairs of the model at ``qpos0`` (every pair, with the parent filter off)."""
    import mujoco

    model = mujoco_model(path)
    filter_parent = not (model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    excluded = set(int(s) for s in model.exclude_signature)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    deepest: dict[tuple[int, int], float] = {}
    for c in data.contact[:data.ncon]:
        b1, b2 = sorted((int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])))
        if c.dist < 0:
            deepest[(b1, b2)] = min(deepest.get((b1, b2), 0.0), float(c.dist))
    out = []
    for (b1, b2), depth in sorted(deepest.items()):
        adjacent = model.body_parentid[b2] == b1 or model.body_parentid[b1] == b2
        filtered = ((b1 << 16) + b2) in excluded or (adjacent and filter_parent and b1 != 0)
        out.append(Contact(model.body(b1).name or "world", model.body(b2).name or "world", -depth, bool(adjacent),
                           bool(filtered)))
    return out


def counts(path: Path) -> dict[str, int]:
    """Bodies and joints as each client that reads the format sees them."""
    model = mujoco_model(path)
    result = {"mujoco_bodies": int(model.nbody), "mujoco_joints": int(model.njnt), "mujoco_actuators": int(model.nu),
              "mujoco_sites": int(model.nsite), "mujoco_excludes": int(model.nexclude)}
    if path.suffix.lower() == ".urdf":
        robot = _yourdfpy(path)
        result.update(yourdfpy_links=len(robot.link_map), yourdfpy_joints=len(robot.joint_map))
        with _pybullet() as pb:
            uid = pb.loadURDF(str(path), useFixedBase=True)
            result["pybullet_joints"] = int(pb.getNumJoints(uid))
    return result


def _yourdfpy(path: Path):
    import yourdfpy

    return yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True,
                              build_collision_scene_graph=False, load_collision_meshes=False)


class _pybullet:
    """A private DIRECT pybullet connection for the ``with`` block."""

    def __enter__(self):
        import pybullet
        import pybullet_utils.bullet_client as bc

        self.client = bc.BulletClient(connection_mode=pybullet.DIRECT)
        return self.client

    def __exit__(self, *exc):
        self.client.disconnect()


def fk_difference(source: Path, new: Path, configurations: int = 10, seed: int = 0, package_paths=()) -> float:
    """Largest difference of any link's pose (position, and rotation-matrix entries) between the two
    models over ``configurations`` random joint vectors within the limits (yourdfpy and pybullet
    for URDF, MuJoCo for MJCF)."""
    rng = np.random.default_rng(seed)
    if source.suffix.lower() != ".urdf":
        return _fk_mujoco(source, new, configurations, rng)
    a, b = _yourdfpy(source), _yourdfpy(new)
    worst = 0.0
    configs = []
    for _ in range(configurations):
        q = []
        for name in a.actuated_joint_names:
            limit = a.joint_map[name].limit
            lo, hi = (-np.pi, np.pi) if limit is None or limit.lower is None or limit.upper is None or \
                limit.lower >= limit.upper else (limit.lower, limit.upper)
            q.append(rng.uniform(lo, hi))
        configs.append(np.array(q))
        a.update_cfg(configs[-1])
        b.update_cfg(configs[-1])
        for link in a.link_map:
            worst = max(worst, float(np.abs(a.get_transform(link) - b.get_transform(link)).max()))
    return max(worst, _fk_pybullet(source, new, a.actuated_joint_names, configs, package_paths))


def resolved_copy(source: Path, folder: Path, package_paths=()) -> Path:
    """A copy of the URDF ``source`` in ``folder`` whose mesh file names are absolute paths, for
    clients that cannot resolve ``package://`` themselves."""
    from lxml import etree

    from polysim.robot.model import resolve_mesh

    tree = etree.parse(str(source))
    for mesh in tree.getroot().iter("mesh"):
        if mesh.get("filename"):
            mesh.set("filename", str(resolve_mesh(mesh.get("filename"), source.parent, package_paths)))
    path = folder / f"resolved_{source.name}"
    tree.write(str(path))
    return path


def _fk_pybullet(source: Path, new: Path, names: list[str], configs: list[np.ndarray], package_paths=()) -> float:
    import tempfile

    worst = 0.0
    with _pybullet() as pb, tempfile.TemporaryDirectory(prefix="polysim-fk-") as tmp:
        ids = [pb.loadURDF(str(p), useFixedBase=True) for p in (resolved_copy(source, Path(tmp), package_paths), new)]
        index = {pb.getJointInfo(ids[0], j)[1].decode(): j for j in range(pb.getNumJoints(ids[0]))}
        for q in configs:
            for uid in ids:
                for name, value in zip(names, q):
                    pb.resetJointState(uid, index[name], float(value))
            for j in range(pb.getNumJoints(ids[0])):
                a, b = (pb.getLinkState(uid, j, computeForwardKinematics=True) for uid in ids)
                worst = max(worst, float(np.abs(np.r_[a[4], a[5]] - np.r_[b[4], b[5]]).max()))
    return worst


def _fk_mujoco(source: Path, new: Path, configurations: int, rng: np.random.Generator) -> float:
    import mujoco

    a, b = mujoco_model(source), mujoco_model(new)
    da, db = mujoco.MjData(a), mujoco.MjData(b)
    worst = 0.0
    for _ in range(configurations):
        q = a.qpos0.copy()
        for j in range(a.njnt):
            if a.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                lo, hi = a.jnt_range[j] if a.jnt_limited[j] else (-np.pi, np.pi)
                q[a.jnt_qposadr[j]] = rng.uniform(lo, hi)
        da.qpos[:], db.qpos[:] = q, q
        mujoco.mj_kinematics(a, da)
        mujoco.mj_kinematics(b, db)
        worst = max(worst, float(np.abs(da.xpos - db.xpos).max()), float(np.abs(da.xmat - db.xmat).max()))
    return worst
