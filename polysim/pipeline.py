"""The whole reconstruction behind one call: ``reconstruct(cloud_or_path, config, seed)``.

io → planes → structure → clustering → volume → polytopes (EA or exact) → filter. Each stage is
the plain function of its module; this module only wires them, times them and packages the result.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from importlib import import_module
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write
from .candidates import ClusterProblem, PolytopeCandidate
from .cloud import PointCloud
from .deadline import Deadline
from .errors import PolysimError, require_number
from .evolve import EvolveConfig, checked_polytope, evolve_cluster
from .filter import FilterConfig, filter_candidates
from .polytope import Polytope
from .progress import Progress
from .volume import VolumeConfig, build_target_volume

SCHEMA = 1
SOLVERS = ("ea", "exact")

# Stage configs owned by other modules: (module, class name). Resolved lazily so that importing the
# pipeline stays cheap and a stage that is missing fails only when it is used.
_STAGE_CONFIGS = {
    "planes": ("polysim.planes", "PlaneConfig"),
    "structure": ("polysim.structure", "StructureConfig"),
    "clustering": ("polysim.clustering", "ClusterConfig"),
    "exact": ("polysim.exact", "ExactConfig"),
}
_OWN_CONFIGS = {"volume": VolumeConfig, "evolve": EvolveConfig, "filter": FilterConfig}


def _stage_config_class(stage: str):
    module, name = _STAGE_CONFIGS[stage]
    try:
        return getattr(import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise PolysimError(f"the {stage} stage is not available ({module}.{name}: {exc})") from exc


@dataclass(frozen=True)
class Config:
    """One frozen config per stage (``None`` = that stage's defaults) and the solver choice.

    Attributes:
        planes, structure, clustering, exact: the configs of those stages' modules.
        volume, evolve, filter: :class:`VolumeConfig`, :class:`EvolveConfig`, :class:`FilterConfig`.
        solver: "ea" (the paper's evolutionary algorithm) or "exact" (``polysim.exact``). The
            active solver's ``scope`` decides what it is given (see :func:`object_scope`): the whole
            object (one problem with every plane; the clustering stage is skipped) or one problem per
            weakly convex cluster (the paper). ``evolve.scope`` defaults to "object", ``exact.scope``
            to "auto" (the object up to ``exact.max_object_planes`` planes); the other solver's
            scope is not read. (This replaces the former ``partition`` setting.)
        margin: the box every polytope is clipped to is the object's bounding box grown by this
            fraction of its diagonal.
        time_limit: wall-clock seconds for the polytope search (all clusters together), or None
            for no limit. When it runs out the EA stops and returns its best individual so far, and
            the exact solver's integer program gets only the remaining budget (its own
            ``exact.time_limit`` caps it further; its plane arrangement cannot stop early). The run
            then says "time limit reached" through ``progress.message`` and
            ``Reconstruction.info["time_limit_reached"]``. A limited run depends on the machine's
            speed; without a limit results stay byte-identical per seed.
        max_points: clouds with more points are first reduced to at most this many by
            ``polysim.downsample.downsample`` (voxel centroids, seeded by the run's Generator); the
            run says so (a progress message, ``Reconstruction.info["downsample"]``). 100 000 keeps
            every stage within seconds and far under 4 GB; at least 1000; None never downsamples.
    """

    planes: Any = None
    structure: Any = None
    clustering: Any = None
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    solver: str = "ea"
    evolve: EvolveConfig = field(default_factory=EvolveConfig)
    exact: Any = None
    filter: FilterConfig = field(default_factory=FilterConfig)
    margin: float = 0.05
    time_limit: float | None = None
    max_points: int | None = 100_000

    def __post_init__(self) -> None:
        if self.max_points is not None and not (isinstance(self.max_points, int) and self.max_points >= 1000):
            raise PolysimError(f"config: max_points must be an integer >= 1000 or None, got {self.max_points!r}")
        if self.time_limit is not None and not (isinstance(self.time_limit, (int, float))
                                                and 0.0 < self.time_limit < float("inf")):
            raise PolysimError(f"config: time_limit must be a positive number of seconds or None, got {self.time_limit!r}")
        if self.solver not in SOLVERS:
            raise PolysimError(f"config: solver must be one of {SOLVERS}, got {self.solver!r}")

    def stage(self, name: str):
        """The config of stage ``name``, its module's default when unset."""
        value = getattr(self, name)
        if value is None:
            value = _stage_config_class(name)()
        return value

    def with_stage(self, name: str, **changes) -> "Config":
        """A copy with fields of one stage's config replaced (e.g. ``with_stage("clustering", method="wcseg")``)."""
        return dataclasses.replace(self, **{name: dataclasses.replace(self.stage(name), **changes)})

    def to_dict(self) -> dict:
        """Every stage's full config as plain JSON values (unset stages resolved when available)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name in _STAGE_CONFIGS:
                try:
                    value = self.stage(f.name)
                except PolysimError:
                    out[f.name] = None
                    continue
            out[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "Config":
        """A Config from nested dicts (``{"evolve": {"population": 80}, "solver": "exact"}``)."""
        if not isinstance(data, dict):
            raise PolysimError(f"{source}: expected a table/object of stage settings")
        if "partition" in data:
            raise PolysimError(f"{source}: 'partition' was replaced by the solver's scope: "
                               "[evolve] scope = \"cluster\" or [exact] scope = \"cluster\" (\"object\" the default)")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise PolysimError(f"{source}: unknown setting(s) {', '.join(unknown)}")
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            if name in _OWN_CONFIGS or name in _STAGE_CONFIGS:
                if value is None:
                    continue
                if not isinstance(value, dict):
                    raise PolysimError(f"{source}: [{name}] must be a table of settings")
                klass = _OWN_CONFIGS.get(name) or _stage_config_class(name)
                try:
                    kwargs[name] = klass(**value)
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


@dataclass(frozen=True)
class Part:
    """One convex part of the result.

    Attributes:
        planes: (k, 4) its facet planes ``nx ny nz d`` (unit outward normal, inside ``n·x <= d``).
        vertices: (m, 3) its corners, input units and frame.
        faces: (f, 3) int64 outward-wound triangles into ``vertices``.
        score: its fit (fraction of its volume inside the target volume).
        cluster: the cluster it was made for.
    """

    planes: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    score: float
    cluster: int

    def mesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)


@dataclass(frozen=True)
class Reconstruction:
    """The result of :func:`reconstruct`.

    Attributes:
        polytopes: the convex parts, largest first.
        planes: the fitted planes (``Planes``: equations and per-input-point labels).
        clusters: the weakly convex clusters of the structured cloud.
        structured: the structured cloud O_s.
        timings: seconds per stage.
        cloud: the cloud reconstructed (as read, with outward normals; downsampled when it had
            more than ``config.max_points`` points).
        config: the configuration used.
        name: the input's name (file stem), used for output files.
        units: the input's units ("input" when unknown).
        diagonal: the input's bounding-box diagonal (the scale of every relative threshold).
        info: what the run did beyond the config: ``time_limit_reached`` (bool) and ``downsample``
            (``polysim.downsample.downsample``'s info: ``downsampled``, ``input_points``,
            ``output_points``, ``cell``...).
    """

    polytopes: list[Part]
    planes: Any
    clusters: Any
    structured: Any
    timings: dict[str, float]
    config: Config
    cloud: PointCloud | None = field(default=None, compare=False, repr=False)
    name: str = "cloud"
    units: str = "input"
    diagonal: float = 0.0
    info: dict = field(default_factory=dict, compare=False)

    def meshes(self) -> list:
        """One outward-wound convex ``trimesh.Trimesh`` per part."""
        return [p.mesh() for p in self.polytopes]

    def to_json(self, timings: bool = False) -> str:
        """Schema 1 of DESIGN.md. ``timings=False`` (default) writes an empty timings table so the
        file depends only on input, config and seed (byte-identical reruns)."""
        doc = {
            "schema": SCHEMA,
            "units": self.units,
            "polytopes": [
                {
                    "planes": p.planes.tolist(),
                    "vertices": p.vertices.tolist(),
                    "faces": p.faces.tolist(),
                    "score": float(p.score),
                    "cluster": int(p.cluster),
                }
                for p in self.polytopes
            ],
            "timings": {k: float(v) for k, v in self.timings.items()} if timings else {},
            "config": self.config.to_dict(),
        }
        return json.dumps(doc, indent=1, sort_keys=False) + "\n"

    def write_json(self, path: str | os.PathLike, timings: bool = False) -> Path:
        """Write :meth:`to_json` atomically (temp file in the same folder, then rename)."""
        return atomic_write(Path(path), self.to_json(timings))




# ---------------------------------------------------------------------- stages
def load_input(cloud_or_path: PointCloud | str | os.PathLike) -> PointCloud:
    """A PointCloud with outward normals from a cloud, or from any file polysim reads.

    Files go through ``polysim.io.load``; in-memory clouds through ``polysim.io.prepare_cloud``, the
    same checks (finite, not coincident, collinear or flat) and the same normals policy (inward or
    random-sign normals re-oriented, missing ones estimated), so a cloud is treated alike either way.
    """
    try:
        io = import_module("polysim.io")
    except ImportError as exc:
        raise PolysimError(f"reconstruct: the readers (polysim.io) are not available ({exc})") from exc
    if isinstance(cloud_or_path, PointCloud):
        if len(cloud_or_path) < 10:
            raise PolysimError(f"{cloud_or_path.name}: {len(cloud_or_path)} points are too few to reconstruct")
        return io.prepare_cloud(cloud_or_path)
    if not isinstance(cloud_or_path, (str, os.PathLike)):
        raise PolysimError(f"reconstruct: expected a PointCloud or a path, got {type(cloud_or_path).__name__}")
    cloud = io.load(cloud_or_path)
    if len(cloud) < 10:
        raise PolysimError(f"{cloud.name}: {len(cloud)} points are too few to reconstruct")
    return cloud


def projected_inliers(cloud: PointCloud, planes) -> tuple[np.ndarray, np.ndarray] | None:
    """Every input point that belongs to a plane, moved onto it, with the plane's normal.

    The structured cloud samples each face on a grid of cell √2·ε, and ε grows with the noise:
    at 1% noise a U-channel keeps 1,100 of 30,000 points and its 0.08-thick walls get a handful
    each. The whole-object target volume also takes these (as dense as the scan, as flat as the
    planes): its volume IoU against the truth went from 0.93 to 0.98 on the U-channel and 0.80 to
    0.93 on the table at 0.3% noise, 0.46 to 0.78 on the U-channel at 1%.
    None when the input had no normals (``meta["normals"] == "estimated"``): orienting estimated
    normals can flip a whole plane of an open scan (a floorless building's wall), and dense samples
    of a flipped plane turned that volume's IoU from 0.69 to 0.24. Input normals that were only
    re-signed where they disagreed (``file-reoriented``: every cloud with outliers) are kept.
    """
    if cloud.meta.get("normals") == "estimated":
        return None
    labels = np.asarray(planes.labels)
    on = labels >= 0
    eqs = np.asarray(planes.equations, dtype=np.float64)[labels[on]]
    pts = cloud.points[on]
    return pts - (np.einsum("ij,ij->i", pts, eqs[:, :3]) - eqs[:, 3])[:, None] * eqs[:, :3], eqs[:, :3]


def cluster_problems(structured, planes: np.ndarray, clusters, config: Config, diagonal: float,
                     extra: tuple[np.ndarray, np.ndarray] | None = None) -> list[ClusterProblem]:
    """One solver input per cluster; the target volume is shared or per cluster (``config.volume``).
    ``extra``: more oriented samples (``projected_inliers``) for the shared volume only."""
    pts, nrm = structured.points, structured.normals
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = config.margin * diagonal
    bounds = np.stack([lo - margin, hi + margin])
    shared = None
    if config.volume.source == "object":
        more = (pts, nrm) if extra is None else (np.vstack([pts, extra[0]]), np.vstack([nrm, extra[1]]))
        shared = build_target_volume(*more, config.volume, scale=diagonal)
    problems = []
    for c in range(clusters.count):
        mask = clusters.labels == c
        if not mask.any() or len(clusters.plane_sets[c]) == 0:
            continue
        volume = shared
        if volume is None:
            volume = build_target_volume(pts[mask], nrm[mask], config.volume, scale=diagonal)
        problems.append(ClusterProblem(
            index=c if clusters.method != "object" else -1, points=pts[mask], normals=nrm[mask],
            plane_ids=np.asarray(clusters.plane_sets[c]), planes=planes, adjacency=structured.adjacency, volume=volume,
            epsilon=float(structured.epsilon), bounds=bounds,
        ))
    return problems


def solve(problem: ClusterProblem, config: Config, rng: np.random.Generator,
          progress: Progress | None = None, deadline: Deadline | None = None) -> list[PolytopeCandidate]:
    """Polytope candidates for one cluster with the configured solver, within ``deadline``."""
    if config.solver == "ea":
        return evolve_cluster(problem, config.evolve, rng, progress, deadline)
    try:
        solve_detailed = import_module("polysim.exact").solve_detailed
    except (ImportError, AttributeError) as exc:
        raise PolysimError(f"solver 'exact' is not available yet ({exc})") from exc
    exact = config.stage("exact")
    capped = deadline is not None and deadline.remaining() < exact.time_limit
    if capped:  # the integer program gets what is left of the budget (it needs a positive limit)
        exact = dataclasses.replace(exact, time_limit=max(deadline.remaining(), 1e-3))
    result = solve_detailed(problem, exact, progress)
    if capped and result.selection is not None and result.selection.method != "milp":
        deadline.hit = True  # the cover is the MILP's best at the limit (or the greedy one)
    if deadline is not None:
        deadline.expired()  # the arrangement cannot stop early: an overrun is still reported
    return result.parts


def _part(candidate: PolytopeCandidate) -> Part:
    """The output record of a candidate: facet planes only, outward mesh (``Polytope.mesh``,
    whose bounded vertices come from Qhull's dual hull, each solved from its three planes)."""
    poly = checked_polytope(candidate.polytope)
    mesh = poly.mesh()
    return Part(planes=np.array(poly.planes), vertices=np.asarray(mesh.vertices, dtype=np.float64),
                faces=np.asarray(mesh.faces, dtype=np.int64), score=float(candidate.score),
                cluster=int(candidate.cluster))


def object_scope(config: Config, n_planes: int) -> bool:
    """True when the active solver solves the whole object at once, False for one problem per
    cluster: ``evolve.scope`` for the EA, ``exact.scope`` (``ExactConfig.use_object_scope``) for
    the exact solver.

    Per cluster is the paper; the whole object is the default of both because, measured in
    ``benchmarks/bench_reconstruct.py``, per-cluster solves inherit every clustering mistake (a
    patch-sized cluster has too few planes to bound a part) while the solver splits the object into
    its parts itself. The exact solver's ``"auto"`` still clusters objects with many planes, whose
    whole-object arrangement would grow too large.
    """
    if config.solver == "ea":
        return config.evolve.scope == "object"
    return bool(config.stage("exact").use_object_scope(n_planes))


def close_open_sides(candidate: PolytopeCandidate, bounds: np.ndarray, box: np.ndarray,
                     min_width: float = 0.0) -> PolytopeCandidate | None:
    """A part closed by a face of the clipping box ``bounds`` is closed at the points' own bounding
    box ``box`` on that side instead; None when that leaves it thinner than ``min_width`` (input
    units) across a moved face.

    A facet on the clipping box means no fitted plane bounds the part there: the scan is open on
    that side (a LiDAR building has no floor). The box lies ``Config.margin`` beyond the points, so
    the part would reach past the object; the points' extent is the best guess of where it ends.
    A part that becomes a sliver (a slab under the only plane found in a thin plate's merged
    sheets, closed at the points just below that plane) was shaped by the box, not the data, and
    is dropped. Parts bounded by fitted planes on every side (closed scans) are returned unchanged.
    """
    planes = np.asarray(candidate.polytope.planes)
    clip = Polytope.box(bounds[0], bounds[1]).planes
    tol = 1e-9 * float(np.linalg.norm(bounds[1] - bounds[0]))
    on_box = (np.abs(planes[:, None, :3] - clip[None, :, :3]).max(axis=2) <= 1e-9) \
        & (np.abs(planes[:, None, 3] - clip[None, :, 3]) <= tol)  # (k, 6)
    rows, sides = np.nonzero(on_box)
    if not len(rows):
        return candidate
    moved = planes.copy()
    moved[rows, 3] = Polytope.box(box[0], box[1]).planes[sides, 3]
    poly = checked_polytope(Polytope(moved))
    if poly.is_empty:
        return None
    across = poly.vertices @ clip[sides, :3].T  # extent along each moved face's normal
    if np.any(across.max(axis=0) - across.min(axis=0) < min_width):
        return None
    return dataclasses.replace(candidate, polytope=poly)


def check_seed(seed: object) -> None:
    """Refuse a seed numpy's Generator cannot take (negative, fractional, not a number)."""
    require_number(seed, "seed", 0, integer=True)


def reconstruct(cloud_or_path: PointCloud | str | os.PathLike, config: Config | None = None, seed: int = 0,
                progress: Progress | None = None) -> Reconstruction:
    """Reconstruct a solid as a union of convex polytopes bounded by its fitted planes.

    Args:
        cloud_or_path: a PointCloud (outward normals, or none to estimate) or a file path
            (point cloud or mesh; meshes are sampled).
        config: stage settings; defaults everywhere when None.
        seed: seeds the one Generator every random step draws from (same seed -> same result).
            Ignored with ``solver="exact"``: that path promises the same parts for any seed, so its
            few random steps (RANSAC hypotheses, subsamples) draw from the stream of seed 0.
        progress: reporter for stage names and EA bars; silent when None.

    Raises:
        PolysimError: unreadable or unusable input, or a stage that found nothing to work with.
    """
    check_seed(seed)
    if config is not None and not isinstance(config, Config):
        raise PolysimError(f"reconstruct: config must be a polysim Config or None, got {type(config).__name__}")
    config = Config() if config is None else config
    progress = Progress(quiet=True) if progress is None else progress
    rng = np.random.default_rng(0 if config.solver == "exact" else seed)
    with progress.stage("load"):
        cloud = load_input(cloud_or_path)
    sampled = {"downsampled": False, "input_points": len(cloud), "output_points": len(cloud)}
    if config.max_points is not None and len(cloud) > config.max_points:
        with progress.stage("downsample"):
            cloud, sampled = import_module("polysim.downsample").downsample(cloud, config.max_points, rng)
        progress.message(f"downsampled {sampled['input_points']} -> {sampled['output_points']} points "
                         f"(voxel {sampled['cell_fraction']:.2g} of the diagonal; max_points {config.max_points})")
    diagonal = cloud.diagonal
    with progress.stage("planes"):
        planes = import_module("polysim.planes").extract_planes(cloud, config.stage("planes"), random_state=rng)
        if len(planes) == 0:
            raise PolysimError(f"{cloud.name}: no planes found")
    with progress.stage("structure"):
        structured = import_module("polysim.structure").structure(cloud, planes, config.stage("structure"))
        if len(structured) == 0:
            raise PolysimError(f"{cloud.name}: structuring left no points")
    clustering = import_module("polysim.clustering")
    if not object_scope(config, len(planes)):
        with progress.stage("clustering"):
            clusters = clustering.cluster(structured, planes.equations, config.stage("clustering"),
                                          random_state=rng, progress=progress)
    else:  # one "cluster": the whole object with every plane
        clusters = clustering.Clusters(np.zeros(len(structured), dtype=np.int64),
                                       (np.arange(len(planes), dtype=np.int64),), "object")
    with progress.stage("volume"):
        problems = cluster_problems(structured, planes.equations, clusters, config, diagonal,
                                    projected_inliers(cloud, planes))
    with progress.stage("polytopes"):
        deadline = Deadline(config.time_limit)
        candidates = [c for p in problems for c in solve(p, config, rng, progress, deadline)]
    if deadline.hit:
        progress.message(f"warning: time limit reached ({config.time_limit:g} s): the polytope search "
                         "returned its best result so far")
    with progress.stage("filter"):
        kept = filter_candidates(candidates, config.filter, scale=diagonal)
        parts = []
        box = np.stack([structured.points.min(axis=0), structured.points.max(axis=0)])
        for c in kept:  # a candidate no vertex enumeration can handle is not a usable part
            try:
                closed = close_open_sides(c, problems[0].bounds, box, float(structured.epsilon))
                if closed is not None:
                    parts.append(_part(closed))
            except PolysimError:
                continue
    if not parts:
        raise PolysimError(f"{cloud.name}: no convex part fits the points")
    return Reconstruction(
        polytopes=parts, planes=planes, clusters=clusters, structured=structured,
        timings=dict(progress.timings), config=config, cloud=cloud, name=cloud.name,
        units=str(cloud.meta.get("units", "input")), diagonal=float(diagonal),
        info={"time_limit_reached": deadline.hit, "downsample": sampled},
    )
