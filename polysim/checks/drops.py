"""Drop tests in MuJoCo: the asset dropped on a floor in several orientations must settle and stay put."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from polysim.checks.assets import Asset
from polysim.checks.config import GRAVITY, ORIENTATIONS, CheckConfig
from polysim.errors import PolysimError
from polysim.util.text import fmt_floats as _fmt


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


#: Longest drop simulated (steps); beyond it a drop fails with its reason instead of running for days.
MAX_STEPS = 2_000_000

def orientations(config: CheckConfig) -> list[tuple[str, np.ndarray]]:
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


def time_scale(diagonal: float, config: CheckConfig) -> float:
    """The object's time scale T = √(diagonal/g) in seconds, at least ``config.min_time_scale``."""
    return max(float(np.sqrt(diagonal / GRAVITY)), config.min_time_scale)


def drop_test(asset: Asset, orientation: str, rot: np.ndarray, config: CheckConfig = CheckConfig()) -> DropReport:
    """Release the asset and judge the landing and the rest (see ``CheckConfig``). The simulation
    stops once the body has rested for a whole window: moving less than ``settle_motion`` and its
    energy no longer falling; it fails when that has not happened within ``max_scales`` time scales."""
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
    dt = model.opt.timestep
    scale = time_scale(diag, config)
    steps = int(np.ceil(config.max_scales * scale / dt))
    window = max(2, int(round(config.rest_scales * scale / dt)))
    if steps > MAX_STEPS:  # a drop lasts time scales of the object's size: 1e12 m would need 1e10 steps
        msg = f"a drop of an object {diag:.3g} across needs {steps} steps of {dt:g} s; more than {MAX_STEPS} are not simulated"
        return DropReport(orientation, np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, False, {},
                          np.nan, np.nan, (np.nan,) * 3, (np.nan,) * 4, (msg,))
    calm_motion = config.settle_motion * diag
    calm_energy = config.settle_energy * mass * GRAVITY * diag
    frame = np.zeros((steps, 3))
    marks = np.zeros((steps, 9))  # the frame origin and two points on the body's axes
    penetration = np.zeros(steps)
    energy = np.zeros(steps)
    e0 = float(data.energy.sum())
    nonfinite = False
    touched = -1  # first step with a contact
    rested = -1  # last step of the first calm window
    for k in range(steps):  # a loop over time steps (the simulation itself), not over points
        mujoco.mj_step(model, data)
        if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
            nonfinite = True
            frame, marks, penetration, energy = frame[:k], marks[:k], penetration[:k], energy[:k]
            break
        frame[k] = data.xpos[body]
        axes = data.xmat[body].reshape(3, 3)[:, :2].T * (diag / 2)
        marks[k] = np.r_[frame[k], frame[k] + axes[0], frame[k] + axes[1]]
        if data.ncon:
            penetration[k] = max(0.0, -float(data.contact.dist[:data.ncon].min()))
            touched = k if touched < 0 else touched
        energy[k] = data.energy.sum()
        if touched >= 0 and k - touched >= window and k % 16 == 0:
            lo = k - window + 1
            if np.ptp(marks[lo:k + 1], axis=0).max() < calm_motion and energy[lo] - energy[k] < calm_energy:
                rested = k
                break
    last = rested if rested >= 0 else len(frame) - 1
    frame, penetration, energy = (a[:last + 1] for a in (frame, penetration, energy))
    warnings = {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}
    settle = (rested - window + 1) * dt if rested >= 0 and not nonfinite else np.inf
    rest = frame[-window:] if len(frame) else np.full((1, 3), np.nan)
    drift = float(np.linalg.norm(rest[-1] - rest[0]) / diag)
    jitter = float(rest.std(axis=0).max() / diag)
    peak = float(penetration.max() / diag) if len(penetration) else np.inf
    rest_pen = float(penetration[-window:].mean() / diag) if len(penetration) else np.inf
    gain = float((energy.max() - e0) / (mass * GRAVITY * diag)) if len(energy) else np.inf
    quat = tuple(float(v) for v in data.xquat[body])

    fail = []
    if nonfinite:
        fail.append("simulation blew up (NaN/inf state)")
    if warnings:
        fail.append("MuJoCo warnings: " + ", ".join(f"{k} x{v}" for k, v in warnings.items()))
    if rested < 0 and not nonfinite:
        fail.append(f"does not come to rest within {config.max_scales:g} time scales "
                    f"({config.max_scales * scale:.3g} s; T = sqrt(diagonal/g) = {scale:.3g} s)")
    if peak > config.max_peak_penetration:
        fail.append(f"peak penetration {peak:.2g} x diagonal > {config.max_peak_penetration:g}")
    if rest_pen > config.max_rest_penetration:
        fail.append(f"resting penetration {rest_pen:.2g} x diagonal > {config.max_rest_penetration:g}")
    if drift > config.max_drift:
        fail.append(f"drifts {drift:.2g} x diagonal while at rest")
    if jitter > config.max_jitter:
        fail.append(f"jitters {jitter:.2g} x diagonal at rest")
    if gain > config.max_energy_gain:
        fail.append(f"gains energy ({gain:.2g} x m·g·diagonal)")
    return DropReport(orientation, float(settle), peak, rest_pen, drift, jitter, gain, nonfinite,
                      warnings, float(data.xpos[body][2] / diag), float(data.xipos[body][2]),
                      tuple(float(v) for v in data.xpos[body]), quat, tuple(fail))
