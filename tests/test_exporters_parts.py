"""Reading convex parts made elsewhere, and the ``polysim export`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from exporters import read_parts
from polysim.cli import main
from polysim.errors import PolysimError
from polysim.evaluation.shapes import get_solid


def test_vhacd_obj_objects_become_parts(data_dir):
    parts = read_parts(data_dir / "link2_vhacd.obj")
    assert [p.metadata["name"] for p in parts] == ["convex_0", "convex_1", "convex_2"]
    for part in parts:
        assert part.is_watertight and part.volume > 0
        hull = part.convex_hull
        assert part.volume == pytest.approx(hull.volume, rel=1e-6)  # V-HACD hulls are convex


def test_tray_obj_gives_five_closed_boxes(data_dir):
    parts = read_parts(data_dir / "tray_textured.obj")
    names = [p.metadata["name"] for p in parts]
    assert len(parts) == 5 and any(n.startswith("base") for n in names)
    for part in parts:  # uv/normal seams are merged: 8 corners, closed, outward
        assert len(part.vertices) == 8 and part.is_watertight and part.volume > 0


def test_obj_groups_negative_indices_and_quads(tmp_path):
    text = ["v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "v 0 0 1", "v 1 0 1", "v 1 1 1", "v 0 1 1"]
    quads = ["f 1 4 3 2", "f 5 6 7 8", "f 1 2 6 5", "f 2 3 7 6", "f 3 4 8 7", "f 4 1 5 8"]
    text += ["g first"] + quads
    text += [f"v {x + 3} {y} {z}" for x, y, z in trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]]).vertices]
    box = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    text += ["g second"] + [f"f {a - 8} {b - 8} {c - 8}" for a, b, c in box.faces]  # relative indices
    (tmp_path / "two.obj").write_text("\n".join(text) + "\n")
    parts = read_parts(tmp_path / "two.obj")
    assert [p.metadata["name"] for p in parts] == ["first", "second"]
    assert all(p.volume == pytest.approx(1.0) for p in parts)
    assert parts[1].bounds[0, 0] == pytest.approx(3.0)


def test_folder_glb_and_single_mesh(tmp_path):
    solid = get_solid("table")
    folder = tmp_path / "parts"
    folder.mkdir()
    for i, part in enumerate(solid.parts):
        part.mesh().export(folder / f"p{i}.stl")
    parts = read_parts(folder)
    assert len(parts) == solid.part_count
    np.testing.assert_allclose([p.volume for p in parts], [p.volume for p in solid.parts], rtol=1e-5)  # float32

    scene = trimesh.Scene([p.mesh() for p in solid.parts])  # a plain glTF without physics extensions
    scene.export(tmp_path / "plain.glb")
    glb = read_parts(tmp_path / "plain.glb")
    np.testing.assert_allclose(sorted(p.volume for p in glb), sorted(p.volume for p in solid.parts), rtol=1e-5)


def test_polytopes_json_from_faces_or_planes(tmp_path):
    solid = get_solid("house")
    items = []
    for part in solid.parts:
        mesh = part.mesh()
        items.append({"planes": part.planes.tolist(), "vertices": mesh.vertices.tolist(),
                      "faces": mesh.faces.tolist(), "score": 1.0})
    (tmp_path / "a.polytopes.json").write_text(json.dumps({"schema": 1, "units": "m", "polytopes": items}))
    planes_only = [{"planes": it["planes"], "score": 1.0} for it in items]
    (tmp_path / "b.polytopes.json").write_text(json.dumps({"schema": 1, "polytopes": planes_only}))
    for name in ("a", "b"):
        parts = read_parts(tmp_path / f"{name}.polytopes.json")
        np.testing.assert_allclose([p.volume for p in parts], [p.volume for p in solid.parts], rtol=1e-9)


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ("{}", "schema 1"),
    ('{"schema": 1, "polytopes": [{"score": 1}]}', "neither vertices"),
    ("not json", "not a readable JSON"),
])
def test_bad_polytopes_files_are_clear_errors(tmp_path, content, message):
    path = tmp_path / "x.polytopes.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(PolysimError, match=message):
        read_parts(path)


def test_other_bad_inputs(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolysimError, match="no mesh files"):
        read_parts(tmp_path / "empty")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(PolysimError, match="unsupported"):
        read_parts(tmp_path / "x.xyz")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nf 1 2 3\n")
    with pytest.raises(PolysimError, match="out of range"):
        read_parts(tmp_path / "bad.obj")


def test_export_command(data_dir, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["export", str(data_dir / "link2_vhacd.obj"), "-o", str(out), "--name", "link2", "--mass", "1.2"]
    assert main(args) == 0
    assert "3 parts" in capsys.readouterr().out
    for name in ("link2.xml", "link2.scene.xml", "link2.urdf", "link2.glb"):
        assert (out / name).is_file()
    assert main(args) == 2  # refuses to replace
    assert "output exists" in capsys.readouterr().err
    assert main([*args, "--overwrite", "--formats", "urdf"]) == 0
    assert main([*args, "--overwrite", "--formats", "sdf"]) == 2
    assert "unknown export format" in capsys.readouterr().err
