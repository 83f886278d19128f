"""Physics checks of a collision asset in MuJoCo: GJK-friendly convexity per part and drop tests.

``check_asset(path)`` reads an MJCF (.xml), URDF, glTF (.glb), ``.polytopes.json``, a mesh file or
a folder of part meshes; ``check_parts(parts)`` takes ``trimesh`` parts; ``quick_check(parts)`` is
the short version ``polysim reconstruct`` prints. With ``against=`` (an input cloud or mesh) the
report also holds the parts' fidelity to it (``polysim.checks.fidelity``). Every length threshold
is a fraction of the object's bounding-box diagonal and every time a multiple of its time scale
√(diagonal/g), so scaling or moving an asset does not change a verdict, except that MuJoCo's soft
contacts penetrate by an absolute ~0.1 mm at rest (default ``solref``), which matters only for
objects a few millimetres across. Convexity is judged at the precision the file stores its
coordinates in (float32 for MuJoCo models, glTF, STL), so rounding alone never fails a part.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from polysim.checks.assets import Asset, asset_from_parts, load_asset
from polysim.checks.fidelity import Fidelity, FidelityThresholds, measure
from polysim.checks.config import CheckConfig, QUICK
from polysim.checks.convexity import part_report, PartReport
from polysim.checks.drops import drop_test, DropReport, orientations
from polysim.errors import printable
from polysim.geometry.cloud import PointCloud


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
    fidelity: Fidelity | None = None  # against the input (``against=``)
    against: str | None = None

    @property
    def passed(self) -> bool:
        return (not self.issues and all(p.passed for p in self.parts) and all(d.passed for d in self.drops)
                and all(not c.failures for c in self.comparisons)
                and (self.fidelity is None or self.fidelity.passed))

    def problems(self) -> list[str]:
        """Every failure, one line each, prefixed by what failed."""
        return [*self.issues, *(f"{p.name}: {f}" for p in self.parts for f in p.failures),
                *(f"drop {d.orientation}: {f}" for d in self.drops for f in d.failures),
                *(f"compare {c.orientation}: {f}" for c in self.comparisons for f in c.failures),
                *(f"fidelity: {f}" for f in (self.fidelity.failures if self.fidelity else ()))]

    def to_dict(self) -> dict:
        out = asdict(self)
        out["fidelity"] = self.fidelity.to_dict() if self.fidelity is not None else None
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
        if self.fidelity is not None:
            lines.append(f"fidelity vs {self.against}: {self.fidelity.measures()}  "
                         f"{'ok' if self.fidelity.passed else 'FAIL'}")
        lines += [f"  - {msg}" for msg in self.problems()]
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


def check(asset: Asset, config: CheckConfig = CheckConfig(), reference: Asset | None = None,
          against: PointCloud | None = None, thresholds: FidelityThresholds = FidelityThresholds(),
          target: tuple | None = None) -> CheckReport:
    """Convexity report of every mesh geom, the drop tests, optionally the comparison with a
    reference asset and the fidelity to the input cloud ``against`` (``target``: its target
    volume and fit band when already built, see ``polysim.checks.fidelity.measure``)."""
    parts = tuple(part_report(g.surface(), g.name, config, g.precision) for g in asset.geoms if g.kind == "mesh")
    turns = orientations(config)
    drops = tuple(drop_test(asset, name, rot, config) for name, rot in turns)
    comparisons: tuple[Comparison, ...] = ()
    if reference is not None:
        ref_drops = [drop_test(reference, name, rot, config) for name, rot in turns]
        comparisons = _compare(drops, ref_drops, asset.diagonal, config)
    fidelity = None
    if against is not None:
        fidelity = measure([g.surface() for g in asset.geoms], against, thresholds, target)
    return CheckReport(asset.name, asset.diagonal, asset.mass, asset.issues, parts, drops, comparisons,
                       reference.name if reference is not None else None, fidelity,
                       against.name if against is not None else None)


def check_parts(parts: Sequence[trimesh.Trimesh], config: CheckConfig = CheckConfig(),
                reference: Sequence[trimesh.Trimesh] | None = None, name: str = "parts",
                against: PointCloud | None = None, thresholds: FidelityThresholds = FidelityThresholds(),
                target: tuple | None = None) -> CheckReport:
    """``check`` for convex parts given as meshes (mass of their union at ``config.density``)."""
    ref = asset_from_parts(reference, "reference", config.density) if reference is not None else None
    return check(asset_from_parts(parts, name, config.density), config, ref, against, thresholds, target)


def quick_check(parts: Sequence[trimesh.Trimesh], config: CheckConfig = QUICK, against: PointCloud | None = None,
                thresholds: FidelityThresholds = FidelityThresholds(), target: tuple | None = None) -> CheckReport:
    """The short check ``polysim reconstruct`` prints: convexity, a flat and a corner drop, and the
    fidelity to ``against`` when given."""
    return check_parts(parts, config, against=against, thresholds=thresholds, target=target)


def load_against(path) -> PointCloud:
    """The input an asset is judged against, read as ``polysim reconstruct`` reads it (meshes
    sampled, normals oriented, clouds over ``Config.max_points`` voxel-downsampled, seed 0)."""
    from polysim.config import Config
    from polysim.io.downsample import downsample
    from polysim.pipeline import load_input

    config = Config()
    cloud = load_input(Path(path))
    if config.max_points is not None and len(cloud) > config.max_points:
        cloud, _ = downsample(cloud, config.max_points, np.random.default_rng(0), config.downsample)
    return cloud


def check_asset(path, reference=None, config: CheckConfig = CheckConfig(), against=None,
                thresholds: FidelityThresholds = FidelityThresholds()) -> CheckReport:
    """``check`` for an asset on disk, optionally against a reference asset on disk and the
    input file (cloud or mesh) ``against``."""
    ref = load_asset(reference, config.density) if reference is not None else None
    cloud = load_against(against) if against is not None else None
    return check(load_asset(path, config.density), config, ref, cloud, thresholds)
