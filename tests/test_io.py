"""Readers on the real files in ../shared/data, on files written here, and on every bad input."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from polysim.errors import PolysimError
from polysim.io import load, save_ply
from polysim.io.mesh import orient_components, read_off
from polysim.evaluation.shapes import get_solid, sample_surface


# ----------------------------------------------------------------------------- helpers
def outward_vs_mesh(points: np.ndarray, normals: np.ndarray, mesh: trimesh.Trimesh) -> float:
    """Fraction of normals agreeing with the outward face normal of the closest mesh triangle."""
    _, distance, triangle = trimesh.proximity.closest_point(mesh, points)
    assert np.max(distance) <= 1e-3 * np.linalg.norm(mesh.extents)  # the points are on this surface
    return float(np.mean(np.einsum("ij,ij->i", normals, mesh.face_normals[triangle]) > 0))


def outward_on_bbox_faces(points: np.ndarray, normals: np.ndarray) -> tuple[float, int]:
    """(fraction outward, count) over points on the bounding box's faces, whose outward normal is known.

    Only points whose normal is within 25° of the face's axis count (edges and corners are left out).
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    tol = 1e-3 * np.linalg.norm(hi - lo)
    hits, agree = 0, 0
    for axis in range(3):
        for side, bound in ((-1.0, lo[axis]), (1.0, hi[axis])):
            on = (np.abs(points[:, axis] - bound) < tol) & (np.abs(normals[:, axis]) > np.cos(np.radians(25)))
            hits += int(on.sum())
            agree += int(np.sum(side * normals[on, axis] > 0))
    return agree / hits, hits


def box_mesh(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = trimesh.creation.box(extents=hi - lo)
    mesh.apply_translation((lo + hi) / 2)
    return mesh


def unit_rows(normals: np.ndarray) -> bool:
    return bool(np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9))


@pytest.fixture(scope="module")
def bracket_cloud():
    return sample_surface(get_solid("l_bracket"), 2000, random_state=0)


# ----------------------------------------------------------------------------- real files
def test_vg_bracket_points_groups_and_outward_normals(data_dir):
    cloud = load(data_dir / "test_points.vg")
    assert (len(cloud), cloud.name) == (19469, "test_points")
    assert cloud.plane_equations.shape == (21, 4) and cloud.plane_labels.max() == 20
    assert np.sum(cloud.plane_labels >= 0) == 19469 - 860  # 860 points are in no group
    # abspy stores unoriented normals: load keeps their lines and re-orients them outward.
    assert cloud.meta["normals"] == "file-reoriented"
    reference = load(data_dir / "test_mesh.ply")  # the bracket's reference surface
    mesh = trimesh.Trimesh(reference.meta["mesh_vertices"], reference.meta["mesh_faces"])
    assert mesh.is_watertight and mesh.volume > 0
    assert outward_vs_mesh(cloud.points, cloud.normals, mesh) >= 0.99
    _check_plane_equations(cloud)


def test_bvg_house_points_groups_and_stored_planes(data_dir):
    cloud = load(data_dir / "toy_data.bvg")
    assert (len(cloud), cloud.name) == (7007, "toy_data")
    assert cloud.plane_equations.shape == (14, 4)
    _check_plane_equations(cloud)
    # The stored a b c d survive as n·x = d up to normalisation and sign.
    a, b, c, d = 1.2963696e-04, 1.8168367e-04, 1.0, 4.4784900e-02  # first group of the file
    row = cloud.plane_equations[0]
    scale = np.linalg.norm([a, b, c])
    assert abs(abs(row[:3] @ np.array([a, b, c]) / scale) - 1.0) < 1e-6
    assert abs(abs(row[3]) - d / scale) < 1e-6


