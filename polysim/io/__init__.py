"""Input: every supported file to a ``PointCloud`` with unit outward normals.

``load`` dispatches on the extension (case-insensitive), one module per format family like trimesh's
``exchange/``: ``ply`` (clouds and meshes), ``xyz`` (XYZ/PWN/TXT/CSV), ``npy`` (NPY/NPZ), ``vg``
(vg/bvg with plane groups) and ``mesh`` (OBJ/STL/OFF/glTF, plus the sampler). Checks shared by all
formats (finite rows, at least 4 points, a valid normals mode) and the normals policy live here.

Normals policy (``normals=``):
    ``"auto"`` (default): file normals are kept if they pass at least ``KEEP_EVIDENCE`` of the
    cloud's clear outside votes (``polysim.io.normals.outward_evidence``: exterior on one side,
    interior or a thin plate's other sheet on the other), or agree with the outward orientation
    computed by ``polysim.io.normals`` on at least ``KEEP_AGREEMENT`` of the points where that
    orientation is confident; otherwise the file's normal *lines* are kept and their signs re-oriented outward
    (PolyFit/abspy/CGAL files often store unoriented normals: ``cube.pwn``, ``test_points.vg``).
    Missing (or zero-length) normals are estimated by PCA and oriented, and so are normals that
    ignore the points' surface (``polysim.io.normals.normals_ignore_geometry``: all one way, say).
    ``"estimate"``: ignore file normals; estimate and orient.
    ``"orient"``: always re-orient the file's normal lines (estimate when missing).
    ``"keep"``: use file normals as stored (only normalised); estimate when missing.
Mesh files are sampled (``n_samples`` points, by area, seeded by ``random_state``) with face normals
from a winding that each closed component's volume makes outward; in ``"auto"`` mode these are kept
(parts of multi-body meshes overlap, so the cloud's own outside test would misjudge buried faces).
Samples on faces buried inside (or pressed against) another closed body of the mesh are dropped
and replaced, so the cloud covers only the union's visible surface (``meta["buried_fraction"]``).
``meta`` of a sampled mesh holds ``mesh_vertices``, ``mesh_faces`` (outward-wound) and
``mesh_face_index`` (the triangle of each point). ``meta["normals"]`` records what happened: ``file``, ``file-reoriented`` or ``estimated``.
"""

from __future__ import annotations

import dataclasses

from pathlib import Path

import numpy as np

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError, describe
from polysim.io.normals import (NormalConfig, estimate_normals, normals_ignore_geometry, orientation_signs,
                                outward_evidence, unit_vectors)
from polysim.io._common import RawCloud, RawMesh, atomic_write, fail
from polysim.io.mesh import buried_mask, orient_components, read_gltf, read_obj, read_off, read_stl, sample_mesh
from polysim.io.npy import read_npy, read_npz
from polysim.io.ply import read_ply, save_ply
from polysim.io.vg import read_bvg, read_vg
from polysim.io.xyz import read_xyz

__all__ = ["load", "prepare_cloud", "check_solid_extent", "save_ply", "sample_mesh", "atomic_write", "READERS",
           "NORMAL_MODES", "KEEP_AGREEMENT"]

#: Extension (lower case, with dot) -> reader returning RawCloud or RawMesh.
READERS = {
    ".ply": read_ply,
    ".xyz": read_xyz, ".pwn": read_xyz, ".txt": read_xyz, ".csv": read_xyz,
    ".npy": read_npy, ".npz": read_npz,
    ".vg": read_vg, ".bvg": read_bvg,
    ".obj": read_obj, ".stl": read_stl, ".off": read_off, ".glb": read_gltf, ".gltf": read_gltf,
}  # fmt: skip
NORMAL_MODES = ("auto", "estimate", "orient", "keep")
#: In "auto" mode, file normals are trusted when at least this fraction agrees with the orientation.
KEEP_AGREEMENT = 0.98
#: ... or when they pass at least this fraction of the cloud's clear outside votes
#: (``polysim.io.normals.outward_evidence``; unoriented normals pass about half).
KEEP_EVIDENCE = 0.85
MIN_POINTS = 4
#: Mesh vertices beyond this magnitude are refused: triangle areas (squares) would overflow float64.
MAX_MESH_COORDINATE = 1e150
#: A cloud whose extent across its thinnest principal axis is below this fraction of its largest
#: extent is flat (or collinear): it bounds no volume. Float32 files of a rotated plane reach ~1e-7.
FLAT_TOLERANCE = 1e-6
#: Points closer than this fraction of the cloud's (1-99 percentile) extent are one point (duplicates).
DUPLICATE_TOLERANCE = 1e-7


