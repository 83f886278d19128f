"""MJCF in, MJCF out, through ``mujoco.MjSpec``: each body's collision geoms replaced by the convex
parts of its mesh geoms (visual ones by default), everything else — joints, actuators, sites,
defaults, contact pairs and exclusions — as the source has it.

A geom is visual when it collides with nothing (``contype == conaffinity == 0``), the convention
MuJoCo itself writes for URDF visuals. The new geoms take the replaced collision geom's contact
settings (contype, conaffinity, group, friction, condim...) and the source mesh geom's frame, which
MJCF defines as the frame of the (scaled) mesh file's vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from polysim.errors import PolysimError
from polysim.robot.links import LinkDecomposer, MeshKey, relative_path
from polysim.robot.model import LinkRow, write_part_meshes

#: Contact settings a new geom copies from the collision geom it replaces.
CONTACT_FIELDS = ("contype", "conaffinity", "group", "condim", "friction", "priority", "solref", "solimp",
                  "margin", "gap", "material", "rgba")


def _is_visual(geom) -> bool:
    return geom.contype == 0 and geom.conaffinity == 0


def _asset_path(spec, folder: str, file: str, model_dir: Path) -> Path:
    path = Path(file)
    if path.is_absolute():
        return path
    return (model_dir / (folder or "") / path).resolve()


def convert_mjcf(source: Path, outdir: Path, use: str, decomposer: LinkDecomposer) -> tuple[bytes, list[LinkRow]]:
    """The new MJCF's bytes and one row per body with geoms; part meshes are written under ``outdir``."""
    import mujoco

    try:
        spec = mujoco.MjSpec.from_file(str(source))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise PolysimError(f"{source}: not a loadable MJCF ({str(exc).splitlines()[0]})") from exc
    model_dir = source.parent
    meshdir, texturedir = spec.meshdir, spec.texturedir
    # Every kept asset file becomes relative to the output folder; new parts go to meshes/.
    files = {m.name: _asset_path(spec, meshdir, m.file, model_dir) for m in spec.meshes if m.file}
    for mesh in spec.meshes:
        if mesh.file:
            mesh.file = relative_path(files[mesh.name], outdir)
    for texture in spec.textures:
        if texture.file:
            texture.file = relative_path(_asset_path(spec, texturedir, texture.file, model_dir), outdir)
    spec.meshdir, spec.texturedir = "", ""
    spec.modelfiledir = str(outdir.resolve()) + "/"
    rows = []
    for body in spec.bodies:
        geoms = list(body.geoms)
        if not geoms:
            continue
        row = LinkRow(body.name or "world")
        rows.append(row)
        wanted = [g for g in geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and _is_visual(g) == (use == "visual")]
        if not wanted and use == "visual":
            wanted = [g for g in geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and not _is_visual(g)]
            row.note = "no visual mesh: from its collision mesh" if wanted else ""
        wanted = [g for g in wanted if g.meshname in files]
        if not wanted:
            row.note = row.note or "no mesh: collision kept"
            continue
        decomposed = []
        for geom in wanted:
            asset = spec.mesh(geom.meshname)
            if np.any(np.asarray(asset.refpos) != 0) or np.any(np.asarray(asset.refquat) != [1, 0, 0, 0]):
                raise PolysimError(f"{source}: mesh '{asset.name}' has refpos/refquat, which polysim robot "
                                   "does not support")
            mesh = decomposer.parts(MeshKey(files[geom.meshname], tuple(float(s) for s in asset.scale)))
            row.add(mesh, reused=mesh.uses > 1)
            decomposed.append((geom, mesh))
        if any(mesh.error for _, mesh in decomposed):
            row.note += "; collision kept"
            continue
        old = [g for g in geoms if not _is_visual(g)]
        template = old[0] if old else None
        new_geoms = []
        for geom, mesh in decomposed:
            for i, rel in enumerate(write_part_meshes(mesh, outdir)):
                name = Path(rel).stem
                if spec.mesh(name) is None:
                    spec.add_mesh(name=name, file=rel)
                new_geoms.append((geom, name, i, mesh.name))
        for g in old:
            spec.delete(g)
        for geom, name, i, base in new_geoms:
            g = body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, pos=geom.pos, quat=geom.quat,
                              name=f"{row.link}_{base}_{i:02d}")
            g.alt = geom.alt
            if template is not None:
                for field in CONTACT_FIELDS:
                    setattr(g, field, getattr(template, field))
            else:
                g.contype, g.conaffinity, g.group = 1, 1, 3
            g.density = geom.density if template is None else template.density
    try:
        spec.compile()
    except Exception as exc:
        raise PolysimError(f"{source}: the new model does not compile ({str(exc).splitlines()[0]})") from exc
    return spec.to_xml().encode("utf-8"), rows