def _check_plane_equations(cloud):
    """Each group's points lie on its plane, and the plane normal agrees with the points' normals."""
    eq = cloud.plane_equations
    np.testing.assert_allclose(np.linalg.norm(eq[:, :3], axis=1), 1.0)
    labelled = cloud.plane_labels >= 0
    lab = cloud.plane_labels[labelled]
    residual = np.abs(np.einsum("ij,ij->i", cloud.points[labelled], eq[lab, :3]) - eq[lab, 3])
    median = np.array([np.median(residual[lab == g]) for g in range(len(eq))])
    assert np.all(median < 0.01 * cloud.diagonal)
    dots = np.einsum("ij,ij->i", cloud.normals[labelled], eq[lab, :3])
    assert all(np.mean(dots[lab == g] > 0) > 0.5 for g in range(len(eq)))


def test_two_intersecting_boxes_estimated_normals_point_out_of_the_boxes(data_dir):
    cloud = load(data_dir / "two_intersecting_boxes.ply")
    assert len(cloud) == 10000 and cloud.meta["normals"] == "estimated" and unit_rows(cloud.normals)
    # The boxes, read off the file's face coordinates (see SOURCES.md for the bbox).
    a = box_mesh([-30, -40, 0], [20, 10, 40])
    b = box_mesh([0, -30, 20], [50, 20, 60])
    union = a.union(b, engine="manifold")
    assert outward_vs_mesh(cloud.points, cloud.normals, union) >= 0.99


def test_pc93_xyz_h_section_outward_on_its_box_faces(data_dir):
    cloud = load(data_dir / "PC93.xyz")
    assert len(cloud) == 19748 and cloud.meta["normals"] == "estimated"
    fraction, count = outward_on_bbox_faces(cloud.points, cloud.normals)
    assert count > 3000 and fraction >= 0.99


