"""``package.xml``: makes the output folder a ROS package, so ``package://`` URIs resolve."""

from __future__ import annotations

import re
from pathlib import Path

from lxml import etree

from polysim.errors import PolysimError

_PACKAGE = re.compile(r"^[a-z][a-z0-9_]*$")


def check_package(name: str) -> str:
    """A ROS package name (REP 144: lower case letters, digits, underscores, starting with a letter)."""
    if not _PACKAGE.match(name or ""):
        raise PolysimError(f"--package: {name!r} is not a ROS package name (lower case letters, digits "
                           "and _, starting with a letter)")
    return name


def manifest_to_write(outdir: Path, name: str) -> list[Path]:
    """``[outdir/package.xml]``, or ``[]`` when the folder already is package ``name`` (a second
    object added to the package keeps its manifest)."""
    path = Path(outdir) / "package.xml"
    if path.is_file():
        try:
            if etree.parse(str(path)).getroot().findtext("name") == name:
                return []
        except etree.XMLSyntaxError:
            pass  # not ours to keep: refused unless overwrite
    return [path]


def package_xml(name: str, title: str) -> bytes:
    """A format-3 package manifest naming the object; the output folder is the package root."""
    root = etree.Element("package", format="3")
    etree.SubElement(root, "name").text = check_package(name)
    etree.SubElement(root, "version").text = "0.0.0"
    etree.SubElement(root, "description").text = f"Collision assets of {title} written by polysim"
    etree.SubElement(root, "maintainer", email="nobody@example.com").text = "polysim"
    etree.SubElement(root, "license").text = "TODO"
    etree.SubElement(etree.SubElement(root, "export"), "build_type").text = "ament_cmake"
    return etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8")
