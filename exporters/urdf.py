"""URDF: one link with one ``<collision>`` per convex part, one ``<visual>`` (the union), and an
``<inertial>`` of the union. Mesh paths are relative to the URDF, or ``package://PKG/...``."""

from __future__ import annotations

from pathlib import Path
from lxml import etree

from .common import ASSETS, Prepared, fmt_floats
from .files import atomic_write, mesh_bytes
from polysim.geometry.mass import hull_union_mesh
from .options import ExportOptions


#: This format refers to the shared part files ``assets/<base>_partNN.<mesh_format>``.
PART_FILES = True


def visual_file(base: str) -> str:
    return f"{ASSETS}/{base}_visual.obj"


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The files :func:`write` makes for the safe name ``base`` (the part files aside)."""
    return [Path(outdir) / f"{base}.urdf", Path(outdir) / visual_file(base)]


def _uri(rel: str, options: ExportOptions) -> str:
    return f"package://{options.package}/{rel}" if options.package else rel


def urdf_xml(prep: Prepared, options: ExportOptions) -> bytes:
    robot = etree.Element("robot", name=prep.title)
    link = etree.SubElement(robot, "link", name=prep.base)
    m = prep.mass
    inertial = etree.SubElement(link, "inertial")
    etree.SubElement(inertial, "origin", xyz=fmt_floats(m.com), rpy="0 0 0")
    etree.SubElement(inertial, "mass", value=f"{m.mass:.9g}")
    i = m.inertia
    etree.SubElement(inertial, "inertia", **{
        key: fmt_floats([i[a, b]]) for key, (a, b) in
        {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}.items()
    })
    visual = etree.SubElement(link, "visual", name=f"{prep.base}_visual")
    etree.SubElement(visual, "origin", xyz="0 0 0", rpy="0 0 0")
    etree.SubElement(etree.SubElement(visual, "geometry"), "mesh", filename=_uri(visual_file(prep.base), options))
    for name, rel in zip(prep.names, prep.asset_files(options.mesh_format)):
        coll = etree.SubElement(link, "collision", name=name)
        etree.SubElement(coll, "origin", xyz="0 0 0", rpy="0 0 0")
        etree.SubElement(etree.SubElement(coll, "geometry"), "mesh", filename=_uri(rel, options))
    return etree.tostring(robot, pretty_print=True, xml_declaration=True, encoding="utf-8")


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.urdf`` and ``assets/<name>_visual.obj`` (the part files are written once by
    ``export``); returns ``{"urdf": path}``."""
    path = Path(outdir) / f"{prep.base}.urdf"
    atomic_write(Path(outdir) / visual_file(prep.base), mesh_bytes(hull_union_mesh(prep.parts), "obj", prep.base))
    atomic_write(path, urdf_xml(prep, options))
    return {"urdf": path}