def test_cube_pwn_unoriented_normals_are_reoriented_keeping_their_lines(data_dir):
    """Measured: outwardness on the bounding-box faces (exact), and local consistency elsewhere.

    The stepped plates and the cylindrical hole have no reference mesh here, so away from the box
    faces we only check that near-parallel neighbours on one sheet agree in sign.
    """
    raw = np.loadtxt(data_dir / "cube.pwn")
    cloud = load(data_dir / "cube.pwn")
    assert len(cloud) == 50000 and cloud.meta["normals"] == "file-reoriented"
    lines = raw[:, 3:] / np.linalg.norm(raw[:, 3:], axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", cloud.normals, lines)), 1.0, atol=1e-9)
    fraction, count = outward_on_bbox_faces(cloud.points, cloud.normals)
    assert count > 10000 and fraction >= 0.99
    from scipy.spatial import cKDTree

    _, nbr = cKDTree(cloud.points).query(cloud.points, k=7)
    n = cloud.normals
    dots = np.einsum("ij,ikj->ik", n, n[nbr[:, 1:]])
    offsets = cloud.points[nbr[:, 1:]] - cloud.points[:, None, :]
    same_sheet = (np.abs(dots) > 0.95) & (np.abs(np.einsum("ij,ikj->ik", n, offsets)) < 0.3 * np.linalg.norm(offsets, axis=2))
    assert np.mean(dots[same_sheet] < 0) < 0.01


def test_cubes_off_with_non_manifold_edge_loads(data_dir):
    cloud = load(data_dir / "cubes.off", n_samples=5000)
    assert len(cloud) == 5000 and cloud.name == "cubes"
    mesh = read_off(data_dir / "cubes.off")
    assert mesh.faces.shape == (24, 3)
    closed = trimesh.Trimesh(mesh.vertices, orient_components(mesh.vertices, mesh.faces), process=False)
    assert outward_vs_mesh(cloud.points, cloud.normals, closed) == 1.0
    # two unit cubes: [0,1]^3 and [1,2]x[1,2]x[0,1]; every normal points away from its cube's centre
    centre = np.where((cloud.points[:, :2] > 1.0 + 1e-9).any(axis=1)[:, None], [1.5, 1.5, 0.5], [0.5, 0.5, 0.5])
    assert np.mean(np.einsum("ij,ij->i", cloud.normals, cloud.points - centre) > 0) == 1.0


@pytest.mark.parametrize(
    "name, parts",
    [("tray_textured.obj", 5), ("link2_vhacd.obj", 3), ("link0.stl", 1), ("test_mesh.ply", 2)],
)
def test_mesh_files_are_sampled_on_their_surface_with_outward_normals(data_dir, name, parts):
    cloud = load(data_dir / name, n_samples=4000, random_state=3)
    assert len(cloud) == 4000 and cloud.meta["source"] == "mesh" and unit_rows(cloud.normals)
    mesh = trimesh.Trimesh(cloud.meta["mesh_vertices"], cloud.meta["mesh_faces"])
    assert len(mesh.split(only_watertight=False)) == parts
    for body in mesh.split(only_watertight=False):  # every body's winding encloses positive volume
        assert body.volume > 0
    face = cloud.meta["mesh_face_index"]
    np.testing.assert_allclose(cloud.normals, mesh.face_normals[face], atol=1e-9)
    on_plane = np.einsum("ij,ij->i", cloud.points - mesh.triangles[face, 0], mesh.face_normals[face])
    assert np.max(np.abs(on_plane)) < 1e-9 * np.linalg.norm(mesh.extents)
    # where the closest triangle is unambiguous (hulls touching face to face share locations), the
    # outward test against the whole mesh agrees too
    assert outward_vs_mesh(cloud.points, cloud.normals, mesh) >= 0.95


def test_buried_faces_of_multi_body_meshes_are_not_sampled(data_dir, tmp_path):
    # abspy's bracket mesh is two overlapping closed bodies; its scan (test_points.vg) never sees the
    # faces buried inside the other body, and neither do our samples.
    sampled = load(data_dir / "test_mesh.ply", n_samples=20000)
    scan = load(data_dir / "test_points.vg")
    assert sampled.meta["buried_fraction"] > 0.1 and len(sampled) == 20000
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(scan.points).query(sampled.points)
    assert distance.max() < 0.02 * scan.diagonal
    # two boxes concatenated (not unioned): no sample lies inside the other box
    a, b = box_mesh([0, 0, 0], [2, 1, 1]), box_mesh([1, 0.5, 0.5], [3, 2, 2])
    trimesh.util.concatenate([a, b]).export(tmp_path / "overlap.obj")
    cloud = load(tmp_path / "overlap.obj", n_samples=5000)
    assert len(cloud) == 5000
    inside = a.contains(cloud.points - 1e-6 * cloud.normals) & b.contains(cloud.points - 1e-6 * cloud.normals)
    assert not inside.any()
    union = a.union(b, engine="manifold")
    assert outward_vs_mesh(cloud.points, cloud.normals, union) == 1.0


def test_mesh_sampling_is_seeded_and_even(data_dir, tmp_path):
    first = load(data_dir / "link0.stl", n_samples=3000, random_state=7)
    again = load(data_dir / "link0.stl", n_samples=3000, random_state=7)
    other = load(data_dir / "link0.stl", n_samples=3000, random_state=8)
    assert first.points.tobytes() == again.points.tobytes()
    assert not np.array_equal(first.points, other.points)
    # evenly by area: two halves of a box get the same number of points (±1 per face)
    box_mesh([0, 0, 0], [2, 1, 1]).export(tmp_path / "box.stl")
    cloud = load(tmp_path / "box.stl", n_samples=6000)
    assert abs(np.sum(cloud.points[:, 0] < 1.0) - 3000) <= 12


# ----------------------------------------------------------------------------- written files
@pytest.mark.parametrize("binary, big_endian", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("with_normals", [False, True])
def test_ply_round_trip(tmp_path, bracket_cloud, binary, big_endian, with_normals):
    path = tmp_path / "cloud.ply"
    save_ply(path, bracket_cloud.points, bracket_cloud.normals if with_normals else None, binary=binary, big_endian=big_endian)
    cloud = load(path)
    np.testing.assert_array_equal(cloud.points, bracket_cloud.points)
    assert cloud.meta["normals"] == ("file" if with_normals else "estimated")
    if with_normals:
        np.testing.assert_array_equal(cloud.normals, bracket_cloud.normals)
    else:
        assert np.mean(np.einsum("ij,ij->i", cloud.normals, bracket_cloud.normals) > 0) >= 0.99


def test_ply_with_float32_rgb_and_crlf_header(tmp_path, bracket_cloud):
    n = len(bracket_cloud)
    rows = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")])
    for i, axis in enumerate("xyz"):
        rows[axis] = bracket_cloud.points[:, i]
        rows["n" + axis] = bracket_cloud.normals[:, i]
    header = "ply\r\nformat binary_little_endian 1.0\r\ncomment rgb\r\n" + f"element vertex {n}\r\n"
    header += "".join(f"property {t} {a}\r\n" for t, a in [("float", "x"), ("float", "y"), ("float", "z"), ("uchar", "red"), ("uchar", "green"), ("uchar", "blue"), ("float", "nx"), ("float", "ny"), ("float", "nz")])
    path = tmp_path / "RGB.PLY"  # upper-case extension
    path.write_bytes((header + "end_header\r\n").encode() + rows.tobytes())
    cloud = load(path)
    np.testing.assert_allclose(cloud.points, bracket_cloud.points, atol=1e-6)
    assert cloud.name == "RGB" and cloud.meta["extra_properties"] == ["red", "green", "blue", "nx", "ny", "nz"]
    assert cloud.meta["normals"] == "file"


def test_ply_meshes_triangles_and_ascii_quads(tmp_path):
    box = box_mesh([0, 0, 0], [1, 2, 3])
    save_ply(tmp_path / "box.ply", box.vertices, faces=box.faces)
    cloud = load(tmp_path / "box.ply", n_samples=3000)
    assert len(cloud) == 3000 and cloud.meta["source"] == "mesh"
    assert outward_vs_mesh(cloud.points, cloud.normals, box) == 1.0
    quads = "\n".join(["ply", "format ascii 1.0", "element vertex 8", "property float x", "property float y", "property float z",
                       "element face 6", "property list uchar int vertex_indices", "end_header"])  # fmt: skip
    corners = "\n".join(f"{x} {y} {z}" for x, y, z in _CUBE_CORNERS)
    faces = "\n".join("4 " + " ".join(map(str, f)) for f in _CUBE_QUADS)
    (tmp_path / "quads.ply").write_text(f"{quads}\n{corners}\n{faces}\n")
    cube = load(tmp_path / "quads.ply", n_samples=3000)
    assert outward_vs_mesh(cube.points, cube.normals, box_mesh([0, 0, 0], [1, 1, 1])) == 1.0


_CUBE_CORNERS = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
_CUBE_QUADS = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 4, 7, 3)]  # outward


