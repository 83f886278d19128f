"""MuJoCo MJCF: ``<name>.xml`` (the object, composable) and ``<name>.scene.xml`` (it on a floor).

The object file is built with ``mujoco.MjSpec`` and written by ``MjSpec.to_xml``: default classes
``<name>``, ``<name>/visual`` (group 2, no contacts) and ``<name>/collision`` (group 3), so any
number of polysim objects live in one model; one mesh asset per convex part, the visual meshes
with their materials and textures; a body named after the object at its own origin (whoever
uses it places it) with an explicit ``<inertial>`` of the union of the parts. Mesh paths are
``assets/...`` relative to the object file and no ``meshdir`` is set, which MuJoCo resolves from
the including file's folder, so the file can be ``<include>``d from anywhere, or attached
(``<model>`` + ``<attach>``, ``MjSpec.attach``) into a model that has its own ``meshdir``.

The scene file is written with lxml: MjSpec cannot express a reference to another model file
(``<asset><model file=...>`` with ``<attach>``, or ``<include>``): ``MjSpec.attach`` copies the
child into the parent, and ``to_xml`` would then write the object a second time.
"""

from __future__ import annotations

from pathlib import Path

from lxml import etree

from polysim.errors import PolysimError, describe

from .common import ASSETS, Prepared, drop_position, fmt_floats
from .files import atomic_write
from .options import ExportOptions


#: This format refers to the shared part files ``assets/<base>_partNN.<mesh_format>`` and textures.
PART_FILES = True
TEXTURE_FILES = True
#: The prefix the scene file attaches the object with (names in the scene are ``scene/<name>``).
SCENE_PREFIX = "scene/"


def scene_file(base: str) -> str:
    return f"{base}.scene.xml"


def _paths(base: str, outdir: Path) -> dict[str, Path]:
    return {"mjcf": Path(outdir) / f"{base}.xml", "mjcf_scene": Path(outdir) / scene_file(base)}


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The files :func:`write` makes for the safe name ``base`` (the shared assets aside)."""
    return list(_paths(base, outdir).values())


def object_spec(prep: Prepared, options: ExportOptions, outdir: Path):
    """The object as a ``mujoco.MjSpec`` whose asset paths are relative to ``outdir``: namespaced
    defaults, assets, one body at the origin."""
    import mujoco  # here, not at import: importing mujoco fixes the GL backend the preview renders with

    spec = mujoco.MjSpec()
    spec.modelfiledir = str(Path(outdir).resolve())  # to_xml compiles, reading the asset files
    spec.modelname = prep.title
    spec.compiler.degree = False
    base = spec.add_default(prep.base, spec.default)
    base.geom.type = mujoco.mjtGeom.mjGEOM_MESH
    visual = spec.add_default(f"{prep.base}/visual", base)
    visual.geom.contype, visual.geom.conaffinity, visual.geom.group = 0, 0, 2
    collision = spec.add_default(f"{prep.base}/collision", base)
    collision.geom.group = 3
    collision.geom.condim = options.condim
    collision.geom.friction = list(options.friction)
    collision.geom.margin = options.margin

    for name, rel in zip(prep.names, prep.asset_files(options.mesh_format)):
        mesh = spec.add_mesh(name=name, file=rel)
        if options.max_hull_vertices is not None:
            mesh.maxhullvert = int(options.max_hull_vertices)
    for texture in dict.fromkeys(t for t in prep.textures if t is not None):
        spec.add_texture(name=texture, type=mujoco.mjtTexture.mjTEXTURE_2D, file=f"{ASSETS}/{texture}.png")
    for name, piece, texture in zip(prep.visual_names, prep.visual, prep.textures):
        spec.add_mesh(name=name, file=f"{ASSETS}/{name}.obj")
        material = spec.add_material(name=name, rgba=list(piece.rgba))
        if texture is not None:
            material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture
            material.rgba = [1.0, 1.0, 1.0, piece.rgba[3]]  # the texture carries the colour

    body = spec.worldbody.add_body(name=prep.base, childclass=prep.base)
    if options.freejoint:
        body.add_freejoint(name=f"{prep.base}_free")
    m = prep.mass
    i = m.inertia
    body.explicitinertial = True
    body.mass = m.mass
    body.ipos = [float(v) for v in m.com]
    body.fullinertia = [float(v) for v in (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])]
    for name, piece in zip(prep.visual_names, prep.visual):
        body.add_geom(visual, name=f"{prep.base}/{piece.label}", meshname=name, material=name)
    for name in prep.names:
        body.add_geom(collision, name=name, meshname=name)
    return spec


def object_xml(prep: Prepared, options: ExportOptions, outdir: Path) -> bytes:
    """The object file (see the module doc); the assets must already be in ``outdir``."""
    try:
        return object_spec(prep, options, outdir).to_xml().encode("utf-8")
    except ValueError as exc:  # MuJoCo compiles the spec: e.g. vertices float32 cannot tell apart
        raise PolysimError(f"{prep.title}: MuJoCo cannot build the MJCF: {describe(exc)}") from exc


def _xml(root: etree._Element) -> bytes:
    return etree.tostring(root, pretty_print=True, xml_declaration=False, encoding="utf-8")


def scene_xml(prep: Prepared, object_file: str, options: ExportOptions) -> bytes:
    """A floor, a light and the object attached from ``object_file``, its lowest point just above
    the floor (a free object falls onto it)."""
    root = etree.Element("mujoco", model=f"{prep.title} scene")
    drop = drop_position(prep, options)
    centre = 0.5 * (prep.bounds[0] + prep.bounds[1]) + drop
    etree.SubElement(root, "statistic", center=fmt_floats(centre), extent=f"{prep.diagonal:.9g}")
    visual = etree.SubElement(root, "visual")
    etree.SubElement(visual, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3", specular="0 0 0")
    asset = etree.SubElement(root, "asset")
    etree.SubElement(asset, "model", name=prep.base, file=object_file)
    etree.SubElement(asset, "texture", type="2d", name="groundplane", builtin="checker", mark="edge",
                     rgb1="0.2 0.3 0.4", rgb2="0.1 0.2 0.3", markrgb="0.8 0.8 0.8", width="300", height="300")
    etree.SubElement(asset, "material", name="groundplane", texture="groundplane", texuniform="true",
                     texrepeat="5 5", reflectance="0.2")
    world = etree.SubElement(root, "worldbody")
    height = 3.0 * prep.diagonal + float(prep.bounds[1, 2] + drop[2])
    etree.SubElement(world, "light", pos=fmt_floats([0, 0, height]), dir="0 0 -1", directional="true")
    etree.SubElement(world, "geom", name="floor", size="0 0 0.05", type="plane", material="groundplane")
    frame = etree.SubElement(world, "frame", pos=fmt_floats(drop))
    etree.SubElement(frame, "attach", model=prep.base, body=prep.base, prefix=SCENE_PREFIX)
    return _xml(root)


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.xml`` and ``<name>.scene.xml`` (the shared assets are written once by
    ``export``); returns ``{"mjcf": object file, "mjcf_scene": scene file}``."""
    paths = _paths(prep.base, outdir)
    atomic_write(paths["mjcf"], object_xml(prep, options, outdir))
    atomic_write(paths["mjcf_scene"], scene_xml(prep, paths["mjcf"].name, options))
    return paths
