"""The benchmark's inputs: synthetic test solids under noise, outliers and rigid motion, and real files.

A ``Case`` is a small JSON-able description; ``build_case`` turns it into the cloud every method gets
plus the ground truth it is scored against. Everything is seeded from the case id (CRC32), so a case
is the same cloud byte for byte on every run and machine.

Grid (not the full cross product, which would be 12 solids x 3 x 3 x 3 = 324 clouds):
- ``base``: every solid at 30k points, the noise sweep (0, 0.3%, 1% of the diagonal) at 1% outliers
  plus the outlier sweep (0, 1%, 5%) at 0.3% noise: 5 clouds per solid. 0.3% / 1% is the *judged*
  configuration of issue 5 and the one every peer also runs on.
- ``size``: every solid at 10k and 100k points at the judged noise/outliers.
- ``real``: the files in ``../shared/data`` (meshes sampled to 30k points by ``polysim.io.load``).
- ``scaling``: two solids from 10k to 1M points (judged noise/outliers), polysim only.
- ``noise``: every solid at 0.3% and 1% noise (1% outliers, 30k points) on ``NOISE_REPLICAS`` more
  clouds each (their own seeds and poses), so the noise targets of issue 17 are judged on three
  clouds per solid and level with the ``base`` one; polysim only.
- ``sampled``: the real meshes of issue 17 (``SAMPLED_FILES``) sampled into 30k-point clouds with
  0.3% noise, once with their face normals and once without (normals estimated, as a scan's are),
  scored against the mesh's own winding-number solid (``polysim.io.mesh_solid``); CoACD runs on the
  mesh itself.
- ``unoriented``: the scaling solids at 30k and 1M points (judged noise/outliers) without normals
  (issue 17: the 1M cloud should give the 30k one's part count and IoU within 0.01), polysim only.
- ``frontier``: the larger scenes of ``polysim.evaluation.shapes.FRONTIER`` (issue 17: tens of parts,
  thin walls) at 30k points, 0.3% and 1% noise at 1% outliers, polysim only; not judged.
"""

from __future__ import annotations

import dataclasses
import os
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from polysim.geometry.cloud import PointCloud
from polysim.geometry.polytope import Polytope, union_mesh
from polysim.evaluation.shapes import FRONTIER, SOLIDS, TestSolid, get_solid, random_rigid_transform, sample_surface