@pytest.mark.parametrize("suffix, sep, header", [(".xyz", " ", ""), (".txt", "\t", "# comment\n"), (".csv", ",", "x,y,z,nx,ny,nz\n"), (".pwn", " ", "")])
@pytest.mark.parametrize("columns", [3, 6])
def test_text_point_lists(tmp_path, bracket_cloud, suffix, sep, header, columns):
    table = np.hstack([bracket_cloud.points, bracket_cloud.normals])[:, :columns]
    path = tmp_path / f"cloud{suffix}"
    body = "\n".join(sep.join(f"{v:.17g}" for v in row) for row in table)
    path.write_text(header + body + "\n# trailing comment\n")
    cloud = load(path)
    np.testing.assert_array_equal(cloud.points, bracket_cloud.points)
    assert cloud.meta["normals"] == ("file" if columns == 6 else "estimated")
    assert np.mean(np.einsum("ij,ij->i", cloud.normals, bracket_cloud.normals) > 0) >= 0.99


def test_six_columns_of_colour_are_not_normals(tmp_path, bracket_cloud):
    rgb = np.random.default_rng(0).integers(0, 256, size=(len(bracket_cloud), 3))
    path = tmp_path / "colour.xyz"
    np.savetxt(path, np.hstack([bracket_cloud.points, rgb]), fmt="%.17g")
    cloud = load(path)
    assert cloud.meta["normals"] == "estimated" and "colour" in cloud.meta["ignored_columns"]


