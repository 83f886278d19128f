"""Link meshes to convex parts: each distinct (file, scale) decomposed once by the normal pipeline.

A robot names its link meshes by file and scale; :class:`LinkDecomposer` reads each mesh (any format
trimesh reads, so DAE visuals work too), applies the scale, reconstructs it with
``polysim.pipeline.reconstruct`` and keeps the parts in the mesh's own (scaled) frame, so every
link that uses the mesh places the same parts with its own origin.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from polysim.errors import PolysimError
from polysim.util.progress import Progress

@dataclass(frozen=True)
class MeshKey:
    """One mesh as a model names it: the resolved file and its per-axis scale."""

    path: Path
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class LinkBudget:
    """How much work one link mesh may take.

    time_limit: wall-clock seconds of the polytope search (None: no limit; then results are
        byte-identical per seed).
    seed: seeds sampling and the search.
    config: a JSON/TOML file of stage settings (None: defaults).
    solver: a solver name (None: the config's).
    mesh: the mesh decomposition's settings over the config's, ``(field, value)`` pairs
        (``tolerance``, ``max_hull_vertices``, ``max_parts``).
    """

    time_limit: float | None = None
    seed: int = 0
    config: Path | None = None
    solver: str | None = None
    mesh: tuple[tuple[str, float | int], ...] = ()

    def config_for_meshes(self):
        """The pipeline ``Config`` every link mesh runs with (PolysimError for bad settings)."""
        from polysim.commands.reconstruct import ReconstructOptions, build_config

        return build_config(ReconstructOptions(seed=self.seed, solver=self.solver, config=self.config,
                                               time_limit=self.time_limit, mesh=self.mesh))


@dataclass
class MeshParts:
    """The convex parts of one mesh, in its scaled file frame, with how they were obtained."""

    key: MeshKey
    name: str
    parts: list[trimesh.Trimesh]
    seconds: float
    fidelity: dict = field(default_factory=dict)  # see LinkDecomposer._reconstruct
    error: str | None = None
    uses: int = 0


def read_mesh(key: MeshKey) -> trimesh.Trimesh:
    """The mesh of ``key`` as one triangle mesh, scaled; PolysimError naming the file otherwise."""
    if not key.path.is_file():
        raise PolysimError(f"{key.path}: no such mesh file")
    try:
        loaded = trimesh.load(key.path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise PolysimError(f"{key.path}: unreadable mesh ({exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise PolysimError(f"{key.path}: no triangles in the mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * np.asarray(key.scale, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if np.prod(key.scale) < 0:  # a mirroring scale turns the faces inside out
        faces = faces[:, ::-1]
    return trimesh.Trimesh(vertices, faces, process=False)


class LinkDecomposer:
    """Decomposes link meshes, each distinct :class:`MeshKey` once (the next request is a lookup)."""

    def __init__(self, budget: LinkBudget = LinkBudget(), progress: Progress | None = None):
        self.budget = budget
        self.progress = progress or Progress(quiet=True)
        self.meshes: dict[MeshKey, MeshParts] = {}
        self._names: set[str] = set()

    def _name(self, key: MeshKey) -> str:
        from exporters.files import safe_name

        base = safe_name(key.path.stem, "mesh")
        if key.scale != (1.0, 1.0, 1.0):
            base += "_s" + "_".join(f"{s:g}" for s in key.scale).replace(".", "p").replace("-", "m")
        name, i = base, 2
        while name in self._names:
            name, i = f"{base}_{i}", i + 1
        self._names.add(name)
        return name

    def parts(self, key: MeshKey) -> MeshParts:
        """The parts of ``key``'s mesh (computed on first use). A mesh that cannot be decomposed
        gets no parts and its one-line ``error``; the caller decides what the link keeps."""
        if key in self.meshes:
            self.meshes[key].uses += 1
            return self.meshes[key]
        name = self._name(key)
        t0 = time.perf_counter()
        try:
            parts, fidelity = self._reconstruct(read_mesh(key), name)
            result = MeshParts(key, name, parts, time.perf_counter() - t0, fidelity)
        except PolysimError as exc:
            result = MeshParts(key, name, [], time.perf_counter() - t0, error=str(exc))
        result.uses = 1
        self.meshes[key] = result
        self.progress.message(f"[robot] {key.path.name}: {len(result.parts)} part(s) in {result.seconds:.1f} s"
                              + (f" ({result.error})" if result.error else ""))
        return result

    def _reconstruct(self, mesh: trimesh.Trimesh, name: str) -> tuple[list[trimesh.Trimesh], dict]:
        """The mesh's convex hull parts and the pipeline's fidelity of them against the mesh's
        samples (``polysim.checks.fidelity``: ``mean``/``p95`` input -> parts, ``passed``, ``failures``,
        and ``reasons``: why each measure failed, ``polysim.robot.reasons``)."""
        from exporters.hulls import prepare_parts
        from polysim import io
        from polysim.pipeline import reconstruct
        from polysim.robot.reasons import explain

        budget = self.budget
        config = budget.config_for_meshes()
        # Through a file, so the pipeline takes its mesh path (the solid the mesh bounds).
        with tempfile.TemporaryDirectory(prefix="polysim-link-") as tmp:
            path = io.save_ply(Path(tmp) / f"{name}.ply", mesh.vertices, faces=mesh.faces)
            result = reconstruct(path, config, seed=budget.seed)
        fid = result.fidelity
        reasons = [] if fid.passed else explain(result.meshes(), result.cloud.points, fid)
        return prepare_parts(result.meshes(), hull=True), {
            "mean": fid.input_to_parts.mean, "p95": fid.input_to_parts.p95, "passed": fid.passed,
            "failures": list(fid.failures), "reasons": reasons}


def relative_path(target: Path, start: Path) -> str:
    """``target`` as a POSIX path relative to the folder ``start`` (how the output model refers to
    source files it keeps, so the output folder can move along with its sources)."""
    return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()