#: The real files (``../shared/data`` beside the checkout, as in tests/conftest.py; env override).
DATA_DIR = Path(os.environ.get("POLYSIM_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))

JUDGED_NOISE = 0.003  # fraction of the diagonal
JUDGED_OUTLIERS = 0.01  # fraction of the points
BASE_POINTS = 30_000
NOISES = (0.0, 0.003, 0.01)
OUTLIER_RATES = (0.0, 0.01, 0.05)
SIZES = (10_000, 100_000)
SCALING_SOLIDS = ("l_bracket", "table")
SCALING_SIZES = (10_000, 30_000, 100_000, 300_000, 1_000_000)
QUICK_SCALING_SIZES = (5_000, 10_000)
UNORIENTED_SIZES = (30_000, 1_000_000)
FRONTIER_NOISES = (0.003, 0.01)
NOISE_LEVELS = (0.003, 0.01)
NOISE_REPLICAS = 2
#: Real meshes sampled into clouds (issue 17): watertight CAD part, two open house meshes.
SAMPLED_FILES = ("fandisk.off", "building.off", "domik.obj")


@dataclass(frozen=True)
class Case:
    """One benchmark input.

    Attributes:
        id: unique name, also the seed source (``seed``).
        group: "base", "size", "noise", "real", "sampled", "frontier", "scaling" or "unoriented".
        solid: the test solid's name (synthetic cases) or None.
        path: the data file's name in ``DATA_DIR`` (real cases) or None.
        n_points: points sampled (synthetic, and meshes) (count).
        noise: Gaussian noise sigma, fraction of the diagonal. outliers: fraction of the points.
        true_parts: the known convex part count, None when unknown.
        judged: True for the configuration issue 5's targets are judged on.
        normals: the cloud keeps its sampled normals (False: the methods get points only).
    """

    id: str
    group: str
    solid: str | None = None
    path: str | None = None
    n_points: int = BASE_POINTS
    noise: float = 0.0
    outliers: float = 0.0
    true_parts: int | None = None
    judged: bool = False
    normals: bool = True

    @property
    def seed(self) -> int:
        return zlib.crc32(self.id.encode()) & 0x7FFFFFFF

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BuiltCase:
    """A case ready to run: the cloud given to every method and what it is scored against.

    Attributes:
        cloud: oriented cloud; synthetic clouds carry NO ground-truth labels (methods must not see them).
        reference: the true solid (parts: Polytopes or closed meshes) or None when unknown.
        exact_mesh: a closed mesh of the true solid for peers that take meshes (CoACD path b), or None.
        solid: the mesh's winding-number solid (``polysim.io.mesh_solid.MeshSolid``) the parts are
            scored against instead of ``reference`` (group "sampled"), or None.
    """

    case: Case
    cloud: PointCloud
    reference: list | None
    exact_mesh: trimesh.Trimesh | None
    solid: object = None


def _synthetic_id(solid: str, n: int, noise: float, outliers: float) -> str:
    return f"{solid}/n{noise:g}/o{outliers:g}/{n // 1000}k"


def synthetic_case(solid: str, n: int, noise: float, outliers: float, group: str) -> Case:
    judged = group == "base" and noise == JUDGED_NOISE and outliers == JUDGED_OUTLIERS and n == BASE_POINTS
    prefix = "scaling/" if group == "scaling" else ""  # its own clouds (own seeds), not the size sweep's
    return Case(prefix + _synthetic_id(solid, n, noise, outliers), group, solid=solid, n_points=n, noise=noise,
                outliers=outliers, true_parts=get_solid(solid).part_count, judged=judged)


def unoriented_case(solid: str, n: int) -> Case:
    """``solid`` at ``n`` points, judged noise/outliers, given to the methods without normals."""
    case = synthetic_case(solid, n, JUDGED_NOISE, JUDGED_OUTLIERS, "unoriented")
    return dataclasses.replace(case, id=f"unoriented/{case.id}", normals=False)


def noise_replica(solid: str, noise: float, replica: int) -> Case:
    """The ``replica``-th extra cloud of ``solid`` at ``noise`` (group "noise"; own id, so own seed)."""
    case = synthetic_case(solid, BASE_POINTS, noise, JUDGED_OUTLIERS, "noise")
    return dataclasses.replace(case, id=f"noise/{case.id}/r{replica}")


#: Real files: (file, true part count or None, how the reference is obtained).
REAL_FILES = (
    ("test_points.vg", 3, "test_mesh.ply"),
    ("PC93.xyz", 3, "PC93_implicit.txt"),
    ("two_intersecting_boxes.ply", 2, None),
    ("toy_data.bvg", None, None),
    ("cube.pwn", None, None),
    ("tray_textured.obj", 5, "self"),
    ("cubes.off", 2, "self"),
    ("link0.stl", None, "self"),
)


def all_cases(quick: bool = False) -> list[Case]:
    """The full grid (module docstring), or the ``--quick`` handful."""
    if quick:
        # the judged configuration at 10k points stands in for the 30k one (targets still evaluated)
        cases = [dataclasses.replace(synthetic_case(s, 10_000, JUDGED_NOISE, JUDGED_OUTLIERS, "base"), judged=True)
                 for s in ("box", "l_bracket")]
        cases += [synthetic_case("box", n, JUDGED_NOISE, JUDGED_OUTLIERS, "scaling") for n in QUICK_SCALING_SIZES]
        return cases
    cases: list[Case] = []
    for solid in SOLIDS:
        configs = {(nz, JUDGED_OUTLIERS) for nz in NOISES} | {(JUDGED_NOISE, o) for o in OUTLIER_RATES}
        for noise, outliers in sorted(configs):
            cases.append(synthetic_case(solid, BASE_POINTS, noise, outliers, "base"))
        for n in SIZES:
            cases.append(synthetic_case(solid, n, JUDGED_NOISE, JUDGED_OUTLIERS, "size"))
    for name, parts, _ in REAL_FILES:
        if (DATA_DIR / name).exists():
            cases.append(Case(f"real/{name}", "real", path=name, n_points=BASE_POINTS, true_parts=parts))
    for name in SAMPLED_FILES:
        if (DATA_DIR / name).exists():
            cases += [sampled_case(name, normals) for normals in (True, False)]
    for solid in SOLIDS:
        for noise in NOISE_LEVELS:
            cases += [noise_replica(solid, noise, r) for r in range(1, NOISE_REPLICAS + 1)]
    for solid in FRONTIER:
        for noise in FRONTIER_NOISES:
            cases.append(synthetic_case(solid, BASE_POINTS, noise, JUDGED_OUTLIERS, "frontier"))
    for solid in SCALING_SOLIDS:
        for n in SCALING_SIZES:
            cases.append(synthetic_case(solid, n, JUDGED_NOISE, JUDGED_OUTLIERS, "scaling"))
    cases += [unoriented_case(solid, n) for solid in SCALING_SOLIDS for n in UNORIENTED_SIZES]
    return cases


def sampled_case(name: str, normals: bool) -> Case:
    """The mesh ``name`` sampled into a 30k-point cloud at the judged noise, with or without normals."""
    return Case(f"sampled/{name}/{'normals' if normals else 'no-normals'}", "sampled", path=name,
                n_points=BASE_POINTS, noise=JUDGED_NOISE, normals=normals)


def select(cases: list[Case], patterns: list[str] | None) -> list[Case]:
    """Cases whose id contains any of ``patterns`` (all when None), whose group is one of them, or
    whose id is one given as ``=id``."""
    if not patterns:
        return cases
    return [c for c in cases if f"={c.id}" in patterns
            or any(p == c.group or p in c.id for p in patterns if not p.startswith("="))]


# ---------------------------------------------------------------------- building
def build_case(case: Case) -> BuiltCase:
    """The cloud and ground truth of ``case`` (deterministic from ``case.seed``)."""
    if case.solid is not None:
        return _build_synthetic(case)
    if case.group == "sampled":
        return _build_sampled(case)
    return _build_real(case)


def _build_synthetic(case: Case) -> BuiltCase:
    base = get_solid(case.solid)
    solid = base.transformed(random_rigid_transform(case.seed, size=base.diagonal))
    sample = sample_surface(solid, case.n_points, case.noise, case.outliers, random_state=case.seed + 1)
    # strip the true plane and part labels: methods get points and normals only (or points only)
    cloud = PointCloud(sample.points, sample.normals if case.normals else None, name=case.solid)
    return BuiltCase(case, cloud, list(solid.parts), solid.union_mesh())


def _closed_parts(path: Path) -> list[trimesh.Trimesh]:
    """A mesh file's connected closed components (vertices merged across UV/normal seams)."""
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    parts = [p for p in mesh.split(only_watertight=False) if p.is_volume]
    return parts


def pc93_reference(planes_file: Path, points: np.ndarray) -> list[Polytope] | None:
    """The H-shaped extrusion of PC93 as three boxes built from its ground-truth plane offsets.

    The 14 planes are axis-aligned: four x offsets, four (with duplicates) z offsets, two y offsets.
    The H is the two outer uprights (full z) and a crossbar between the inner x planes and the inner
    z planes. Returned only if the points lie on its surface (mean distance < 0.1% of the diagonal),
    otherwise None (no IoU rather than a wrong one).
    """
    rows = []
    for line in planes_file.read_text().splitlines():
        if "[" in line:
            inner = line[line.rindex("[") + 1: line.index("]")]
            rows.append([float(v) for v in inner.split()])
    eq = np.asarray(rows)  # a x + b y + c z + d = 0
    axis = np.argmax(np.abs(eq[:, :3]), axis=1)
    offsets = -eq[:, 3] / eq[np.arange(len(eq)), axis]
    xs, ys, zs = (np.unique(np.round(offsets[axis == k], 9)) for k in range(3))
    if len(xs) != 4 or len(ys) != 2 or len(zs) != 4:
        return None
    y0, y1 = ys
    parts = [
        Polytope.box(np.array([xs[0], y0, zs[0]]), np.array([xs[1], y1, zs[3]])),
        Polytope.box(np.array([xs[2], y0, zs[0]]), np.array([xs[3], y1, zs[3]])),
        Polytope.box(np.array([xs[0], y0, zs[1]]), np.array([xs[3], y1, zs[2]])),  # crossbar, overlapping
    ]
    mesh = union_mesh(parts)
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    _, dist, _ = trimesh.proximity.ProximityQuery(mesh).on_surface(points[:: max(1, len(points) // 5000)])
    return parts if float(np.mean(dist)) < 1e-3 * diag else None


def _build_sampled(case: Case) -> BuiltCase:
    """Seeded area-weighted samples of the mesh with Gaussian noise (``case.noise`` of the diagonal),
    normals dropped unless ``case.normals``; the truth is the mesh's winding-number solid."""
    from polysim.io import load
    from polysim.io.mesh_solid import load_mesh_solid

    path = DATA_DIR / case.path
    seed = zlib.crc32(f"sampled/{case.path}".encode()) & 0x7FFFFFFF  # both variants: the same points
    sampled = load(path, n_samples=case.n_points, random_state=seed)
    rng = np.random.default_rng(seed + 1)
    points = sampled.points + rng.normal(0.0, case.noise * sampled.diagonal, sampled.points.shape)
    cloud = PointCloud(points, sampled.normals if case.normals else None, name=path.stem)
    mesh = trimesh.load(path, force="mesh", process=False)
    return BuiltCase(case, cloud, None, trimesh.Trimesh(mesh.vertices, mesh.faces, process=False),
                     solid=load_mesh_solid(path))


def _build_real(case: Case) -> BuiltCase:
    from polysim.io import load

    path = DATA_DIR / case.path
    cloud = load(path, n_samples=case.n_points, random_state=case.seed)
    ref_kind = {name: ref for name, _, ref in REAL_FILES}[case.path]
    reference = None
    if ref_kind == "self":
        reference = _closed_parts(path) or None
    elif ref_kind == "PC93_implicit.txt":
        reference = pc93_reference(DATA_DIR / ref_kind, cloud.points)
    elif ref_kind is not None:
        reference = _closed_parts(DATA_DIR / ref_kind) or None
    exact = union_mesh(reference) if reference else None
    return BuiltCase(case, cloud, reference, exact)
