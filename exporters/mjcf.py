"""MuJoCo MJCF in the MuJoCo Menagerie layout: ``<name>.xml`` (the object) and ``scene.xml``.

Default classes ``visual`` (group 2, no contacts) and ``collision`` (group 3); one mesh asset per
convex part under ``assets/`` (``meshdir``); an explicit ``<inertial>`` of the union of the parts,
so overlaps do not add mass; ``scene.xml`` includes the object above a floor with a light.
"""

from __future__ import annotations

from pathlib import Path
from lxml import etree

from .common import ASSETS, Prepared, body_position, fmt_floats
from .files import atomic_write
from .options import ExportOptions


#: This format refers to the shared part files ``assets/<base>_partNN.<mesh_format>``.
PART_FILES = True


def _paths(base: str, outdir: Path) -> dict[str, Path]:
    return {"mjcf": Path(outdir) / f"{base}.xml", "mjcf_scene": Path(outdir) / "scene.xml"}


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The files :func:`write` makes for the safe name ``base`` (the part files aside)."""
    return list(_paths(base, outdir).values())


def _xml(root: etree._Element) -> bytes:
    return etree.tostring(root, pretty_print=True, xml_declaration=False, encoding="utf-8")


def object_xml(prep: Prepared, options: ExportOptions) -> bytes:
    """The object file: defaults, one mesh asset per part, one body with the union's inertial."""
    root = etree.Element("mujoco", model=prep.title)
    etree.SubElement(root, "compiler", angle="radian", meshdir=ASSETS, autolimits="true")

    default = etree.SubElement(etree.SubElement(root, "default"), "default", {"class": prep.base})
    visual = etree.SubElement(default, "default", {"class": "visual"})
    etree.SubElement(visual, "geom", type="mesh", contype="0", conaffinity="0", group="2")
    collision = etree.SubElement(default, "default", {"class": "collision"})
    etree.SubElement(
        collision, "geom", type="mesh", group="3", condim=str(options.condim),
        friction=fmt_floats(options.friction), margin=f"{options.margin:.9g}",
    )

    asset = etree.SubElement(root, "asset")
    for name, rel in zip(prep.names, prep.asset_files(options.mesh_format)):
        attrs = {"name": name, "file": rel.split("/", 1)[1]}
        if options.maxhullvert is not None:
            attrs["maxhullvert"] = str(int(options.maxhullvert))
        etree.SubElement(asset, "mesh", attrs)

    world = etree.SubElement(root, "worldbody")
    pos = body_position(prep, options)  # just above the floor of scene.xml
    body = etree.SubElement(world, "body", name=prep.base, pos=fmt_floats(pos), childclass=prep.base)
    if options.freejoint:
        etree.SubElement(body, "freejoint", name=f"{prep.base}_free")
    m = prep.mass
    inertia = m.inertia
    etree.SubElement(
        body, "inertial", pos=fmt_floats(m.com), mass=f"{m.mass:.9g}",
        fullinertia=fmt_floats([inertia[0, 0], inertia[1, 1], inertia[2, 2],
                                inertia[0, 1], inertia[0, 2], inertia[1, 2]]),
    )
    for name in prep.names:
        etree.SubElement(body, "geom", {"name": f"{name}_visual", "mesh": name, "class": "visual"})
    for name in prep.names:
        etree.SubElement(body, "geom", {"name": name, "mesh": name, "class": "collision"})
    return _xml(root)


def scene_xml(prep: Prepared, object_file: str, options: ExportOptions) -> bytes:
    """A scene that includes the object file, with a floor plane, a light and a camera distance."""
    root = etree.Element("mujoco", model=f"{prep.title} scene")
    etree.SubElement(root, "include", file=object_file)
    centre = 0.5 * (prep.bounds[0] + prep.bounds[1]) + body_position(prep, options)
    etree.SubElement(root, "statistic", center=fmt_floats(centre), extent=f"{prep.diagonal:.9g}")
    visual = etree.SubElement(root, "visual")
    etree.SubElement(visual, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3", specular="0 0 0")
    asset = etree.SubElement(root, "asset")
    etree.SubElement(asset, "texture", type="2d", name="groundplane", builtin="checker", mark="edge",
                     rgb1="0.2 0.3 0.4", rgb2="0.1 0.2 0.3", markrgb="0.8 0.8 0.8", width="300", height="300")
    etree.SubElement(asset, "material", name="groundplane", texture="groundplane", texuniform="true",
                     texrepeat="5 5", reflectance="0.2")
    world = etree.SubElement(root, "worldbody")
    height = 3.0 * prep.diagonal + float(prep.bounds[1, 2])
    etree.SubElement(world, "light", pos=fmt_floats([0, 0, height]), dir="0 0 -1", directional="true")
    etree.SubElement(world, "geom", name="floor", size="0 0 0.05", type="plane", material="groundplane")
    return _xml(root)


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.xml`` and ``scene.xml`` (the part files are written once by ``export``);
    returns ``{"mjcf": object file, "mjcf_scene": scene file}``."""
    paths = _paths(prep.base, outdir)
    atomic_write(paths["mjcf"], object_xml(prep, options))
    atomic_write(paths["mjcf_scene"], scene_xml(prep, paths["mjcf"].name, options))
    return paths