def load(
    path: str | Path,
    *,
    n_samples: int = 30000,
    random_state: int | np.random.Generator | None = 0,
    normals: str = "auto",
    k: int = 16,
    config: NormalConfig | None = None,
    estimate_missing: bool = True,
) -> PointCloud:
    """Read a point cloud or mesh file into a ``PointCloud`` named after the file stem.

    Args:
        path: the file; its extension picks the reader (see ``READERS``).
        n_samples: points sampled from mesh files (count); ignored for point clouds.
        random_state: seed or Generator for mesh sampling; the same seed gives the same cloud.
        normals: normals policy, one of ``NORMAL_MODES`` (see the module docstring).
        k: neighbours for normal estimation and orientation (count).
        config: every setting of normal estimation and orientation (default ``NormalConfig(k=k)``).
        estimate_missing: estimate normals the file lacks; when False they stay None (a caller that
            thins the cloud first estimates them at the density it works at).
    Raises:
        PolysimError: for every bad input, with a one-line message naming the file and the problem.
    """
    path = Path(path)
    if normals not in NORMAL_MODES:
        raise PolysimError(f"{path}: unknown normals mode {normals!r}; valid: {', '.join(NORMAL_MODES)}")
    raw = read_raw(path)
    meta = dict(raw.meta)
    mode = normals
    if isinstance(raw, RawMesh):
        raw = _sample(path, raw, n_samples, random_state, meta)
        mode = "keep" if normals == "auto" else normals  # the (volume-oriented) winding is trusted
    points, file_normals, labels = _valid_rows(path, raw)
    defer = not estimate_missing and raw.plane_params is None  # plane groups are oriented by the normals
    oriented, how = _normals(points, file_normals, mode, config or NormalConfig(k=k), defer)
    meta["normals"] = how
    equations = None
    if raw.plane_params is not None:
        labels, equations, dropped = _plane_equations(points, oriented, labels, raw.plane_params)
        meta["dropped_groups"] = dropped
    return PointCloud(points, oriented, labels, equations, path.stem, meta)


def prepare_cloud(cloud: PointCloud, *, normals: str = "auto", k: int = 16,
                  config: NormalConfig | None = None, estimate_missing: bool = True) -> PointCloud:
    """An in-memory cloud checked and oriented exactly as ``load`` treats a file's points.

    The same checks (finite rows, at least 4 points, not coincident, collinear or flat) and the same
    normals policy (``normals=``, see the module docstring): a cloud whose normals point inward or
    have random signs comes back oriented outward, one without normals gets estimated ones.
    ``meta["normals"]`` records what was done; ``estimate_missing`` as in :func:`load`.
    """
    if normals not in NORMAL_MODES:
        raise PolysimError(f"{cloud.name}: unknown normals mode {normals!r}; valid: {', '.join(NORMAL_MODES)}")
    points, file_normals, labels = _valid_rows(cloud.name, RawCloud(cloud.points, cloud.normals, cloud.plane_labels))
    oriented, how = _normals(points, file_normals, normals, config or NormalConfig(k=k), not estimate_missing)
    return PointCloud(points, oriented, labels, cloud.plane_equations, cloud.name, {**cloud.meta, "normals": how})


def fill_normals(cloud: PointCloud, config: NormalConfig | None = None) -> PointCloud:
    """A checked cloud (as :func:`load` or :func:`prepare_cloud` return it with ``estimate_missing``
    False) with its missing normals estimated and oriented outward; its rows are not checked again."""
    oriented, how = _normals(cloud.points, None, "auto", config or NormalConfig())
    return dataclasses.replace(cloud, normals=oriented, meta={**cloud.meta, "normals": how})


