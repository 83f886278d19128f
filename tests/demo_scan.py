"""How the bundled demo scan ``polysim/data/l_bracket_scan.ply`` was made (a test checks it still is)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from polysim.evaluation.shapes import get_solid, random_rigid_transform, sample_surface
from polysim.util.atomic import atomic_write


def write_demo_scan(path: str | Path, n_points: int = 20_000, seed: int = 5) -> Path:
    """Regenerate the bundled scan: a tilted L-bracket test solid sampled with 0.3% noise and 1%
    outliers, as a binary little-endian PLY with float32 x y z nx ny nz."""
    solid = get_solid("l_bracket")
    solid = solid.transformed(random_rigid_transform(seed, size=solid.diagonal))
    cloud = sample_surface(solid, n_points, noise=0.003, outliers=0.01, random_state=seed)
    data = np.hstack([cloud.points, cloud.normals]).astype("<f4")
    header = ("ply\nformat binary_little_endian 1.0\ncomment polysim demo: l_bracket scan, noise 0.3%, outliers 1%\n"
              f"element vertex {len(data)}\n" + "".join(f"property float {c}\n" for c in ("x", "y", "z", "nx", "ny", "nz"))
              + "end_header\n")
    return atomic_write(Path(path), header.encode("ascii") + data.tobytes())
