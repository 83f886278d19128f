"""URDF in, URDF out: each link's collision elements replaced by its mesh's convex parts.

The document is edited in place (lxml), so joints, limits, inertials, materials, visuals, gazebo and
transmission tags stay as written; only mesh file names change, to paths relative to the output
folder (the new parts under ``meshes/``, kept source meshes where they are).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Sequence

from lxml import etree

from polysim.errors import PolysimError
from polysim.robot.links import LinkDecomposer, MeshKey, relative_path
from polysim.robot.model import LinkRow, resolve_mesh, write_part_meshes


def _scale(mesh_el, path: Path) -> tuple[float, float, float]:
    text = mesh_el.get("scale")
    if text is None:
        return (1.0, 1.0, 1.0)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) == 1:
        values *= 3
    if len(values) != 3:
        raise PolysimError(f"{path}: mesh scale {text!r} is not 1 or 3 numbers")
    return tuple(values)


def convert_urdf(source: Path, outdir: Path, use: str, decomposer: LinkDecomposer,
                 package_paths: Sequence[Path] = ()) -> tuple[bytes, list[LinkRow]]:
    """The new URDF's bytes and one row per link; part meshes are written under ``outdir``.

    ``use`` is "visual" or "collision": which of the link's meshes the new collision parts come
    from (a link without a visual mesh falls back to its collision mesh, and says so).
    """
    try:
        tree = etree.parse(str(source), etree.XMLParser(remove_blank_text=True))
    except (OSError, etree.XMLSyntaxError) as exc:
        raise PolysimError(f"{source}: not a readable URDF ({exc})") from exc
    root = tree.getroot()
    if root.tag != "robot":
        raise PolysimError(f"{source}: the root element is <{root.tag}>, not <robot>")
    model_dir = source.parent
    rows = []
    for link in root.findall("link"):
        row = LinkRow(link.get("name", "?"))
        rows.append(row)
        sources = [el for el in link.findall(use) if el.find("geometry/mesh") is not None]
        if not sources and use == "visual":
            sources = [el for el in link.findall("collision") if el.find("geometry/mesh") is not None]
            row.note = "no visual mesh: from its collision mesh" if sources else ""
        if not sources:
            row.note = row.note or "no mesh: collision kept"
            continue
        new, failed = [], False
        for el in sources:
            mesh_el = el.find("geometry/mesh")
            key = MeshKey(resolve_mesh(mesh_el.get("filename", ""), model_dir, package_paths),
                          _scale(mesh_el, source))
            mesh = decomposer.parts(key)
            row.add(mesh, reused=mesh.uses > 1)
            if mesh.error:
                failed = True
                continue
            for i, rel in enumerate(write_part_meshes(mesh, outdir)):
                col = etree.Element("collision", name=f"{row.link}_{mesh.name}_{i:02d}")
                if el.find("origin") is not None:
                    col.append(copy.deepcopy(el.find("origin")))
                geometry = etree.SubElement(col, "geometry")
                etree.SubElement(geometry, "mesh", filename=rel, polysim_new="1")
                new.append(col)
        if failed:  # a mesh that could not be decomposed: the link keeps its collision geometry
            row.note += "; collision kept"
            continue
        old = link.findall("collision")
        at = link.index(old[0]) if old else len(link)
        for el in old:
            link.remove(el)
        for i, col in enumerate(new):
            link.insert(at + i, col)
    for mesh_el in root.iter("mesh"):  # kept meshes: relative to the output folder
        if mesh_el.attrib.pop("polysim_new", None) is None and mesh_el.get("filename"):
            mesh_el.set("filename", relative_path(resolve_mesh(mesh_el.get("filename"), model_dir, package_paths),
                                                  outdir))
    etree.indent(root, "  ")
    return etree.tostring(tree, xml_declaration=True, encoding="utf-8", pretty_print=True), rows
