"""Curved clouds: the cloud's own solid (open sheets excluded) decomposed within the tolerance where
the fitted planes' parts miss it (polysim.stages.cloud_solid and the pipeline's "curved" stage)."""

import numpy as np
import trimesh

from polysim.config import Config
from polysim.evaluation.metrics import volume_iou
from polysim.geometry.cloud import PointCloud
from polysim.geometry.frames import unit_frame
from polysim.pipeline import reconstruct
from polysim.stages.cloud_solid import cloud_solid, escapes, misfit
from polysim.stages.planes import Planes
from polysim.stages.volume import VolumeConfig


def _sampled(mesh: trimesh.Trimesh, n: int, noise: float, seed: int) -> PointCloud:
    """Area-weighted samples of ``mesh`` with their face normals and Gaussian noise (fraction of the diagonal)."""
    rng = np.random.default_rng(seed)
    points, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    diag = float(np.linalg.norm(mesh.extents))
    points = points + rng.normal(0.0, noise * diag, points.shape)
    return PointCloud(np.asarray(points), np.asarray(mesh.face_normals[face]), name=mesh.metadata.get("name", "cloud"))


def _no_planes(cloud: PointCloud) -> Planes:
    return Planes(np.zeros((0, 4)), np.full(len(cloud), -1, dtype=np.int64))


def _box_faces(lo: int, hi: int, skip: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
    """Cells and outward normals of the faces of the cube [lo, hi]^3 of grid cells, but ``skip``ped ones."""
    cells, normals = [], []
    r = np.arange(lo, hi + 1)
    u, v = [g.ravel() for g in np.meshgrid(r, r, indexing="ij")]
    for axis in range(3):
        for sign, at in ((-1, lo), (1, hi)):
            if (axis, sign) in skip:
                continue
            c = np.zeros((len(u), 3), dtype=np.int64)
            c[:, axis], c[:, (axis + 1) % 3], c[:, (axis + 2) % 3] = at, u, v
            cells.append(c)
            normals.append(np.tile(sign * np.eye(3)[axis], (len(u), 1)))
    return np.vstack(cells), np.vstack(normals)


def test_escapes_counts_rays_leaving_without_a_facing_sample():
    shape = (13, 13, 13)
    closed = escapes(*_box_faces(2, 10), shape)
    assert closed[6, 6, 6] == 0 and closed[0, 6, 6] > 0
    assert escapes(*_box_faces(2, 10, skip=((1, 1),)), shape)[6, 6, 6] == 1  # open along +y
    r = np.arange(13)
    u, v = [g.ravel() for g in np.meshgrid(r, r, indexing="ij")]
    sheet = np.column_stack([u, v, np.full(len(u), 8)])
    below = escapes(sheet, np.tile([0.0, 0.0, 1.0], (len(u), 1)), shape)[6, 6, 4]
    assert below == 5  # behind an open sheet only the ray through it is stopped


def test_open_sheet_bounds_no_volume():
    """A box on a large ground sheet (a terrain around a building): the sheet's back is not inside."""
    box = trimesh.creation.box([0.3, 0.3, 0.3])
    box.apply_translation([0, 0, 0.15])
    ground = trimesh.Trimesh([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    a = _sampled(box, 6000, 0.0, 1)
    b = _sampled(ground, 24000, 0.0, 2)
    cloud = PointCloud(np.vstack([a.points, b.points]), np.vstack([a.normals, b.normals]))
    cloud, _, scale = unit_frame(cloud)
    solid = cloud_solid(cloud, _no_planes(cloud), VolumeConfig(), cloud.diagonal)
    volume = solid.volume * scale**3
    assert 0.7 * 0.027 < volume < 1.4 * 0.027  # the box's 0.3^3, not a slab under the 2 x 2 sheet


def test_misfit_is_zero_for_the_solid_itself_and_one_for_nothing_inside():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    cloud, _, _ = unit_frame(_sampled(sphere, 8000, 0.0, 3))
    solid = cloud_solid(cloud, _no_planes(cloud), VolumeConfig(), cloud.diagonal)
    tol = 0.02 * cloud.diagonal
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.15)  # about half the unit-frame radius 0.29
    assert misfit([inner], solid, tol) > 0.5
    hull = trimesh.convex.convex_hull(cloud.points[::10])
    assert misfit([hull], solid, tol) < 0.01


def test_sampled_cylinder_is_fitted_within_the_tolerance():
    """A cylinder (curved side, two flat caps) with 0.3% noise: the planes find only the caps; the
    cloud's solid decomposed within the default tolerance gives a handful of parts at IoU >= 0.9."""
    cylinder = trimesh.creation.cylinder(radius=0.35, height=1.0, sections=96)
    cloud = _sampled(cylinder, 12000, 0.003, 4)
    rec = reconstruct(cloud, Config(), seed=0)
    assert rec.info["curved"]["used"]
    iou = volume_iou(rec.meshes(), cylinder)
    assert iou >= 0.9, iou
    assert 1 <= len(rec.polytopes) <= 12
    assert rec.fidelity.input_to_parts.p95 <= Config().mesh.tolerance


def test_flat_box_keeps_the_planes_parts():
    box = trimesh.creation.box([1.0, 0.6, 0.4])
    rec = reconstruct(_sampled(box, 10000, 0.003, 5), Config(), seed=0)
    assert not rec.info["curved"]["used"]
    assert len(rec.polytopes) == 1
    assert volume_iou(rec.meshes(), box) >= 0.97