def test_npy_and_npz(tmp_path, bracket_cloud):
    p, n = bracket_cloud.points, bracket_cloud.normals
    np.save(tmp_path / "a.npy", p)
    np.save(tmp_path / "b.npy", np.hstack([p, n]))
    np.savez(tmp_path / "c.npz", points=p, normals=n)
    np.savez_compressed(tmp_path / "d.npz", cloud=p.astype(np.float32))
    for name, has_normals in [("a.npy", False), ("b.npy", True), ("c.npz", True), ("d.npz", False)]:
        cloud = load(tmp_path / name)
        np.testing.assert_allclose(cloud.points, p, atol=1e-6)
        assert cloud.meta["normals"] == ("file" if has_normals else "estimated"), name


def test_off_with_quads_and_comments(tmp_path):
    text = "OFF\n# a unit cube made of quads\n8 6 0\n" + "\n".join(f"{x} {y} {z}" for x, y, z in _CUBE_CORNERS)
    text += "\n" + "\n".join("4 " + " ".join(map(str, f)) + " 255 0 0" for f in _CUBE_QUADS) + "\n"
    (tmp_path / "cube.off").write_text(text)
    cloud = load(tmp_path / "cube.off", n_samples=2400)
    assert outward_vs_mesh(cloud.points, cloud.normals, box_mesh([0, 0, 0], [1, 1, 1])) == 1.0
    counts = np.bincount(np.argmax(np.abs(cloud.normals), axis=1), minlength=3)
    assert np.all(np.abs(counts - 800) <= 6)  # 400 per face: evenly by area


def test_inward_wound_obj_with_negative_indices_is_turned_outward(tmp_path):
    lines = ["o cube", *(f"v {x} {y} {z}" for x, y, z in _CUBE_CORNERS)]
    lines += ["f " + " ".join(f"{i - 8}/1" for i in reversed(face)) for face in _CUBE_QUADS]  # inward, relative
    (tmp_path / "inward.obj").write_text("\n".join(lines) + "\n")
    cloud = load(tmp_path / "inward.obj", n_samples=1000)
    assert outward_vs_mesh(cloud.points, cloud.normals, box_mesh([0, 0, 0], [1, 1, 1])) == 1.0


@pytest.mark.parametrize("name", ["box.stl", "box_ascii.stl", "box.glb", "box.obj"])
def test_stl_glb_obj_written_by_trimesh(tmp_path, name):
    box = box_mesh([1, 2, 3], [2, 4, 4])
    if name == "box_ascii.stl":
        (tmp_path / name).write_text(trimesh.exchange.stl.export_stl_ascii(box))
    elif name == "box.glb":
        (tmp_path / name).write_bytes(trimesh.Scene(box).export(file_type="glb"))
    else:
        box.export(tmp_path / name)
    cloud = load(tmp_path / name, n_samples=2000)
    assert len(cloud) == 2000 and outward_vs_mesh(cloud.points, cloud.normals, box) == 1.0


def test_normals_modes(tmp_path, bracket_cloud):
    path = tmp_path / "flipped.ply"
    save_ply(path, bracket_cloud.points, -bracket_cloud.normals)  # consistently inward
    assert load(path, normals="keep").meta["normals"] == "file"
    np.testing.assert_array_equal(load(path, normals="keep").normals, -bracket_cloud.normals)
    for mode in ("auto", "orient"):
        cloud = load(path, normals=mode)
        assert cloud.meta["normals"] == "file-reoriented"
        assert np.mean(np.einsum("ij,ij->i", cloud.normals, bracket_cloud.normals) > 0) >= 0.99
    assert load(path, normals="estimate").meta["normals"] == "estimated"
    with pytest.raises(PolysimError, match="unknown normals mode"):
        load(path, normals="guess")


