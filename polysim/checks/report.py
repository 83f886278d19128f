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
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from polysim.checks.assets import Asset, asset_from_parts, load_asset
from polysim.checks.config import CheckConfig, QUICK
from polysim.checks.convexity import part_report, PartReport
from polysim.checks.drops import drop_test, DropReport, orientations
from polysim.errors import printable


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
    turns = orientations(config)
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