def check_solid_extent(name: Path | str, points: np.ndarray) -> None:
    """Refuse points that lie on one line or in one plane (they bound no volume), with a clear error."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = float(np.max(0.5 * hi - 0.5 * lo))
    unit = (points - (0.5 * lo + 0.5 * hi)) / size  # no overflow for any scale or offset
    unit -= unit.mean(axis=0)
    _, axes = np.linalg.eigh(unit.T @ unit)
    across = np.ptp(unit @ axes, axis=0) / np.ptp(unit @ axes, axis=0).max()  # thinnest first
    if across[1] < FLAT_TOLERANCE:
        raise fail(name, f"all {len(points)} points lie on one line: a line bounds no volume")
    if across[0] < FLAT_TOLERANCE:
        raise fail(name, f"all {len(points)} points lie in one plane (thickness {across[0]:.1e} of the "
                         "extent): a flat cloud bounds no volume to decompose")  # fmt: skip


def _read(path: Path, reader) -> RawCloud | RawMesh:
    """Run a reader; anything but PolysimError escaping it is turned into one (a reader bug)."""
    try:
        return reader(path)
    except PolysimError:
        raise
    except MemoryError:
        raise fail(path, "not enough memory to read the file") from None
    except Exception as exc:  # the safety net: never a stack trace for a bad file
        raise fail(path, f"cannot parse the file ({describe(exc)})") from None


def check_mesh(path: Path | str, mesh: RawMesh) -> None:
    """Refuse a mesh without faces, with out-of-range indices or non-finite/huge used vertices."""
    vertices, faces = mesh.vertices, mesh.faces
    if len(faces) == 0:
        raise fail(path, "the mesh has no faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise fail(path, f"face index out of range (the mesh has {len(vertices)} vertices)")
    used = vertices[np.unique(faces)]
    if not np.all(np.isfinite(used)):
        raise fail(path, "the mesh has vertices with NaN or infinite coordinates")
    if np.max(np.abs(used)) > MAX_MESH_COORDINATE:
        raise fail(path, f"mesh coordinates beyond ±{MAX_MESH_COORDINATE:g} (areas would overflow)")


def read_raw(path: str | Path) -> RawCloud | RawMesh:
    """The file's raw content as its reader returns it (same checks and errors as ``load``)."""
    path = Path(path)
    if not path.exists():
        raise fail(path, "no such file")
    if path.is_dir():
        raise fail(path, "is a directory, not a file")
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise fail(path, f"unknown file extension {path.suffix!r}; supported: {', '.join(sorted(READERS))}")
    if path.stat().st_size == 0:
        raise fail(path, "the file is empty")
    return _read(path, reader)


