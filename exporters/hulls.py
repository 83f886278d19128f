"""Validate incoming parts and turn them into clean convex hulls (what every engine collides with)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import trimesh

from polysim.errors import PolysimError


def convex_hull(vertices: np.ndarray, label: str = "part") -> trimesh.Trimesh:
    """The convex hull of ``vertices`` as an outward-wound triangle mesh holding only hull vertices.

    Qhull drops interior, duplicate and edge/face-interior points, so the result has no
    duplicate or collinear vertices. Raises ``PolysimError`` for flat or degenerate input.
    """
    pts = np.asarray(vertices, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4 or not np.isfinite(pts).all():
        raise PolysimError(f"{label}: needs at least 4 finite 3D vertices, got shape {pts.shape}")
    centred = pts - pts.mean(axis=0)
    scale = np.abs(centred).max()
    if scale == 0 or np.linalg.svd(centred / scale, compute_uv=False)[2] < 1e-9 * np.sqrt(len(pts)):
        raise PolysimError(f"{label}: vertices are flat or collinear (no volume)")
    centre = pts.mean(axis=0)
    try:  # in a centred unit frame: trimesh's absolute merge tolerances hold at any scale or offset
        hull = trimesh.convex.convex_hull((pts - centre) / scale, qhull_options="QbB Pp Qt")
    except Exception as exc:  # qhull raises its own error types for flat input
        raise PolysimError(f"{label}: cannot build a convex hull (flat or degenerate part)") from exc
    if hull.volume <= 0 or len(hull.faces) < 4:
        raise PolysimError(f"{label}: convex hull has no volume (flat or degenerate part)")
    hull.fix_normals()
    return trimesh.Trimesh(np.asarray(hull.vertices) * scale + centre, np.asarray(hull.faces), process=False)


def prepare_parts(parts: Sequence[trimesh.Trimesh], hull: bool = True) -> list[trimesh.Trimesh]:
    """Check the part list and return copies ready for writing.

    With ``hull`` (the default) each part is replaced by its convex hull, which is what MuJoCo,
    PhysX and Bullet collide with anyway; without it the meshes are written as given (vertices
    merged), so a checker can still see a bad part.
    """
    if isinstance(parts, trimesh.Trimesh):
        parts = [parts]
    if len(parts) == 0:
        raise PolysimError("export: no parts given")
    out = []
    for i, part in enumerate(parts):
        if not isinstance(part, trimesh.Trimesh):
            raise PolysimError(f"part {i}: expected a trimesh.Trimesh, got {type(part).__name__}")
        if hull:
            out.append(convex_hull(part.vertices, label=f"part {i}"))
        else:
            if len(part.faces) < 4:
                raise PolysimError(f"part {i}: needs at least 4 faces, got {len(part.faces)}")
            mesh = trimesh.Trimesh(part.vertices.copy(), part.faces.copy(), process=True)
            out.append(mesh)
    return out
