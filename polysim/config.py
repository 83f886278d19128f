"""``Config``: every setting of a run, one frozen dataclass per stage, loadable from JSON or TOML."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from polysim.errors import PolysimError
from polysim.io.downsample import DownsampleConfig
from polysim.io.normals import NormalConfig
from polysim.solvers import SOLVER_NAMES, SOLVERS
from polysim.solvers.ea import EvolveConfig
from polysim.solvers.exact import ExactConfig
from polysim.solvers.problem import MARGIN, MAX_OBJECT_PLANES
from polysim.stages.clustering import ClusterConfig
from polysim.stages.filter import FilterConfig
from polysim.stages.mesh_decompose import DecomposeConfig
from polysim.stages.open_scan import OpenScanConfig
from polysim.stages.planes import PlaneConfig
from polysim.stages.structure import StructureConfig
from polysim.stages.volume import VolumeConfig

#: What the solver is handed: the whole object, one problem per cluster, or the object up to
#: ``Config.max_object_planes`` planes and clusters beyond.
SCOPES = ("object", "cluster", "auto")

#: The sections of a config file and the class of each.
SECTIONS: dict[str, type] = {
    "planes": PlaneConfig, "structure": StructureConfig, "clustering": ClusterConfig, "volume": VolumeConfig,
    "evolve": EvolveConfig, "exact": ExactConfig, "filter": FilterConfig, "downsample": DownsampleConfig,
    "normals": NormalConfig, "mesh": DecomposeConfig, "open_scan": OpenScanConfig,
}


@dataclass(frozen=True)
class Config:
    """One frozen config per stage and the run-wide choices.

    Attributes:
        planes, structure, clustering, volume, filter: the stages' configs (``polysim.stages``).
        evolve, exact: the settings of the two solvers (``polysim.solvers.ea``, ``.exact``).
        solver: "auto" (the EA up to ``max_object_planes`` planes, the exact solver beyond: see
            :meth:`solver_for`) or a name in ``polysim.solvers.SOLVERS``: "ea" (the paper's
            evolutionary algorithm) or "exact" (plane arrangement + minimum cover).
        scope: what the solver is given: "object" (one problem with every plane; the clustering
            stage is skipped), "cluster" (one problem per weakly convex cluster, the paper) or
            "auto" (the object up to ``max_object_planes`` planes, clusters beyond); None takes the
            solver's default ("object" for both; the exact solver splits a large object into boxes itself,
            ``ExactConfig.leaf_planes``). See :meth:`object_scope`.
        max_object_planes: the most planes an object may have to be solved as one problem: by the
            EA under ``solver="auto"`` (the exact solver beyond), whole under ``scope="auto"``
            (clusters beyond).
        margin: the box every polytope is clipped to is the object's bounding box grown by this
            fraction of its diagonal.
        time_limit: wall-clock seconds for the reconstruction once the input is read, or None
            for no limit. The clustering stage may use half of what is left when it starts; when
            the budget runs out plane extraction skips its smallest regions, the
            target volume keeps its default grid and ends its band vote early, the EA returns its best individual so far and the exact solver
            stops splitting cells, growing candidates and searching covers, keeping what it has
            (in the clustering stage as in the polytope search); the run says "time limit reached" (``progress.message``,
            ``Reconstruction.info["time_limit_reached"]``). A limited run depends on the machine's
            speed; without a limit results stay byte-identical per seed.
        max_points: clouds with more points are first reduced to at most this many by
            ``polysim.io.downsample.downsample`` (voxel centroids, seeded, settings ``downsample``);
            at least 1000; None never downsamples.
        downsample, normals: the settings of downsampling and of normal estimation/orientation
            when the input is read (``polysim.io``).
        mesh: how mesh files are decomposed as solids (``polysim.stages.mesh_decompose``:
            tolerance and hull budgets); a cloud's solid is decomposed with the same settings where
            its fitted planes' parts miss it by more than the tolerance (``polysim.stages.cloud_solid``).
        open_scan: how a ground sheet and the sides an open scan misses are found and closed by
            assumption (``polysim.stages.open_scan``).
    """

    planes: PlaneConfig = field(default_factory=PlaneConfig)
    structure: StructureConfig = field(default_factory=StructureConfig)
    clustering: ClusterConfig = field(default_factory=ClusterConfig)
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    solver: str = "auto"
    evolve: EvolveConfig = field(default_factory=EvolveConfig)
    exact: ExactConfig = field(default_factory=ExactConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    margin: float = MARGIN
    time_limit: float | None = None
    max_points: int | None = 100_000
    scope: str | None = None
    max_object_planes: int = MAX_OBJECT_PLANES
    downsample: DownsampleConfig = field(default_factory=DownsampleConfig)
    normals: NormalConfig = field(default_factory=NormalConfig)
    mesh: DecomposeConfig = field(default_factory=DecomposeConfig)
    open_scan: OpenScanConfig = field(default_factory=OpenScanConfig)

    def __post_init__(self) -> None:
        if self.max_points is not None and not (isinstance(self.max_points, int) and self.max_points >= 1000):
            raise PolysimError(f"config: max_points must be an integer >= 1000 or None, got {self.max_points!r}")
        if self.time_limit is not None and not (isinstance(self.time_limit, (int, float))
                                                and 0.0 < self.time_limit < float("inf")):
            raise PolysimError(f"config: time_limit must be a positive number of seconds or None, got {self.time_limit!r}")
        if self.solver not in SOLVER_NAMES:
            raise PolysimError(f"config: solver must be one of {SOLVER_NAMES}, got {self.solver!r}")
        if self.scope is not None and self.scope not in SCOPES:
            raise PolysimError(f"config: scope must be one of {', '.join(SCOPES)} or unset, got {self.scope!r}")
        if not (isinstance(self.max_object_planes, int) and self.max_object_planes >= 0):
            raise PolysimError(f"config: max_object_planes must be an integer >= 0, got {self.max_object_planes!r}")
        for name, klass in SECTIONS.items():
            if not isinstance(getattr(self, name), klass):
                raise PolysimError(f"config: {name} must be a {klass.__name__}, got {type(getattr(self, name)).__name__}")

    def object_scope(self, n_planes: int) -> bool:
        """True when the solver solves the whole object at once, False for one problem per cluster.

        Per cluster is the paper; the whole object is the default of both solvers because per-cluster
        solves inherit every clustering mistake (a patch-sized cluster has too few planes to bound a
        part) while the solver splits the object into its parts itself. ``"auto"`` still clusters
        objects with many planes, whose whole-object arrangement would grow too large.
        """
        scope = self.scope or SOLVERS[self.solver_for(n_planes)].scope
        if scope == "auto":
            return int(n_planes) <= self.max_object_planes
        return scope == "object"

    def solver_for(self, n_planes: int) -> str:
        """The solver that runs on an object of ``n_planes`` planes: ``solver`` itself, or for "auto"
        the EA up to ``max_object_planes`` planes and the exact solver beyond.

        On small objects the EA is the more robust of the two (noise, outliers, hostile input); a
        large one needs more parts than the EA's individuals hold (``EvolveConfig.max_polytopes``)
        and a search it cannot cover, while the exact solver splits it into boxes
        (``ExactConfig.leaf_planes``) and covers any number of parts.
        """
        if self.solver != "auto":
            return self.solver
        return "ea" if int(n_planes) <= self.max_object_planes else "exact"

    def with_stage(self, name: str, **changes) -> "Config":
        """A copy with fields of one section replaced (e.g. ``with_stage("clustering", method="wcseg")``)."""
        return dataclasses.replace(self, **{name: dataclasses.replace(getattr(self, name), **changes)})

    def to_dict(self) -> dict:
        """Every setting as plain JSON values."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "Config":
        """A Config from nested dicts (``{"evolve": {"population": 80}, "solver": "exact"}``).

        Files written before ``scope`` and ``max_object_planes`` were run-wide still load: a
        ``scope`` in the active solver's section (``[evolve]`` for "ea", ``[exact]`` for "exact")
        becomes the run's, ``[exact] max_object_planes`` the run's; the inactive solver's is ignored,
        as it always was.
        """
        if not isinstance(data, dict):
            raise PolysimError(f"{source}: expected a table/object of stage settings")
        if "partition" in data:
            raise PolysimError(f"{source}: 'partition' was replaced by scope = \"cluster\" (\"object\" the default)")
        data = _lift_solver_scope(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise PolysimError(f"{source}: unknown setting(s) {', '.join(unknown)}")
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            if name in SECTIONS:
                if value is None:
                    continue
                if not isinstance(value, dict):
                    raise PolysimError(f"{source}: [{name}] must be a table of settings")
                try:
                    kwargs[name] = SECTIONS[name](**value)
                except TypeError as exc:
                    raise PolysimError(f"{source}: [{name}]: {exc}") from exc
            else:
                kwargs[name] = value
        return cls(**kwargs)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Config":
        """A Config from a JSON or TOML file (by extension; TOML for anything not ``.json``)."""
        p = Path(path)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise PolysimError(f"{p}: cannot read config ({exc.strerror})") from exc
        try:
            if p.suffix.lower() == ".json":
                data = json.loads(raw.decode("utf-8"))
            else:
                import tomllib

                data = tomllib.loads(raw.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise PolysimError(f"{p}: not a valid config file ({exc})") from exc
        return cls.from_dict(data, str(p))


def _lift_solver_scope(data: dict) -> dict:
    """``data`` with the solver sections' former ``scope`` / ``max_object_planes`` moved to the top."""
    data = dict(data)
    active = {"auto": "evolve", "ea": "evolve", "exact": "exact"}.get(data.get("solver", "auto"))
    for section in ("evolve", "exact"):
        table = data.get(section)
        if not isinstance(table, dict) or not ({"scope", "max_object_planes"} & set(table)):
            continue
        table = dict(table)
        for key in ("scope", "max_object_planes"):
            if key in table:
                value = table.pop(key)
                if section == active and key not in data:
                    data[key] = value
        data[section] = table
    return data
