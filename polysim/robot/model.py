"""What both robot formats share: mesh paths (``package://``), the per-link rows and the part files."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from polysim.errors import PolysimError
from polysim.robot.links import MeshParts

#: Folder (inside the output folder) of the new collision meshes.
MESHES = "meshes"


def resolve_mesh(filename: str, model_dir: Path, package_paths: Sequence[Path] = ()) -> Path:
    """The file a model's mesh ``filename`` names. ``package://PKG/REST`` is looked up as
    ``P/PKG/REST`` and, when ``P`` is the package folder itself (named ``PKG``), ``P/REST``, for
    each ``P`` of ``package_paths`` and then the model's folder; ``file://`` and plain paths are
    taken relative to the model's folder."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        for root in [*map(Path, package_paths), model_dir]:
            for candidate in (root / package / rest, root / rest if root.name == package else None):
                if candidate is not None and candidate.is_file():
                    return candidate.resolve()
        raise PolysimError(f"{filename}: package '{package}' not found (searched "
                           f"{', '.join(str(p) for p in [*package_paths, model_dir])}; add --package-path)")
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    path = Path(filename)
    return (path if path.is_absolute() else model_dir / path).resolve()


@dataclass
class LinkRow:
    """One line of the per-link table: what became of a link's collision geometry."""

    link: str
    meshes: list[str] = field(default_factory=list)
    parts: int = 0
    seconds: float = 0.0
    shared: bool = False
    fidelity_mean: float | None = None
    fidelity_p95: float | None = None
    passed: bool | None = None
    note: str = ""
    failures: list[str] = field(default_factory=list)  # the fidelity check's, in full

    def add(self, mesh: MeshParts, reused: bool) -> None:
        self.meshes.append(mesh.name)
        self.parts += len(mesh.parts)
        self.shared = self.shared or reused
        if not reused:
            self.seconds += mesh.seconds
        if mesh.error:
            self.note = (self.note + "; " if self.note else "") + mesh.error
            self.passed = False
            return
        mean, p95 = mesh.fidelity["mean"], mesh.fidelity["p95"]
        self.fidelity_mean = mean if self.fidelity_mean is None else max(self.fidelity_mean, mean)
        self.fidelity_p95 = p95 if self.fidelity_p95 is None else max(self.fidelity_p95, p95)
        self.passed = mesh.fidelity["passed"] if self.passed is None else (self.passed and mesh.fidelity["passed"])
        if mesh.fidelity["failures"]:
            self.failures += mesh.fidelity["failures"]
            why = mesh.fidelity.get("reasons") or [f.split(":")[0] for f in mesh.fidelity["failures"]]
            self.note = (self.note + "; " if self.note else "") + "; ".join(why)


def write_part_meshes(mesh: MeshParts, outdir: Path) -> list[str]:
    """Write the parts of ``mesh`` once as ``meshes/<name>_partNN.obj``; their paths relative to ``outdir``."""
    from exporters.files import atomic_write, mesh_bytes, part_names

    rel = []
    for part, name in zip(mesh.parts, part_names(mesh.name, len(mesh.parts))):
        path = Path(MESHES) / f"{name}.obj"
        if not (outdir / path).exists():
            atomic_write(outdir / path, mesh_bytes(part, "obj", name))
        rel.append(path.as_posix())
    return rel


def table(rows: Sequence[LinkRow], budget) -> str:
    """The per-link table as Markdown (fidelity: ``polysim.checks.fidelity`` of the parts against the
    link mesh's samples; mean / p95 input -> parts distance in % of the mesh diagonal, its verdict,
    and in the note each failed measure with its value, limit and why, ``polysim.robot.reasons``)."""
    lines = [f"budget per mesh: time limit "
             f"{'none' if budget.time_limit is None else f'{budget.time_limit:g} s'}, seed {budget.seed}", "",
             "| link | meshes | parts | fidelity mean % | p95 % | pass | time s | note |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fid = ("-", "-") if r.fidelity_mean is None else (f"{100 * r.fidelity_mean:.2f}", f"{100 * r.fidelity_p95:.2f}")
        verdict = "-" if r.passed is None else ("yes" if r.passed else "NO")
        time_text = "shared" if r.shared and r.seconds == 0 else f"{r.seconds:.1f}"
        lines.append(f"| {r.link} | {', '.join(r.meshes) or '-'} | {r.parts} | {fid[0]} | {fid[1]} | {verdict} | "
                     f"{time_text} | {r.note} |")
    return "\n".join(lines)


def fmt(values) -> str:
    """Space-separated floats, shortest exact form (what the model keeps)."""
    return " ".join(repr(float(v) + 0.0) for v in np.ravel(values))
