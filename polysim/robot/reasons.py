"""Why a link's parts miss a fidelity threshold, found from where the far points lie, so the
per-link table can say why next to the verdict.

* parts -> input: the far samples of the union's surface are split by their distance to the
  surface of the nearest *other* part. Within the fit tolerance, the sample is on a face between
  neighbouring parts with a hair-thin gap, inside the object (the measure counts such faces as
  surface). Beyond it, the parts bridge a concavity or an opening of the mesh.
* input -> parts (mean, p95) and coverage: the far (or uncovered) input points are split into those outside every part (a
  feature the parts leave out) and those buried inside one (a concavity the part fills, or faces
  of the mesh inside its own solid).
"""

from __future__ import annotations

from typing import Sequence

import igl
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from polysim.checks.fidelity import (Fidelity, FidelityThresholds, _concatenated, boundary_samples, limits,
                                     union_inside)


def _gap_to_next_part(parts: Sequence[trimesh.Trimesh], samples: np.ndarray) -> np.ndarray:
    """(n,) distance of each sample (on some part's surface) to the second nearest part surface."""
    dist = np.stack([np.sqrt(np.maximum(igl.point_mesh_squared_distance(
        samples, np.asarray(p.vertices, np.float64), np.asarray(p.faces, np.int64))[0], 0.0)) for p in parts])
    return np.sort(dist, axis=0)[1] if len(parts) > 1 else np.full(len(samples), np.inf)


def explain(parts: Sequence[trimesh.Trimesh], points: np.ndarray, fidelity: Fidelity,
            thresholds: FidelityThresholds = FidelityThresholds()) -> list[str]:
    """One phrase per missed threshold: the measure, its value and limit, and why (see the module
    docstring). ``points``: the input the fidelity was measured on, in the parts' units."""
    points = np.asarray(points, np.float64)
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    fit, mean, p95, empty = limits(thresholds, fidelity.band)
    out = []
    to_parts = fidelity.distances

    def split(beyond: float) -> str:  # where the input points farther than ``beyond`` from the surface lie
        far = points[to_parts > beyond]
        outside = float(np.mean(~union_inside(parts, far))) if len(far) else 0.0
        return (f"of the {len(far)} input points beyond {beyond:.2%}, {outside:.0%} lie outside every part "
                f"(features left out), {1 - outside:.0%} buried inside one (a concavity it fills, or mesh faces "
                f"inside the solid)")

    if to_parts is not None and (fidelity.input_to_parts.mean > mean or fidelity.input_to_parts.p95 > p95):
        what = (f"input->parts mean {fidelity.input_to_parts.mean:.2%} (> {mean:.2%})"
                if fidelity.input_to_parts.mean > mean else
                f"input->parts p95 {fidelity.input_to_parts.p95:.2%} (> {p95:.2%})")
        out.append(f"{what}: {split(p95)}")
    if fidelity.parts_to_input.p95 > empty:
        samples = boundary_samples(parts, *_concatenated(parts), int(thresholds.surface_samples), diag)
        far = samples[cKDTree(points).query(samples)[0] / diag > empty]
        gap = _gap_to_next_part(parts, far) / diag if len(far) else np.zeros(0)
        between = float(np.mean(gap <= fit)) if len(far) else 0.0
        median = f", median gap {np.median(gap[gap <= fit]):.2%}" if between > 0 else ""
        out.append(f"parts->input p95 {fidelity.parts_to_input.p95:.2%} (> {empty:.2%}): {between:.0%} of the far "
                   f"surface is faces between neighbouring parts a hair apart, inside the object{median}; "
                   f"{1 - between:.0%} bridges concavities or openings of the mesh")
    if fidelity.coverage < thresholds.min_coverage:
        out.append(f"coverage {fidelity.coverage:.1%} (< {thresholds.min_coverage:.0%})"
                   + (f": {split(fit)}" if to_parts is not None else ""))
    if fidelity.mesh_iou is not None and fidelity.mesh_iou < thresholds.min_mesh_iou:
        out.append(f"mesh IoU {fidelity.mesh_iou:.3f} (< {thresholds.min_mesh_iou:g})")
    if fidelity.mesh_iou is None and fidelity.volume_iou < thresholds.min_volume_iou:
        out.append(f"volume IoU {fidelity.volume_iou:.3f} (< {thresholds.min_volume_iou:g})")
    return out