# ----------------------------------------------------------------------------- bad input
def _expect_error(path: Path, pattern: str, **kwargs) -> str:
    with pytest.raises(PolysimError, match=pattern) as info:
        load(path, **kwargs)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    return message


def test_missing_directory_unknown_and_empty(tmp_path):
    _expect_error(tmp_path / "nope.ply", "no such file")
    (tmp_path / "folder.ply").mkdir()
    _expect_error(tmp_path / "folder.ply", "directory")
    (tmp_path / "cloud.abc").write_text("1 2 3\n")
    _expect_error(tmp_path / "cloud.abc", "unknown file extension")
    for suffix in (".ply", ".xyz", ".npy", ".vg", ".bvg", ".off", ".stl", ".obj", ".glb"):
        (tmp_path / f"empty{suffix}").write_bytes(b"")
        _expect_error(tmp_path / f"empty{suffix}", "empty")


def test_zero_points(tmp_path):
    save_ply(tmp_path / "none.ply", np.zeros((0, 3)))
    _expect_error(tmp_path / "none.ply", "no points")
    (tmp_path / "comments.xyz").write_text("# only a comment\n\n")
    _expect_error(tmp_path / "comments.xyz", "no points")
    np.save(tmp_path / "none.npy", np.zeros((0, 3)))
    _expect_error(tmp_path / "none.npy", "no points")
    (tmp_path / "none.obj").write_text("# nothing\n")
    _expect_error(tmp_path / "none.obj", "no faces")


def test_nan_and_inf_rows_are_counted(tmp_path, bracket_cloud):
    table = bracket_cloud.points.copy()
    table[[3, 10], 1] = np.nan
    table[20, 2] = np.inf
    np.savetxt(tmp_path / "bad.xyz", table)
    _expect_error(tmp_path / "bad.xyz", "3 of 2000 rows have NaN or infinite")
    save_ply(tmp_path / "bad.ply", table)
    _expect_error(tmp_path / "bad.ply", "3 of 2000 rows")
    normals = bracket_cloud.normals.copy()
    normals[5] = np.nan
    np.save(tmp_path / "badn.npy", np.hstack([bracket_cloud.points, normals]))
    _expect_error(tmp_path / "badn.npy", "1 of 2000 rows")


