"""Whole robots: new convex collision geometry for every link of a URDF or MJCF, the rest kept.

``convert_robot(model, outdir, RobotOptions())`` writes ``outdir/<name>.urdf`` (or ``.xml``), the
parts under ``outdir/meshes/`` and ``outdir/<name>.links.md`` (the per-link table), and returns a
:class:`RobotResult` with the table's rows and the links that overlap in the starting pose.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from polysim.errors import PolysimError
from polysim.robot.links import LinkBudget, LinkDecomposer
from polysim.robot.model import LinkRow, table
from polysim.robot.verify import Contact, start_contacts
from polysim.util.atomic import atomic_write
from polysim.util.progress import Progress

__all__ = ["RobotOptions", "RobotResult", "convert_robot"]

#: Model file suffixes polysim robot reads, and the format of each.
SUFFIXES = {".urdf": "urdf", ".xml": "mjcf", ".mjcf": "mjcf"}


@dataclass(frozen=True)
class RobotOptions:
    """How ``polysim robot`` converts a model.

    use: "visual" (default) or "collision": which mesh of each link the parts are made from.
    package_paths: folders searched for ``package://NAME/...`` (before the model's own folder).
    budget: time limit, seed and stage settings per link mesh.
    overwrite: replace existing outputs.
    quiet: no progress on stderr.
    """

    use: str = "visual"
    package_paths: tuple[Path, ...] = ()
    budget: LinkBudget = field(default_factory=LinkBudget)
    overwrite: bool = False
    quiet: bool = False


@dataclass
class RobotResult:
    """What ``convert_robot`` wrote and found."""

    model: Path
    table: Path
    rows: list[LinkRow]
    contacts: list[Contact]
    meshes: int  # distinct meshes decomposed

    def summary(self) -> str:
        parts = sum(r.parts for r in self.rows)
        failed = [r.link for r in self.rows if r.passed is False]
        lines = [f"{self.model}: {len(self.rows)} link(s), {self.meshes} distinct mesh(es), {parts} convex part(s); "
                 + (f"fidelity fails on {', '.join(failed)}" if failed else "fidelity passes on every decomposed link")]
        for c in self.contacts:
            what = ("adjacent, excluded" if c.filtered else "adjacent, NOT excluded") if c.adjacent else \
                ("not adjacent, excluded" if c.filtered else "NOT adjacent: collide at start")
            lines.append(f"  start overlap {c.body1} / {c.body2}: {c.depth:.4g} deep ({what})")
        return "\n".join(lines)


def convert_robot(model: Path, outdir: Path, options: RobotOptions = RobotOptions()) -> RobotResult:
    """Convert ``model`` (URDF or MJCF) into ``outdir``; see the module docstring."""
    from exporters.files import check_writable, safe_name

    model = Path(model)
    if not model.is_file():
        raise PolysimError(f"{model}: no such file")
    kind = SUFFIXES.get(model.suffix.lower())
    if kind is None:
        raise PolysimError(f"{model}: not a robot model (expected {', '.join(SUFFIXES)})")
    if options.use not in ("visual", "collision"):
        raise PolysimError(f"--from must be 'visual' or 'collision', got {options.use!r}")
    outdir = Path(outdir)
    stem = safe_name(model.stem, "robot")
    out_model = outdir / f"{stem}{'.urdf' if kind == 'urdf' else '.xml'}"
    out_table = outdir / f"{stem}.links.md"
    check_writable([out_model, out_table, outdir / "meshes"], options.overwrite)
    outdir.mkdir(parents=True, exist_ok=True)
    decomposer = LinkDecomposer(options.budget, Progress(quiet=options.quiet))
    if kind == "urdf":
        from polysim.robot.urdf import convert_urdf

        data, rows = convert_urdf(model, outdir, options.use, decomposer, options.package_paths)
    else:
        from polysim.robot.mjcf import convert_mjcf

        data, rows = convert_mjcf(model, outdir, options.use, decomposer)
    atomic_write(out_model, data)
    if kind == "urdf":
        _let_mujoco_balance_inertia(out_model)
    contacts = start_contacts(out_model)
    unfiltered = [c for c in contacts if c.adjacent and not c.filtered]
    if kind == "mjcf" and unfiltered:  # adjacent links are never meant to collide: exclude them
        contacts = _exclude(out_model, unfiltered, contacts)
    result = RobotResult(out_model, out_table, rows, contacts, len(decomposer.meshes))
    atomic_write(out_table, table(rows, options.budget) + "\n\n" + result.summary() + "\n")
    atomic_write(outdir / f"{stem}.links.json", json.dumps(
        {"links": [asdict(r) for r in rows], "start_contacts": [asdict(c) for c in contacts],
         "budget": {**asdict(options.budget), "config": str(options.budget.config or "")}}, indent=1) + "\n")
    return result


def _let_mujoco_balance_inertia(path: Path) -> None:
    """MuJoCo refuses inertias that break the triangle inequality (pybullet takes them): such a URDF
    gets ``<mujoco><compiler balanceinertia="true"/></mujoco>``, which only MuJoCo reads."""
    import mujoco
    from lxml import etree

    try:
        mujoco.MjModel.from_xml_path(str(path))
        return
    except Exception as exc:
        if "balanceinertia" not in str(exc):
            return  # start_contacts reports the error
    tree = etree.parse(str(path), etree.XMLParser(remove_blank_text=True))
    block = tree.getroot().find("mujoco")
    if block is None:
        block = etree.Element("mujoco")
        tree.getroot().insert(0, block)
    compiler = block.find("compiler")
    if compiler is None:
        compiler = etree.SubElement(block, "compiler")
    compiler.set("balanceinertia", "true")
    etree.indent(tree.getroot(), "  ")
    atomic_write(path, etree.tostring(tree, xml_declaration=True, encoding="utf-8", pretty_print=True))


def _exclude(path: Path, pairs: list[Contact], contacts: list[Contact]) -> list[Contact]:
    import dataclasses

    import mujoco

    spec = mujoco.MjSpec.from_file(str(path))
    for c in pairs:
        spec.add_exclude(bodyname1=c.body1, bodyname2=c.body2)
    spec.compile()
    atomic_write(path, spec.to_xml())
    wanted = {(c.body1, c.body2) for c in pairs}
    return [dataclasses.replace(c, filtered=True) if (c.body1, c.body2) in wanted else c for c in contacts]
