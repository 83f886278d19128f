"""The whole reconstruction behind one call: ``reconstruct(cloud_or_path, config, seed)``.

load → downsample → planes → structure → clustering → volume → solver → filter. Each stage is the
plain function of its module (``polysim.stages``, ``polysim.solvers``); this module only wires them,
times them and packages the result. Mesh files (but closed flat-faced ones, whose faces the plane
pipeline recovers exactly) go load → mesh solid → decompose instead: the mesh already says what is
inside, so the parts are fitted to its winding-number solid within ``config.mesh``'s tolerance.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from polysim import io
from polysim.checks.fidelity import Fidelity, FidelityThresholds, distance_to_union, measure
from polysim.config import Config
from polysim.errors import PolysimError, require_number
from polysim.geometry.box import close_open_sides
from polysim.geometry.cloud import PointCloud
from polysim.geometry.frames import projected_inliers
from polysim.geometry.vertices import checked_polytope
from polysim.io import polytopes_json
from polysim.io.downsample import downsample
from polysim.io.mesh_solid import SolidConfig, is_mesh_file, load_mesh_solid
from polysim.io.normals import NormalConfig
from polysim.solvers import SOLVERS
from polysim.solvers.exact import merge_problems
from polysim.solvers.problem import PolytopeCandidate, build_problems, object_target
from polysim.stages.cloud_solid import cloud_solid, misfit
from polysim.stages.clustering import Clusters, cluster
from polysim.stages.filter import filter_candidates
from polysim.stages.mesh_decompose import decompose, inside_fractions
from polysim.stages.open_scan import closed_cloud, enclosed, extract_closed_planes, find_open_sides, with_assumed
from polysim.stages.planes import Planes, extract_planes
from polysim.stages.structure import structure
from polysim.geometry.frames import planes_from_unit_frame, unit_frame
from polysim.util.deadline import Deadline
from polysim.stages.volume import TargetVolume, solid_target
from polysim.util.progress import Progress

#: The part of the remaining time limit the clustering stage may use; the polytope search gets the rest.
CLUSTERING_SHARE = 0.5
#: Under a time limit the polytope search may spend this share of what is left, so the filter and
#: the fidelity measure after it end within the limit too.
SEARCH_SHARE = 0.75
#: The mesh decomposition's share: its parts' fidelity after it costs more per part than a cloud's.
MESH_SEARCH_SHARE = 0.6
#: A run past its time limit measures fidelity on this many of its points (a seeded subsample).
FIDELITY_POINTS_AT_LIMIT = 10_000

__all__ = ["Config", "Part", "Reconstruction", "load_input", "reconstruct"]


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

    def mesh(self) -> trimesh.Trimesh:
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
        volume: the whole object's target volume (the one the solver fits with the default
            ``volume.source``; built from the same samples otherwise), which fidelity judges against;
            in the unit frame the stages work in (``unit_frame``: centred, unit diagonal).
        fidelity: the parts measured against the cloud and that volume
            (``polysim.checks.fidelity.Fidelity``), also written to the JSON.
        info: what the run did beyond the config: ``time_limit_reached`` (bool), ``solver`` (the
            solver that ran, a name in ``polysim.solvers.SOLVERS``; what "auto" chose) and ``downsample``
            (``polysim.io.downsample.downsample``'s info: ``downsampled``, ``input_points``,
            ``output_points``, ``cell``...) and, for an open scan, ``open_scan``
            (``polysim.stages.open_scan.OpenScan.to_dict``: ground points left out, the floor
            height and the sides closed by assumption, input units).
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
    volume: TargetVolume | None = field(default=None, compare=False, repr=False)
    fidelity: Fidelity | None = field(default=None, compare=False)

    def meshes(self) -> list:
        """One outward-wound convex ``trimesh.Trimesh`` per part."""
        return [p.mesh() for p in self.polytopes]

    def to_json(self, timings: bool = False) -> str:
        """The ``.polytopes.json`` text (``polysim.io.polytopes_json``). ``timings=False`` (default)
        writes an empty timings table so the file depends only on input, config and seed."""
        return polytopes_json.dumps(self.polytopes, self.units, self.timings if timings else {},
                                    self.config.to_dict(),
                                    self.fidelity.to_dict() if self.fidelity is not None else None,
                                    self.info.get("open_scan"))

    def write_json(self, path: str | os.PathLike, timings: bool = False) -> Path:
        """Write :meth:`to_json` atomically (temp file in the same folder, then rename)."""
        return polytopes_json.write(path, self.to_json(timings))


# ---------------------------------------------------------------------- stages
def load_input(cloud_or_path: PointCloud | str | os.PathLike, normals: NormalConfig = NormalConfig(),
               estimate_missing: bool = True) -> PointCloud:
    """A PointCloud with outward normals from a cloud, or from any file polysim reads (normals the
    input lacks stay None unless ``estimate_missing``).

    Files go through ``polysim.io.load``; in-memory clouds through ``polysim.io.prepare_cloud``, the
    same checks (finite, not coincident, collinear or flat) and the same normals policy (inward or
    random-sign normals re-oriented, missing ones estimated, with ``normals``), so a cloud is
    treated alike either way.
    """
    if isinstance(cloud_or_path, PointCloud):
        if len(cloud_or_path) < 10:
            raise PolysimError(f"{cloud_or_path.name}: {len(cloud_or_path)} points are too few to reconstruct")
        return io.prepare_cloud(cloud_or_path, config=normals, estimate_missing=estimate_missing)
    if not isinstance(cloud_or_path, (str, os.PathLike)):
        raise PolysimError(f"reconstruct: expected a PointCloud or a path, got {type(cloud_or_path).__name__}")
    cloud = io.load(cloud_or_path, config=normals, estimate_missing=estimate_missing)
    if len(cloud) < 10:
        raise PolysimError(f"{cloud.name}: {len(cloud)} points are too few to reconstruct")
    return cloud


def _part(candidate: PolytopeCandidate) -> Part:
    """The output record of a candidate: facet planes only, outward mesh (``Polytope.mesh``,
    whose bounded vertices come from Qhull's dual hull, each solved from its three planes)."""
    poly = checked_polytope(candidate.polytope)
    mesh = poly.mesh()
    return Part(planes=np.array(poly.planes), vertices=np.asarray(mesh.vertices, dtype=np.float64),
                faces=np.asarray(mesh.faces, dtype=np.int64), score=float(candidate.score),
                cluster=int(candidate.cluster))


def check_seed(seed: object) -> None:
    """Refuse a seed numpy's Generator cannot take (negative, fractional, not a number)."""
    require_number(seed, "seed", 0, integer=True)


def reconstruct(cloud_or_path: PointCloud | str | os.PathLike, config: Config | None = None, seed: int = 0,
                progress: Progress | None = None) -> Reconstruction:
    """Reconstruct a solid as a union of convex polytopes bounded by its fitted planes.

    Args:
        cloud_or_path: a PointCloud (outward normals, or none to estimate) or a file path
            (point cloud or mesh; a mesh is decomposed as the solid it bounds, ``config.mesh``,
            except closed flat-faced meshes, which are sampled and fitted with planes).
        config: stage settings; defaults everywhere when None.
        seed: seeds the one Generator every random step draws from (same seed -> same result).
            Ignored by solvers that promise the same parts for any seed (``Solver.seeded`` False:
            "exact"); their runs' few random steps (RANSAC hypotheses, subsamples) draw from seed 0.
            "auto" draws from the seed whichever solver it picks.
        progress: reporter for stage names and EA bars; silent when None.

    Raises:
        PolysimError: unreadable or unusable input, or a stage that found nothing to work with.
    """
    check_seed(seed)
    if config is not None and not isinstance(config, Config):
        raise PolysimError(f"reconstruct: config must be a polysim Config or None, got {type(config).__name__}")
    config = Config() if config is None else config
    progress = Progress(quiet=True) if progress is None else progress
    if isinstance(cloud_or_path, (str, os.PathLike)) and is_mesh_file(cloud_or_path):
        fields = _reconstruct_mesh(cloud_or_path, config, progress)
        if fields is not None:
            parts = [Part(*p) for p in fields.pop("parts")]
            return Reconstruction(polytopes=parts, config=config, **fields)
    seeded = config.solver not in SOLVERS or SOLVERS[config.solver].seeded  # "auto" may run the EA
    rng = np.random.default_rng(seed if seeded else 0)
    with progress.stage("load"):
        given = load_input(cloud_or_path, config.normals, estimate_missing=False)
        thinned = config.max_points is not None and len(given) > config.max_points
        if given.normals is None and not thinned:
            given = io.fill_normals(given, config.normals)
        # Every stage works on the cloud centred and scaled to a unit diagonal, so results do not
        # depend on units or position (×1e12, an offset of 1e12); parts are mapped back at the end.
        cloud, centre, scale = unit_frame(given)
    deadline = Deadline(config.time_limit)  # the reconstruction's budget, from the loaded cloud on
    sampled = {"downsampled": False, "input_points": len(cloud), "output_points": len(cloud)}
    if config.max_points is not None and len(cloud) > config.max_points:
        with progress.stage("downsample"):
            cloud, sampled = downsample(cloud, config.max_points, rng, config.downsample)
        progress.message(f"downsampled {sampled['input_points']} -> {sampled['output_points']} points "
                         f"(voxel {sampled['cell_fraction']:.2g} of the diagonal; max_points {config.max_points})")
    if cloud.normals is None:  # estimated at the density the stages work at: on a dense noisy cloud a
        with progress.stage("normals"):  # point's k neighbours span less than the noise
            cloud = io.fill_normals(cloud, config.normals)
    with progress.stage("open sides"):  # a ground sheet left out, a missing floor and walls assumed
        scan = find_open_sides(cloud, config.open_scan)
        sealed = closed_cloud(cloud, scan, config.normals)
    if scan.sides:
        progress.message("open scan: " + "; ".join(scan.in_frame(centre, scale).sides))
    diagonal = sealed.diagonal
    with progress.stage("planes"):
        planes = extract_closed_planes(sealed, scan, extract_planes, config.planes, random_state=rng, deadline=deadline)
        if len(planes) == 0:
            raise PolysimError(f"{cloud.name}: no planes found")
    solver_name = config.solver_for(len(planes))
    solver = SOLVERS[solver_name]
    with progress.stage("structure"):
        structured = structure(sealed, planes, config.structure)
        if len(structured) == 0:
            raise PolysimError(f"{cloud.name}: structuring left no points")
    if not config.object_scope(len(planes)):
        with progress.stage("clustering"):
            share = deadline.portion(CLUSTERING_SHARE)
            clusters = cluster(structured, planes.equations, config.clustering, random_state=rng, progress=progress,
                               volume=config.volume, margin=config.margin,
                               max_object_planes=config.max_object_planes, deadline=share)
            deadline.absorb(share)
    else:  # one "cluster": the whole object with every plane
        clusters = Clusters(np.zeros(len(structured), dtype=np.int64),
                            (np.arange(len(planes), dtype=np.int64),), "object")
    with progress.stage("volume"):
        groups = [(c if clusters.method != "object" else -1, clusters.labels == c, clusters.plane_sets[c])
                  for c in range(clusters.count)]
        extra = with_assumed(projected_inliers(sealed, planes), scan)
        problems = build_problems(structured, planes.equations, groups, config.volume, config.margin, diagonal,
                                  extra, deadline, samples=(sealed.points, sealed.normals))
        target = (problems[0].volume if problems and config.volume.source == "object"
                  else object_target(structured, extra, config.volume, diagonal, deadline))
        if scan.is_open:  # the space the closed cloud encloses is inside, whatever sheets it holds
            target = enclosed(target, sealed.points, scan)
            problems = [dataclasses.replace(p, volume=enclosed(p.volume, sealed.points, scan)) for p in problems]
    target_cut = deadline.hit  # the volume stages stop early once the limit has passed
    with progress.stage("polytopes"):
        search = deadline.portion(SEARCH_SHARE)
        candidates = [c for p in problems for c in solver.run(p, config, rng, progress, search)]
        deadline.absorb(search)
        if not candidates and deadline.hit:  # cut short with nothing: the EA's first guess at the object
            whole = problems[0] if len(problems) == 1 else merge_problems(problems)
            candidates = SOLVERS["ea"].run(whole, config, rng, progress, deadline)
    if deadline.hit:
        progress.message(f"warning: time limit reached ({config.time_limit:g} s): the search "
                         "returned its best result so far")
    with progress.stage("filter"):
        kept = filter_candidates(candidates, config.filter, scale=diagonal, deadline=deadline)
        parts = []
        box = np.stack([structured.points.min(axis=0), structured.points.max(axis=0)])
        for c in kept:  # a candidate no vertex enumeration can handle is not a usable part
            try:
                closed = close_open_sides(c.polytope, problems[0].bounds, box, float(structured.epsilon))
                if closed is not None:
                    parts.append(_part(dataclasses.replace(c, polytope=closed)))
            except PolysimError:
                continue
    with progress.stage("curved"):  # what the planes do not explain within the tolerance: the cloud's solid decomposed
        fitted, solid, curved = _curved_parts(sealed, planes, parts, config, diagonal, deadline)
    band = float(structured.epsilon)  # the fit band fidelity allows: the noise, or the tolerance the parts were fitted to
    if fitted is not None:
        parts, target = fitted, solid
        band = float(config.mesh.tolerance) * float(diagonal)
        progress.message(f"curved surfaces: {len(parts)} parts fitted to the cloud's solid within the tolerance "
                         f"({config.mesh.tolerance:g} of the diagonal)")
    if not parts:
        raise PolysimError(f"{cloud.name}: no convex part fits the points")
    with progress.stage("fidelity"):  # in the unit frame (its lengths are fractions of the diagonal)
        # a target cut short by the time limit is no measure of the parts: then judge against a whole one
        judged, judged_scan = cloud, scan
        if deadline.hit and len(cloud) > FIDELITY_POINTS_AT_LIMIT:  # its cost grows with the points
            keep = np.sort(rng.choice(len(cloud), FIDELITY_POINTS_AT_LIMIT, replace=False))
            judged, judged_scan = cloud.subset(keep), dataclasses.replace(scan, ground=scan.ground[keep])
        fidelity = measure([p.mesh() for p in parts], judged,
                           target=None if target_cut else (target, band), scan=judged_scan)
        fidelity = dataclasses.replace(fidelity, diagonal=float(fidelity.diagonal) * scale,
                                       distances=fidelity.distances if judged is cloud else None,
                                       closed_sides=scan.in_frame(centre, scale).sides)
    if not sampled["downsampled"]:
        out_cloud = given
    else:
        out_cloud = dataclasses.replace(cloud, points=cloud.points * scale + centre,
                                        plane_equations=planes_from_unit_frame(cloud.plane_equations, centre, scale),
                                        meta={**given.meta, "normals": cloud.meta.get("normals")})
    return Reconstruction(
        polytopes=[_part_back(p, centre, scale) for p in parts],
        planes=dataclasses.replace(planes, equations=planes_from_unit_frame(planes.equations, centre, scale)),
        clusters=clusters,
        structured=dataclasses.replace(structured, points=structured.points * scale + centre,
                                       epsilon=float(structured.epsilon) * scale),
        timings=dict(progress.timings), config=config, cloud=out_cloud, name=cloud.name,
        units=str(cloud.meta.get("units", "input")), diagonal=float(diagonal) * scale,
        info={"time_limit_reached": deadline.hit, "downsample": sampled, "curved": curved, "solver": solver_name,
              **({"open_scan": scan.in_frame(centre, scale).to_dict()} if scan.is_open else {})},
        volume=target, fidelity=fidelity,
    )


#: The plane pipeline's parts stand while they miss or overshoot less than this fraction of the
#: cloud's solid by more than the tolerance (``polysim.stages.cloud_solid.misfit``).
CURVED_MISFIT = 0.05
#: ... and the parts fitted to that solid replace them only when 95% of the points lie within this
#: many tolerances of them (and nearer than to the planes' parts).
CURVED_POINTS = 1.0


def _curved_parts(cloud: PointCloud, planes: Planes, parts: list[Part], config: Config, diagonal: float,
                  deadline: Deadline) -> tuple[list[Part] | None, TargetVolume | None, dict]:
    """Parts fitted to the cloud's solid (``polysim.stages.cloud_solid``) by the mesh decomposition
    within ``config.mesh``'s tolerance, that solid's target volume, and what was measured
    (``misfit`` of the planes' parts and of these), when the plane pipeline's ``parts`` miss the
    solid by more than ``CURVED_MISFIT`` and these miss it less; else None, None and the measures."""
    info: dict = {"used": False}
    if deadline.hit:
        return None, None, info
    tolerance = float(config.mesh.tolerance) * float(diagonal)
    meshes = [p.mesh() for p in parts]
    if parts:  # every point the planes' parts explain within the tolerance: nothing curved is left over
        info["points_p95"] = near = float(np.percentile(distance_to_union(meshes, cloud.points), 95))
        if near <= tolerance:
            return None, None, info
    try:
        solid = cloud_solid(cloud, planes, config.volume, diagonal, deadline)
    except PolysimError:  # the cloud encloses nothing (a sheet): the planes' parts stand
        return None, None, info
    info["misfit_planes"] = before = misfit(meshes, solid, tolerance) if parts else 1.0
    if before <= CURVED_MISFIT or deadline.expired():  # not started past the limit
        return None, None, info
    # fitted on the mesh path's grid, finer than the volume stage's: the parts answer to it within the tolerance
    fine = dataclasses.replace(config.volume, spacing=min(config.volume.spacing, 1.0 / SolidConfig().resolution))
    try:
        solid = cloud_solid(cloud, planes, fine, diagonal, deadline)
    except PolysimError:
        return None, None, info
    info["misfit_planes"] = before = misfit(meshes, solid, tolerance) if parts else 1.0
    if before <= CURVED_MISFIT:  # the finer solid is the judge: within it, the planes' parts stand
        return None, None, info
    hulls = decompose(solid, config.mesh, deadline).hulls
    fitted = [Part(h.planes, h.vertices, h.faces, f, i) for i, (h, f) in enumerate(zip(hulls, inside_fractions(solid, hulls)))]
    fitted_meshes = [p.mesh() for p in fitted]
    info["misfit_solid"] = after = misfit(fitted_meshes, solid, tolerance) if fitted else 1.0
    if after >= before:
        return None, None, info
    # the solid is only the cloud's guess: the parts fitted to it must also explain the points
    info["points_p95_solid"] = near = (float(np.percentile(distance_to_union(fitted_meshes, cloud.points), 95))
                                       if fitted else np.inf)
    if near > min(CURVED_POINTS * tolerance, info.get("points_p95", np.inf)):
        return None, None, info
    info["used"] = True
    return fitted, solid_target(solid.inside, solid.origin, solid.spacing), info


def _reconstruct_mesh(path: str | os.PathLike, config: Config, progress: Progress) -> dict | None:
    """The fields of the :class:`polysim.pipeline.Reconstruction` of a mesh file (``config``: its
    Config; ``parts``: (planes, vertices, faces, score, cluster) per part), or None for a closed
    flat-faced mesh: the plane pipeline recovers those exactly from their samples (its fitted
    planes are the faces), so the caller samples it into a cloud instead."""

    settings = config.mesh
    with progress.stage("load"):
        solid = load_mesh_solid(path)
    if solid.info["planar"] and solid.info["watertight"]:
        return None
    deadline = Deadline(config.time_limit)  # as for a cloud: the budget runs from the loaded input on
    with progress.stage("decompose"):
        search = deadline.portion(MESH_SEARCH_SHARE)
        result = decompose(solid, settings, search)
        deadline.absorb(search)
    if not result.hulls:
        raise PolysimError(f"{path}: no convex part fits the mesh")
    parts = [(h.planes, h.vertices, h.faces, f, i) for i, (h, f) in enumerate(zip(result.hulls, inside_fractions(solid, result.hulls)))]
    # the input the parts answer to is the solid's boundary: samples of faces inside it (a visual
    # mesh's internal walls, overlapping bodies) are covered by the parts, not on their surface
    on = solid.boundary if solid.boundary.any() else np.ones(len(solid.surface), dtype=bool)
    cloud = PointCloud(solid.surface[on], solid.surface_normals[on], name=solid.name,
                       meta={"source": "mesh", "mesh_vertices": solid.vertices, "mesh_faces": solid.faces})
    judged, grid, spacing, thresholds = cloud, solid.inside, solid.spacing, FidelityThresholds()
    if deadline.hit or deadline.expired():  # past the limit: subsamples of the points, the parts' surface and the cells
        stride = -(-len(cloud) // FIDELITY_POINTS_AT_LIMIT)
        judged = cloud.subset(np.arange(0, len(cloud), stride))
        grid, spacing = solid.inside[::2, ::2, ::2], 2.0 * solid.spacing
        thresholds = dataclasses.replace(thresholds, surface_samples=min(thresholds.surface_samples, FIDELITY_POINTS_AT_LIMIT))
    target = solid_target(grid, solid.origin, spacing)
    with progress.stage("fidelity"):  # the checks' measures, against the mesh's surface and solid; the
        # fit band is the tolerance the user asked for, as a cloud's is its noise (limits grow with it)
        fidelity = measure([trimesh.Trimesh(h.vertices, h.faces, process=False) for h in result.hulls], judged, thresholds,
                           target=(target, float(settings.tolerance) * float(cloud.diagonal)), mesh_inside=grid)
        if judged is not cloud:  # per-point distances of a subsample would be paired with the whole cloud
            fidelity = dataclasses.replace(fidelity, distances=None)
    planes = Planes(np.asarray(solid.planes), np.full(len(cloud), -1, dtype=np.int64))
    clusters = Clusters(np.zeros(0, dtype=np.int64), tuple(np.zeros(0, dtype=np.int64) for _ in parts), "mesh")
    scalars = {k: v for k, v in solid.info.items() if isinstance(v, (bool, int, float, str))}
    return dict(
        parts=parts, planes=planes, clusters=clusters, structured=None, timings=dict(progress.timings),
        cloud=cloud, name=solid.name, units="input", diagonal=float(solid.diagonal),
        info={"time_limit_reached": deadline.hit, "downsample": {"downsampled": False},
              "mesh": {**scalars, **result.info}},
        volume=target, fidelity=fidelity,
    )


def _part_back(part: Part, centre: np.ndarray, scale: float) -> Part:
    """A part found in the unit frame, in the input's units and frame."""
    return dataclasses.replace(part, planes=planes_from_unit_frame(part.planes, centre, scale),
                               vertices=part.vertices * scale + centre)