def test_fewer_than_four_points_and_coincident_points(tmp_path):
    (tmp_path / "three.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    _expect_error(tmp_path / "three.xyz", "only 3 points")
    np.save(tmp_path / "same.npy", np.ones((10, 3)))
    _expect_error(tmp_path / "same.npy", "coincide")


def test_truncated_binary_ply(tmp_path, bracket_cloud):
    save_ply(tmp_path / "full.ply", bracket_cloud.points, bracket_cloud.normals)
    data = (tmp_path / "full.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 100])
    _expect_error(tmp_path / "cut.ply", "truncated")
    box = box_mesh([0, 0, 0], [1, 1, 1])
    save_ply(tmp_path / "mesh.ply", box.vertices, faces=box.faces)
    data = (tmp_path / "mesh.ply").read_bytes()
    (tmp_path / "cutmesh.ply").write_bytes(data[:-20])
    _expect_error(tmp_path / "cutmesh.ply", "truncated")
    save_ply(tmp_path / "ascii.ply", bracket_cloud.points, binary=False)
    lines = (tmp_path / "ascii.ply").read_text().splitlines()
    (tmp_path / "cutascii.ply").write_text("\n".join(lines[:-50]) + "\n")
    _expect_error(tmp_path / "cutascii.ply", "truncated")


@pytest.mark.parametrize(
    "header, pattern",
    [
        ("ply\nformat ascii 1.0\nelement vertex abc\nproperty float x\nend_header\n", "not an integer"),
        ("ply\nformat ascii 1.0\nelement vertex -4\nproperty float x\nend_header\n", "negative"),
        ("ply\nformat ascii 1.0\nelement vertex 4\nproperty quad x\nend_header\n", "bad property"),
        ("ply\nformat wobbly 1.0\nelement vertex 4\nend_header\n", "unknown format"),
        ("ply\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n", "no format"),
        ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n", "end_header"),
        ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nend_header\n", "no 'z'"),
        ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
        ("PLY?\n", "magic"),
        ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1\n0 0 1\n", "row 2 has 2 values"),
        ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 x\n0 0 1\n", "'x' is not a number"),
    ],
)
def test_malformed_ply_headers(tmp_path, header, pattern):
    (tmp_path / "bad.ply").write_text(header)
    _expect_error(tmp_path / "bad.ply", pattern)


def test_lying_counts_fail_fast_without_allocating(tmp_path, bracket_cloud):
    """Each file declares ~10^8 to 10^9 items but holds a few bytes: a quick, clear error."""
    huge = 400_000_000
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {huge}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    (tmp_path / "lie.ply").write_bytes(header.encode() + bytes(240))
    (tmp_path / "lie_ascii.ply").write_text(header.replace("binary_little_endian", "ascii") + "0 0 0\n" * 10)
    face_header = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    face_header += f"element face {huge}\nproperty list uchar int vertex_indices\nend_header\n"
    (tmp_path / "lie_faces.ply").write_bytes(face_header.encode() + bytes(36) + b"\x03" + bytes(12))
    (tmp_path / "lie.vg").write_text(f"num_points: {huge}\n0 0 0 1 1 1\nnum_colors: 0\nnum_normals: 0\nnum_groups: 0\n")
    (tmp_path / "lie.bvg").write_bytes(struct.pack("<i", huge) + bytes(64))
    group = struct.pack("<ii", 0, 4) + bytes(16) + struct.pack("<i", 0) + bytes(12) + struct.pack("<i", huge)
    (tmp_path / "lie_group.bvg").write_bytes(struct.pack("<i", 4) + bytes(48) + struct.pack("<iii", 0, 0, 1) + group)
    (tmp_path / "lie.off").write_text(f"OFF\n{huge} 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (tmp_path / "lie.stl").write_bytes(bytes(80) + struct.pack("<I", huge) + bytes(100))
    with open(tmp_path / "lie.npy", "wb") as handle:
        np.lib.format.write_array_header_1_0(handle, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)})
        handle.write(bytes(480))
    names = ["lie.ply", "lie_ascii.ply", "lie_faces.ply", "lie.vg", "lie.bvg", "lie_group.bvg", "lie.off", "lie.stl", "lie.npy"]
    for name in names:
        start = time.perf_counter()
        _expect_error(tmp_path / name, "truncated|lying|declares|malformed|cannot read")
        assert time.perf_counter() - start < 2.0, name


def test_mesh_with_zero_area(tmp_path):
    (tmp_path / "flat.off").write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 0\n3 0 1 2\n3 1 2 3\n")
    _expect_error(tmp_path / "flat.off", "zero surface area")
    (tmp_path / "range.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    _expect_error(tmp_path / "range.off", "out of range")


def test_bad_npy_npz_and_vg_bvg(tmp_path, bracket_cloud):
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _expect_error(tmp_path / "objects.npy", "no pickles")
    np.save(tmp_path / "flat.npy", np.zeros(12))
    _expect_error(tmp_path / "flat.npy", r"\(n, 3 or 6\)")
    (tmp_path / "zip.npz").write_bytes(b"PK not really a zip")
    _expect_error(tmp_path / "zip.npz", "not a valid .npz")
    (tmp_path / "order.vg").write_text("num_points: 4\n0 0 0 1 0 0 0 1 0 0 0 1\nnum_groups: 0\n")
    _expect_error(tmp_path / "order.vg", "expected 'num_colors:'")
    (tmp_path / "count.vg").write_text("num_points: 4\n0 0 0 1 0 0 0 1 0\nnum_colors: 0\nnum_normals: 0\nnum_groups: 0\n")
    _expect_error(tmp_path / "count.vg", "declares 4 rows")
    (tmp_path / "index.bvg").write_bytes(
        struct.pack("<i", 4) + np.eye(4, 3, dtype="<f4").tobytes() + struct.pack("<iii", 0, 0, 1)
        + struct.pack("<ii", 0, 4) + bytes(16) + struct.pack("<i", 0) + bytes(12) + struct.pack("<ii", 1, 99) + struct.pack("<i", 0)
    )  # fmt: skip
    _expect_error(tmp_path / "index.bvg", "out of range")


def test_mutated_files_raise_only_polysim_errors(tmp_path, bracket_cloud):
    """A small seeded fuzz: flipped bytes and truncations of every format never escape otherwise."""
    pts = bracket_cloud.points[:200]
    save_ply(tmp_path / "seed.ply", pts, bracket_cloud.normals[:200])
    save_ply(tmp_path / "seed_ascii.ply", pts, binary=False)
    np.savetxt(tmp_path / "seed.xyz", pts)
    (tmp_path / "seed.off").write_text("OFF\n8 6 0\n" + "\n".join(" ".join(map(str, c)) for c in _CUBE_CORNERS) + "\n" + "\n".join("4 " + " ".join(map(str, f)) for f in _CUBE_QUADS) + "\n")
    (tmp_path / "seed.obj").write_text("\n".join(f"v {x} {y} {z}" for x, y, z in _CUBE_CORNERS) + "\n" + "\n".join("f " + " ".join(str(i + 1) for i in f) for f in _CUBE_QUADS) + "\n")
    idx = " ".join(map(str, range(50)))
    (tmp_path / "seed.vg").write_text(
        f"num_points: 200\n{' '.join(map(str, pts.ravel()))}\nnum_colors: 0\nnum_normals: 0\nnum_groups: 1\n"
        f"group_type: 0\nnum_group_parameters: 4\ngroup_parameters: 0 0 1 0\ngroup_label: a\ngroup_color: 1 0 0\n"
        f"group_num_point: 50\n{idx}\nnum_children: 0\n"
    )
    (tmp_path / "seed.bvg").write_bytes(
        struct.pack("<i", 200) + pts.astype("<f4").tobytes() + struct.pack("<iii", 0, 0, 1)
        + struct.pack("<ii", 0, 4) + np.array([0, 0, 1, 0], "<f4").tobytes() + struct.pack("<i", 1) + b"a"
        + bytes(12) + struct.pack("<i", 50) + np.arange(50, dtype="<i4").tobytes() + struct.pack("<i", 0)
    )  # fmt: skip
    rng = np.random.default_rng(0)
    outcomes = {"ok": 0, "error": 0}
    for seed in sorted(tmp_path.glob("seed*")):
        data = bytearray(seed.read_bytes())
        for trial in range(25):
            mutated = bytearray(data)
            if trial % 3 == 0:
                mutated = mutated[: rng.integers(0, len(mutated))]
            else:
                for pos in rng.integers(0, len(mutated), size=rng.integers(1, 6)):
                    mutated[pos] = int(rng.integers(0, 256)) if trial % 2 else rng.choice(list(b"0123456789-. \n9e"))
            target = tmp_path / f"fuzz{seed.suffix}"
            target.write_bytes(bytes(mutated))
            start = time.perf_counter()
            try:
                load(target, n_samples=200)
                outcomes["ok"] += 1
            except PolysimError:
                outcomes["error"] += 1
            assert time.perf_counter() - start < 5.0
    assert outcomes["error"] > 0 and outcomes["ok"] > 0