def _sample(path: Path, mesh: RawMesh, n_samples: int, random_state, meta: dict) -> RawCloud:
    if not isinstance(n_samples, (int, np.integer)) or n_samples < MIN_POINTS:
        raise fail(path, f"n_samples must be an integer >= {MIN_POINTS}, got {n_samples!r}")
    check_mesh(path, mesh)
    vertices, faces = mesh.vertices, orient_components(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(random_state)
    points, normals, face = sample_mesh(vertices, faces, int(n_samples), rng, name=str(path))
    buried = buried_mask(vertices, faces, points, normals)
    exposed = 1.0 - buried.mean()
    if buried.any() and exposed > 0.0:  # resample more, keep a seeded subset of the exposed samples
        more = int(np.ceil(1.1 * n_samples / exposed)) + 16
        points, normals, face = sample_mesh(vertices, faces, more, rng, name=str(path))
        keep = np.flatnonzero(~buried_mask(vertices, faces, points, normals))
        if len(keep) > n_samples:
            keep = np.sort(rng.choice(keep, size=int(n_samples), replace=False))
        points, normals, face = points[keep], normals[keep], face[keep]
    meta.update(source="mesh", mesh_vertices=vertices, mesh_faces=faces, mesh_face_index=face,
                buried_fraction=float(1.0 - exposed))  # fmt: skip
    return RawCloud(points, normals, meta=meta)


def _valid_rows(path: Path | str, raw: RawCloud) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Points, normals and labels after rejecting non-finite rows and too-small clouds."""
    points = np.asarray(raw.points, dtype=np.float64)
    if len(points) == 0:
        raise fail(path, "no points")
    bad = ~np.all(np.isfinite(points), axis=1)
    if raw.normals is not None:
        bad |= ~np.all(np.isfinite(raw.normals), axis=1)
    if bad.any():
        raise fail(path, f"{int(bad.sum())} of {len(points)} rows have NaN or infinite values")
    if len(points) < MIN_POINTS:
        raise fail(path, f"only {len(points)} points; at least {MIN_POINTS} are needed")
    with np.errstate(over="ignore"):
        extent = float(np.ptp(points, axis=0).max())
    if not np.isfinite(extent):
        raise fail(path, "coordinates span more than float64 can represent")
    if extent == 0.0:
        raise fail(path, f"all {len(points)} points coincide")
    check_solid_extent(path, points)
    keep = first_of_duplicates(points)
    if keep is None:
        return points, raw.normals, raw.plane_labels
    pick = (lambda a: None if a is None else np.asarray(a)[keep])
    return points[keep], pick(raw.normals), pick(raw.plane_labels)


def first_of_duplicates(points: np.ndarray) -> np.ndarray | None:
    """Indices (in input order) of the points left when each group of points closer than
    ``DUPLICATE_TOLERANCE`` of the cloud's extent keeps only its first; None when there are none.

    Repeated points (merged scans, exported twice) carry no geometry but halve every spacing
    estimate and so every threshold derived from it. The extent is the 1-99 percentile range, so a
    far outlier does not widen it; points beyond a million extents away are left alone. Sorting
    voxel cells collapses points that share one; a pair search within one cell size then catches
    pairs split by a cell boundary (at most 26 per point), dropping the later point of each.
    """
    from scipy.spatial import cKDTree

    lo, hi = np.percentile(points, [1.0, 99.0], axis=0)
    scale = float(np.max(hi - lo))
    if not scale > 0.0:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        unit = (points - (0.5 * lo + 0.5 * hi)) / scale
    near = np.flatnonzero(np.all(np.abs(unit) < 1e6, axis=1))
    cells = np.floor(unit[near] / DUPLICATE_TOLERANCE).astype(np.int64)
    order = np.lexsort(cells.T[::-1])  # stable: the first of equal cells comes first
    same = np.all(cells[order[1:]] == cells[order[:-1]], axis=1)
    first = np.sort(order[np.r_[True, ~same]])
    pairs = cKDTree(unit[near[first]]).query_pairs(DUPLICATE_TOLERANCE, output_type="ndarray")
    drop = near[np.setdiff1d(np.arange(len(near)), first)]
    drop = np.concatenate([drop, near[first[np.unique(pairs.max(axis=1))]]]) if len(pairs) else drop
    if not len(drop):
        return None
    return np.setdiff1d(np.arange(len(points)), drop)


def _normals(points: np.ndarray, file_normals: np.ndarray | None, mode: str,
             config: NormalConfig, defer: bool = False) -> tuple[np.ndarray | None, str]:
    """Unit outward normals per the policy in the module docstring, and what was done; None for
    missing normals when ``defer``."""
    unit = None if file_normals is None else unit_vectors(file_normals)
    if unit is not None and np.any(np.all(unit == 0.0, axis=1)):
        unit = None  # zero rows: the file has no usable normals
    if unit is None and defer:
        return None, "missing"
    if unit is not None and mode == "auto" and outward_evidence(points, unit, config) >= KEEP_EVIDENCE:
        return unit, "file"
    ignored = unit is not None and mode in ("auto", "orient") and normals_ignore_geometry(points, unit, config.k)
    if unit is None or mode == "estimate" or ignored:
        estimated = estimate_normals(points, config.k, config.chunk, config.noise_spread, config.max_k,
                                     config.refits)
        signs, _ = orientation_signs(points, estimated, config)
        return estimated * signs[:, None], "estimated (the file's normals disagree with its points)" if ignored \
            else "estimated"
    if mode == "keep":
        return unit, "file"
    signs, confident = orientation_signs(points, unit, config)
    if mode == "auto" and (not confident.any() or np.mean(signs[confident] > 0) >= KEEP_AGREEMENT):
        return unit, "file"
    return unit * signs[:, None], "file-reoriented"


def _plane_equations(points: np.ndarray, normals: np.ndarray, labels: np.ndarray, params: np.ndarray) -> tuple:
    """Groups' ``a b c d`` to rows ``nx ny nz d`` with ``n·x = d``, n oriented like the group's normals.

    Groups stored without parameters (abspy writes zeros) are fitted by PCA of their points; groups
    with fewer than 3 points or degenerate fits are dropped (their points get label -1, later labels
    shift down). Returns (labels, equations (k, 4), number dropped).
    """
    k = len(params)
    if k == 0:  # a file with no (plane) groups: no point is in a group
        return np.full(len(points), -1, dtype=np.int64), np.zeros((0, 4)), 0
    counts = np.bincount(labels[labels >= 0], minlength=k)
    abc = params[:, :3]
    norm = np.linalg.norm(abc, axis=1)
    stored = norm > 1e-12
    normal = np.where(stored[:, None], abc / np.where(stored, norm, 1.0)[:, None], 0.0)
    offset = np.where(stored, -params[:, 3] / np.where(stored, norm, 1.0), 0.0)
    valid = labels >= 0
    fit_groups = np.flatnonzero(~stored & (counts >= 3))
    if len(fit_groups):
        sums = np.zeros((k, 3))
        np.add.at(sums, labels[valid], points[valid])
        centre = sums / np.maximum(counts, 1)[:, None]
        rel = points[valid] - centre[labels[valid]]
        cov = np.zeros((k, 3, 3))
        np.add.at(cov, labels[valid], np.einsum("ni,nj->nij", rel, rel))
        _, vectors = np.linalg.eigh(cov[fit_groups])
        normal[fit_groups] = vectors[:, :, 0]
        offset[fit_groups] = np.einsum("ij,ij->i", normal[fit_groups], centre[fit_groups])
    usable = stored | np.isin(np.arange(k), fit_groups)
    usable &= counts > 0
    agree = np.zeros(k)
    np.add.at(agree, labels[valid], np.einsum("ij,ij->i", normals[valid], normal[labels[valid]]))
    flip = np.where(agree < 0, -1.0, 1.0)
    equations = np.column_stack([normal * flip[:, None], offset * flip])
    remap = np.full(k, -1, dtype=np.int64)
    remap[usable] = np.arange(int(usable.sum()))
    new_labels = np.where(valid, remap[np.maximum(labels, 0)], -1)
    return new_labels, equations[usable], int(k - usable.sum())
