"""A mesh file reconstructed as a solid: winding-number solid -> convex decomposition -> parts.

``polysim.pipeline.reconstruct`` sends mesh files here instead of sampling them into a cloud: the
mesh already says what is inside, so the parts are fitted to that solid within ``config.mesh``'s
tolerance and budgets (``polysim.stages.mesh_decompose``). Closed flat-faced meshes keep the
plane pipeline, whose parts are bounded by the faces' own planes exactly.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh

from polysim.checks.fidelity import measure
from polysim.errors import PolysimError
from polysim.geometry.cloud import PointCloud
from polysim.io.mesh_solid import MeshSolid, load_mesh_solid
from polysim.stages.clustering import Clusters
from polysim.stages.mesh_decompose import Hull, decompose
from polysim.stages.planes import Planes
from polysim.util.progress import Progress


def inside_fraction(solid: MeshSolid, hull: Hull) -> float:
    """Fraction of the grid cells inside ``hull`` that are inside the solid (1 when none are)."""
    lo = np.clip(np.floor((hull.vertices.min(axis=0) - solid.origin) / solid.spacing).astype(int), 0, None)
    hi = np.minimum(np.ceil((hull.vertices.max(axis=0) - solid.origin) / solid.spacing).astype(int),
                    np.array(solid.inside.shape) - 1)
    idx = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    inside = np.zeros(len(idx), dtype=bool)
    for start in range(0, len(idx), 65536):  # blocks bound memory
        cen = solid.cell_centres(idx[start:start + 65536])
        inside[start:start + 65536] = (cen @ hull.planes[:, :3].T - hull.planes[:, 3]).max(axis=1) <= 0.0
    if not inside.any():
        return 1.0
    return float(solid.inside[tuple(idx[inside].T)].mean())


def reconstruct_mesh(path: str | os.PathLike, config, progress: Progress) -> dict | None:
    """The fields of the :class:`polysim.pipeline.Reconstruction` of a mesh file (``config``: its
    Config; ``parts``: (planes, vertices, faces, score, cluster) per part), or None for a closed
    flat-faced mesh: the plane pipeline recovers those exactly from their samples (its fitted
    planes are the faces), so the caller samples it into a cloud instead."""

    settings = config.mesh
    with progress.stage("load"):
        solid = load_mesh_solid(path)
    if solid.info["planar"] and solid.info["watertight"]:
        return None
    with progress.stage("decompose"):
        result = decompose(solid, settings)
    if not result.hulls:
        raise PolysimError(f"{path}: no convex part fits the mesh")
    parts = [(h.planes, h.vertices, h.faces, inside_fraction(solid, h), i) for i, h in enumerate(result.hulls)]
    cloud = PointCloud(solid.surface, solid.surface_normals, name=solid.name,
                       meta={"source": "mesh", "mesh_vertices": solid.vertices, "mesh_faces": solid.faces})
    with progress.stage("fidelity"):  # the checks' measures, against the mesh's surface and solid
        fidelity = measure([trimesh.Trimesh(h.vertices, h.faces, process=False) for h in result.hulls], cloud)
    planes = Planes(np.asarray(solid.planes), np.full(len(solid.surface), -1, dtype=np.int64))
    clusters = Clusters(np.zeros(0, dtype=np.int64), tuple(np.zeros(0, dtype=np.int64) for _ in parts), "mesh")
    scalars = {k: v for k, v in solid.info.items() if isinstance(v, (bool, int, float, str))}
    return dict(
        parts=parts, planes=planes, clusters=clusters, structured=None, timings=dict(progress.timings),
        cloud=cloud, name=solid.name, units="input", diagonal=float(solid.diagonal),
        info={"time_limit_reached": False, "downsample": {"downsampled": False}, "mesh": {**scalars, **result.info}},
        fidelity=fidelity,
    )
