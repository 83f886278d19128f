"""URDF: one link with one ``<collision>`` per convex part, the visual meshes as ``<visual>``s
(with their colour; OBJ+MTL carries the texture), an ``<inertial>`` of the union, and the
friction where simulators read it: pybullet's ``<contact>`` block in the link and Gazebo's
``<gazebo reference>`` ``mu1``/``mu2``. Mesh paths are relative to the URDF, or
``package://PKG/...`` when the output folder is a package (``package.xml`` written beside)."""

from __future__ import annotations

from pathlib import Path
from lxml import etree

from .common import ASSETS, Prepared, fmt_floats
from .files import atomic_write
from .options import ExportOptions


#: This format refers to the shared part files ``assets/<base>_partNN.<mesh_format>`` and textures.
PART_FILES = True
TEXTURE_FILES = True


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The files :func:`write` makes for the safe name ``base`` (the shared assets aside)."""
    return [Path(outdir) / f"{base}.urdf"]


def _uri(rel: str, options: ExportOptions) -> str:
    return f"package://{options.package}/{rel}" if options.package else rel


def urdf_xml(prep: Prepared, options: ExportOptions) -> bytes:
    robot = etree.Element("robot", name=prep.title)
    link = etree.SubElement(robot, "link", name=prep.base)
    slide, torsion, roll = (float(f) for f in options.friction)
    contact = etree.SubElement(link, "contact")  # pybullet reads these per link
    etree.SubElement(contact, "lateral_friction", value=f"{slide:.9g}")
    etree.SubElement(contact, "spinning_friction", value=f"{torsion:.9g}")
    etree.SubElement(contact, "rolling_friction", value=f"{roll:.9g}")
    m = prep.mass
    inertial = etree.SubElement(link, "inertial")
    etree.SubElement(inertial, "origin", xyz=fmt_floats(m.com), rpy="0 0 0")
    etree.SubElement(inertial, "mass", value=f"{m.mass:.9g}")
    i = m.inertia
    etree.SubElement(inertial, "inertia", **{
        key: fmt_floats([i[a, b]]) for key, (a, b) in
        {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}.items()
    })
    for name, piece, texture in zip(prep.visual_names, prep.visual, prep.textures):
        visual = etree.SubElement(link, "visual", name=name)
        etree.SubElement(visual, "origin", xyz="0 0 0", rpy="0 0 0")
        etree.SubElement(etree.SubElement(visual, "geometry"), "mesh", filename=_uri(f"{ASSETS}/{name}.obj", options))
        material = etree.SubElement(visual, "material", name=name)
        etree.SubElement(material, "color", rgba=fmt_floats(piece.rgba))
        if texture is not None:
            etree.SubElement(material, "texture", filename=_uri(f"{ASSETS}/{texture}.png", options))
    for name, rel in zip(prep.names, prep.asset_files(options.mesh_format)):
        coll = etree.SubElement(link, "collision", name=name)
        etree.SubElement(coll, "origin", xyz="0 0 0", rpy="0 0 0")
        etree.SubElement(etree.SubElement(coll, "geometry"), "mesh", filename=_uri(rel, options))
    gazebo = etree.SubElement(robot, "gazebo", reference=prep.base)  # Gazebo classic / gz-sim ODE friction
    etree.SubElement(gazebo, "mu1").text = f"{slide:.9g}"
    etree.SubElement(gazebo, "mu2").text = f"{slide:.9g}"
    return etree.tostring(robot, pretty_print=True, xml_declaration=True, encoding="utf-8")


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.urdf`` (the shared assets are written once by ``export``); returns ``{"urdf": path}``."""
    path = Path(outdir) / f"{prep.base}.urdf"
    atomic_write(path, urdf_xml(prep, options))
    return {"urdf": path}
