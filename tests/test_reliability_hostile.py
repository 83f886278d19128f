"""A hostile tester's second round (issue 20): terminal escapes, symlinks in the output folder,
all-or-nothing outputs under signals and a full disk, numeric options, unwritable output folders.

The promise under test: a correct result or one line ``polysim: error: <file>: <problem>`` with exit
status 2, nothing written, and no control character from a file or a path echoed raw.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from exporters import ExportOptions, export  # noqa: E402
from polysim.cli import main  # noqa: E402
from polysim.errors import PolysimError, printable  # noqa: E402
from polysim.io import save_ply  # noqa: E402
from polysim.evaluation.shapes import get_solid, sample_surface  # noqa: E402
from test_reliability_interrupt import ENV, TIMEOUT, _interrupt, _polysim  # noqa: E402

ESCAPE = "\x1b]0;PWNED\x07\x1b[2J\x1b[31m"


def _parts():
    return [p.mesh() for p in get_solid("two_boxes").parts]


def _cli(args, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _one_line_error(code: int, err: str) -> str:
    assert code == 2, err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("polysim: error: ") and "Traceback" not in err
    return err


def _no_control(text: str) -> None:
    bad = [c for c in text if (ord(c) < 32 and c != "\n") or 0x7f <= ord(c) < 0xa0]
    assert not bad, repr(text)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> Path:
    cloud = sample_surface(get_solid("two_boxes"), 4000, noise=0.002, random_state=0)
    return save_ply(tmp_path_factory.mktemp("scan") / "boxes.ply", cloud.points, cloud.normals)


# ---------------------------------------------------------------------------------- escapes
def test_printable_escapes_every_control_character():
    text = printable("a" + ESCAPE + "b\nc\r\u202eevil\u2028\x9b")
    _no_control(text)
    assert "\n" not in text and "\u202e" not in text and "\u2028" not in text
    assert text.startswith("a\\x1b]0;PWNED\\x07") and "b\\x0ac" in text
    assert str(PolysimError("x\ny\x1b[2J")) == "x\\x0ay\\x1b[2J"


def test_check_does_not_echo_terminal_escapes_from_geom_names(tmp_path, capsys):
    mjcf = tmp_path / "evil.xml"
    refs = "".join(f"&#{ord(c)};" if ord(c) < 32 else c for c in ESCAPE)  # XML character references
    mjcf.write_text(f'<mujoco><asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset><worldbody><body>'
                    f'<freejoint/><geom name="a{refs}\x7f\x9b\u202e" type="mesh" mesh="m"/></body></worldbody></mujoco>',
                    encoding="utf-8")
    code, out, err = _cli(["check", mjcf, "--quick"], capsys)
    assert code == 0, err
    _no_control(out + err)
    assert "\u202e" not in out and "a\\x1b]0;PWNED\\x07\\x1b[2J" in out and "\\x7f\\x9b\\u202e" in out
    code, out, err = _cli(["check", mjcf, "--quick", "--json"], capsys)
    assert code == 0, err
    _no_control(out + err)
    assert json.loads(out)["parts"][0]["name"] == "a" + ESCAPE + "\x7f\x9b\u202e"


def test_a_newline_in_a_file_name_keeps_the_error_on_one_line(tmp_path, capsys):
    bad = tmp_path / f"two\nlines{ESCAPE}.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 99\nend_header\n1 2 3\n")
    for command in (["reconstruct", bad, "-o", tmp_path / "out", "--quiet"], ["export", bad, "-o", tmp_path / "out"],
                    ["check", bad]):
        code, out, err = _cli(command, capsys)
        _one_line_error(code, err)
        _no_control(err)
        assert "two\\x0alines\\x1b]0;PWNED" in err
    assert not (tmp_path / "out").exists()


def test_export_prints_output_paths_escaped(tmp_path, capsys):
    parts = tmp_path / "in" / "parts.glb"
    export(_parts(), parts.parent, "parts", formats=("gltf",))
    out = tmp_path / f"out\n{ESCAPE}"
    code, stdout, err = _cli(["export", parts, "-o", out], capsys)
    assert code == 0, err
    _no_control(stdout)
    assert (out / "parts.glb").is_file()


def test_mujoco_include_errors_are_not_cut(tmp_path, capsys):
    mjcf = tmp_path / "inc.xml"
    mjcf.write_text('<mujoco>\n<include file="missing.xml"/>\n<worldbody><geom type="box" size="1 1 1"/>'
                    '</worldbody></mujoco>')
    code, _, err = _cli(["check", mjcf], capsys)
    _one_line_error(code, err)
    assert "missing.xml" in err and "include" in err


# ---------------------------------------------------------------------------------- symlinks
def test_a_symlink_inside_the_output_folder_cannot_send_files_outside(tmp_path, capsys):
    parts = tmp_path / "in" / "parts.glb"
    export(_parts(), parts.parent, "parts", formats=("gltf",))
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "assets").symlink_to(Path("..") / "elsewhere")
    for overwrite in ([], ["--overwrite"]):
        code, _, err = _cli(["export", parts, "-o", out, *overwrite], capsys)
        _one_line_error(code, err)
        assert "symlink" in err and "outside the output folder" in err
        assert list(elsewhere.iterdir()) == [] and sorted(p.name for p in out.iterdir()) == ["assets"]
    with pytest.raises(PolysimError, match="symlink"):
        export(_parts(), out, "parts", options=ExportOptions(overwrite=True))
    assert list(elsewhere.iterdir()) == []


def test_a_dangling_symlink_at_an_output_path_is_an_existing_output(tmp_path, capsys):
    parts = tmp_path / "in" / "parts.glb"
    export(_parts(), parts.parent, "parts", formats=("gltf",))
    out = tmp_path / "out"
    out.mkdir()
    (out / "parts.glb").symlink_to(tmp_path / "nowhere.glb")
    code, _, err = _cli(["export", parts, "-o", out, "--formats", "gltf"], capsys)
    _one_line_error(code, err)
    assert "output exists" in err and "--overwrite" in err and "overwrite=True" not in err
    assert (out / "parts.glb").is_symlink() and not (tmp_path / "nowhere.glb").exists()
    with pytest.raises(PolysimError, match="overwrite=True") as caught:  # the API's own words
        export(_parts(), out, "parts", formats=("gltf",))
    assert "--overwrite" not in str(caught.value)
    code, _, err = _cli(["export", parts, "-o", out, "--formats", "gltf", "--overwrite"], capsys)
    assert code == 0, err  # the link itself is replaced, never followed
    assert not (out / "parts.glb").is_symlink() and not (tmp_path / "nowhere.glb").exists()


# ------------------------------------------------------------------------- unwritable output
def test_an_output_path_that_is_a_file_is_refused_before_the_reconstruction(scan, tmp_path, capsys, monkeypatch):
    import polysim.pipeline

    def never(*args, **kwargs):
        raise AssertionError("the reconstruction ran")

    monkeypatch.setattr(polysim.pipeline, "reconstruct", never)
    target = tmp_path / "taken"
    target.write_text("mine")
    for command in (["reconstruct", scan, "-o", target], ["reconstruct", scan, "-o", target / "sub"]):
        code, _, err = _cli(command, capsys)
        _one_line_error(code, err)
        assert "not a folder" in err
    code, _, err = _cli(["export", scan.parent / "none.glb", "-o", target], capsys)
    assert code == 2
    assert target.read_text() == "mine"


def test_a_read_only_output_folder_is_refused_before_the_reconstruction(scan, tmp_path, capsys, monkeypatch):
    """EROFS as a read-only mount reports it (the tests may run as root, for whom chmod means nothing)."""
    import tempfile as tempfile_module

    import polysim.pipeline

    monkeypatch.setattr(polysim.pipeline, "reconstruct", lambda *a, **k: pytest.fail("the reconstruction ran"))
    real = tempfile_module.mkdtemp

    def read_only(*args, dir=None, **kwargs):
        if dir is not None and str(tmp_path) in str(dir):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile_module, "mkdtemp", read_only)
    code, _, err = _cli(["reconstruct", scan, "-o", tmp_path / "out"], capsys)
    _one_line_error(code, err)
    assert "Read-only file system" in err and str(tmp_path / "out") in err
    parts = tmp_path / "parts.obj"
    parts.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    code, _, err = _cli(["export", parts, "-o", tmp_path / "out"], capsys)
    _one_line_error(code, err)
    assert "Read-only file system" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ all outputs or none of them
def _visible(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if not any(part.startswith(".") for part in p.relative_to(folder).parts)]


@pytest.mark.slow
# a log gets one "[stage] done" line per stage: the line of the stage before is the cue
@pytest.mark.parametrize("marker", ["[export]", "[preview]"], ids=["in-preview", "in-check"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["TERM", "INT", "KILL"])
def test_a_run_stopped_in_the_preview_or_the_check_leaves_nothing(scan, tmp_path, sig, marker):
    out = tmp_path / "out"
    code, err = _interrupt(_polysim("reconstruct", scan, "-o", out), sig, marker)
    if out.exists():  # the stage was quicker than the signal: then the whole run is there, never a part
        assert {p.suffix for p in _visible(out)} >= {".json", ".png", ".xml", ".urdf", ".glb", ".obj"}
        return
    assert code == {signal.SIGTERM: 143, signal.SIGINT: 130}.get(sig, -sig), err
    assert "Traceback" not in err
    assert not out.exists()  # not even the folder: it appears, whole, by one rename
    if sig != signal.SIGKILL:
        assert [p.name for p in tmp_path.iterdir()] == []  # the staging folder is gone too
    run = subprocess.run(_polysim("reconstruct", scan, "-o", out, "--quiet"), capture_output=True, text=True,
                         env=ENV, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr  # not refused: nothing of the stopped run is in the way
    assert {p.suffix for p in _visible(out)} >= {".json", ".png", ".xml", ".urdf", ".glb", ".obj"}


@pytest.mark.slow
def test_a_swallowed_ctrl_c_at_the_preview_still_stops_the_run(scan, tmp_path, capsys, monkeypatch):
    """A library that catches the KeyboardInterrupt raised in its code (as GL bindings can) must not
    make polysim finish the run: the signal is remembered and ends it before anything is moved in."""
    import polysim.evaluation.preview as preview

    real = preview.render_preview

    def swallowing(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except BaseException:  # noqa: BLE001 - the point: a library swallows it
            pass
        return real(*args, **kwargs)

    monkeypatch.setattr(preview, "render_preview", swallowing)
    out = tmp_path / "out"
    code, _, err = _cli(["reconstruct", scan, "-o", out, "--quiet"], capsys)
    assert code == 130 and err.strip().splitlines()[-1] == "polysim: interrupted"
    assert not out.exists() and list(tmp_path.iterdir()) == []


def _disk_full_at(monkeypatch, suffix: str) -> None:
    """Make every write of a ``suffix`` file fail as a full disk does (ENOSPC)."""
    import polysim.util.atomic as atomic

    real = atomic.atomic_write

    def full(path, data):
        if str(path).endswith(suffix):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    monkeypatch.setattr(atomic, "atomic_write", full)
    for module in ("exporters.common", "exporters.mjcf", "exporters.urdf", "exporters.gltf", "polysim.io.polytopes_json"):
        monkeypatch.setattr(f"{module}.atomic_write", full)


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".png", ".glb", ".obj"])
def test_a_full_disk_is_one_line_and_overwrite_never_mixes_two_runs(scan, tmp_path, capsys, monkeypatch, suffix):
    out = tmp_path / "out"
    code, _, err = _cli(["reconstruct", scan, "-o", out, "--quiet", "--no-check"], capsys)
    assert code == 0, err
    older = _tree(out)
    _disk_full_at(monkeypatch, suffix)
    code, _, err = _cli(["reconstruct", scan, "-o", out, "--quiet", "--no-check", "--seed", "3", "--overwrite"],
                        capsys)
    _one_line_error(code, err)
    assert "No space left on device" in err and str(out) in err
    assert _tree(out) == older  # the older run, whole: no new assets beside an old preview
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    fresh = tmp_path / "fresh"
    code, _, err = _cli(["reconstruct", scan, "-o", fresh, "--quiet", "--no-check"], capsys)
    _one_line_error(code, err)
    assert not fresh.exists()


def test_overwrite_removes_the_older_runs_extra_parts(tmp_path):
    three = [*_parts(), get_solid("box").parts[0].mesh()]
    export(three, tmp_path, "model")
    export(_parts(), tmp_path, "model", options=ExportOptions(overwrite=True))
    assert sorted(p.name for p in (tmp_path / "assets").glob("model_part*")) == ["model_part00.obj",
                                                                                 "model_part01.obj"]


# ------------------------------------------------------------------------ numbers and types
BAD_EXPORT_OPTIONS = [
    (["--density", "inf"], "--density"), (["--density", "nan"], "--density"), (["--density", "0"], "--density"),
    (["--mass", "-1"], "--mass"), (["--friction", "nan", "0", "0"], "--friction"),
    (["--friction", "1", "inf", "0"], "--friction"), (["--friction", "-1", "0", "0"], "--friction"),
    (["--margin", "nan"], "--margin"), (["--margin", "-0.1"], "--margin"),
    (["--max-hull-vertices", "2"], "--max-hull-vertices"), (["--max-hull-vertices", "-5"], "--max-hull-vertices"),
]


@pytest.mark.parametrize("flags,option", BAD_EXPORT_OPTIONS, ids=[" ".join(f) for f, _ in BAD_EXPORT_OPTIONS])
def test_export_refuses_every_bad_number_before_reading_or_writing(tmp_path, capsys, monkeypatch, flags, option):
    import exporters

    monkeypatch.setattr(exporters, "read_parts", lambda *a: pytest.fail("the parts were read"))
    out = tmp_path / "out"
    code, _, err = _cli(["export", tmp_path / "parts.obj", "-o", out, *flags], capsys)
    _one_line_error(code, err)
    assert option in err and ("finite" in err or "integer" in err)
    assert not out.exists()


@pytest.mark.parametrize("field,value", [("density", float("inf")), ("mass", float("nan")), ("margin", -1.0),
                                         ("friction", (float("nan"), 0.0, 0.0)), ("friction", (1.0, 0.0)),
                                         ("max_hull_vertices", 3), ("max_hull_vertices", 4.5), ("condim", 2),
                                         ("drop_height", float("inf"))])
def test_export_options_refuse_bad_numbers_in_the_api(field, value):
    with pytest.raises(PolysimError, match=field.split("_")[0]) as caught:
        ExportOptions(**{field: value})
    assert "--" not in str(caught.value)  # the API's words, not the command line's


@pytest.mark.parametrize("flags", [["--seed", "-1"], ["--time-limit", "nan"], ["--time-limit", "inf"]])
def test_reconstruct_refuses_bad_numbers_before_the_work(scan, tmp_path, capsys, monkeypatch, flags):
    import polysim.pipeline

    monkeypatch.setattr(polysim.pipeline, "reconstruct", lambda *a, **k: pytest.fail("the reconstruction ran"))
    code, _, err = _cli(["reconstruct", scan, "-o", tmp_path / "out", *flags], capsys)
    _one_line_error(code, err)
    assert flags[0].lstrip("-").split("-")[0] in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flags", [["--max-vertices", "2"], ["--density", "nan"], ["--density", "-1"]])
def test_check_refuses_bad_numbers(scan, capsys, flags):
    code, _, err = _cli(["check", scan, *flags], capsys)
    _one_line_error(code, err)
    assert flags[0] in err


@pytest.mark.parametrize("kwargs,words", [({"seed": -1}, "seed"), ({"seed": "x"}, "seed"), ({"seed": 1.5}, "seed"),
                                          ({"seed": True}, "seed"), ({"config": 42}, "config")])
def test_the_api_refuses_bad_seeds_and_configs(kwargs, words):
    from polysim.pipeline import reconstruct

    cloud = sample_surface(get_solid("box"), 500, random_state=0)
    with pytest.raises(PolysimError, match=words) as caught:
        reconstruct(cloud, **kwargs)
    assert "--" not in str(caught.value)


@pytest.mark.parametrize("points,words", [
    ([[0, 0, 0], [1, 0, 0], [0, 1]], "unequal length"),
    ([["a", "b", "c"]] * 5, "strings"),
    (np.ones((20, 3), dtype=bool), "booleans"),
    (np.ones((20, 3)) * (1 + 1j), "complex"),
    ([[0, 0, 0], [1, "x", 0]], "strings"),
])
def test_a_point_cloud_from_a_bad_list_says_why(points, words):
    from polysim.geometry.cloud import PointCloud

    with pytest.raises(PolysimError, match=words):
        PointCloud(points)


def test_bool_and_complex_npy_files_and_nan_normals_in_any_text_file(tmp_path):
    from polysim.io import load

    pts = np.random.default_rng(0).random((50, 3))
    for name, array, words in [("b.npy", pts > 0.5, "dtype bool"), ("c.npy", pts * 1j, "dtype complex")]:
        np.save(tmp_path / name, array)
        with pytest.raises(PolysimError, match=words):
            load(tmp_path / name)
    normals = np.tile([0.0, 0.0, 1.0], (50, 1))
    normals[3] = np.nan
    for suffix in (".npy", ".xyz", ".pwn", ".txt"):  # one policy, whatever the container
        path = tmp_path / f"nan{suffix}"
        np.save(path, np.hstack([pts, normals])) if suffix == ".npy" else np.savetxt(path, np.hstack([pts, normals]))
        with pytest.raises(PolysimError, match="1 of 50 rows have NaN"):
            load(path)
    normals[:] = np.nan
    np.savetxt(tmp_path / "allnan.xyz", np.hstack([pts, normals]))
    with pytest.raises(PolysimError, match="50 of 50 rows have NaN"):
        load(tmp_path / "allnan.xyz")


# -------------------------------------------------------------------------- parts readers
def _glb_with(tmp_path: Path, name: str, edit) -> Path:
    """A two-part GLB from the exporter with its JSON chunk changed by ``edit(doc)``."""
    import struct

    from exporters.gltf import read_glb_json

    folder = tmp_path / f"src_{name}"
    data = export(_parts(), folder, "m", formats=("gltf",))["gltf"].read_bytes()
    doc = read_glb_json(data)
    edit(doc)
    length = struct.unpack_from("<I", data, 12)[0]
    chunk = json.dumps(doc).encode()
    chunk += b" " * (-len(chunk) % 4)
    rest = data[20 + length:]
    body = struct.pack("<I4s", len(chunk), b"JSON") + chunk + rest
    path = tmp_path / f"{name}.glb"
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def _set(path: list, value):
    def edit(doc):
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return edit


def _omi_only(shape):
    def edit(doc):
        for node in doc["nodes"][1:]:
            node.get("extensions", {}).pop("KHR_physics_rigid_bodies", None)
        doc["nodes"][1]["extensions"]["OMI_physics_body"]["collider"]["shape"] = shape
    return edit


GEOMETRY = ["nodes", 1, "extensions", "KHR_physics_rigid_bodies", "collider", "geometry", "node"]
CRAFTED_GLB = {
    "node_abc": (_set(GEOMETRY, "abc"), "collider geometry node 'abc' is not an index"),
    "node_99": (_set(GEOMETRY, 99), "collider geometry node 99 is not an index from 0 to 5"),
    "node_-1": (_set(GEOMETRY, -1), "collider geometry node -1 is not an index"),
    "node_true": (_set(GEOMETRY, True), "collider geometry node True"),
    "extensions_list": (_set(["extensions"], []), "'extensions' is a list, not a JSON object"),
    "node_extensions_str": (_set(["nodes", 1, "extensions"], "x"), "node 1 'extensions' is a str"),
    "node_is_a_string": (_set(["nodes", 1], "abc"), "node 1 is a str, not a JSON object"),
    "nodes_dict": (_set(["nodes"], {}), "'nodes' is a dict, not a list"),
    "omi_shape_x": (_omi_only("x"), "collider shape 'x' is not an index"),
    "omi_shape_9": (_omi_only(9), "collider shape 9 is not an index from 0 to 1"),
}


@pytest.mark.parametrize("case", list(CRAFTED_GLB))
def test_crafted_glb_collider_metadata_is_a_one_line_error(tmp_path, capsys, case):
    edit, words = CRAFTED_GLB[case]
    glb = _glb_with(tmp_path, case, edit)
    good = export(_parts(), tmp_path / "good", "good", formats=("gltf",))["gltf"]
    for command in (["export", glb, "-o", tmp_path / "out"], ["check", glb, "--quick"],
                    ["check", good, "--quick", "--reference", glb]):
        code, out, err = _cli(command, capsys)
        _one_line_error(code, err)
        assert str(glb) in err and words in err, err
    assert not (tmp_path / "out").exists()


def _polytopes(tmp_path: Path, name: str, items) -> Path:
    path = tmp_path / f"{name}.polytopes.json"
    path.write_text(json.dumps({"schema": 1, "polytopes": items}))
    return path


CUBE_V = [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)]
CUBE_F = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6],
          [0, 6, 4], [1, 5, 7], [1, 7, 3]]
BAD_POLYTOPES = {
    "list_item": ([[1, 2, 3]], "polytope 0 is a list, not a JSON object"),
    "number_item": ([7], "polytope 0 is a int"),
    "ragged_vertices": ([{"vertices": [[0, 0, 0], [1, 0]] + CUBE_V[2:], "faces": CUBE_F}], "polytope 0 vertices must be"),
    "face_99": ([{"vertices": CUBE_V, "faces": CUBE_F[:-1] + [[1, 7, 99]]}], "face index 99 out of range (0 to 7)"),
    "face_-7": ([{"vertices": CUBE_V, "faces": [[-7, 1, 2]] + CUBE_F[1:]}], "face index -7 out of range"),
    "face_huge": ([{"vertices": CUBE_V, "faces": [[99999999999999999999, 1, 2]] + CUBE_F[1:]}], "faces must be"),
    "face_float": ([{"vertices": CUBE_V, "faces": [[0.5, 1, 2]] + CUBE_F[1:]}], "rows of integers"),
    "string_coords": ([{"vertices": [["0", "0", "0"]] + CUBE_V[1:], "faces": CUBE_F}], "vertices must be"),
    "bool_coords": ([{"vertices": [[True, False, True]] * 8, "faces": CUBE_F}], "vertices must be"),
    "huge_coords": ([{"vertices": [[1e300, 0, 0]] + CUBE_V[1:], "faces": CUBE_F}], "beyond"),
    "planes_ragged": ([{"planes": [[1, 0, 0, 1], [0, 1, 0]]}], "polytope 0 planes must be"),
    "planes_unbounded": ([{"planes": [[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]]}], "polytope 0"),
    "planes_nan": ([{"planes": [[float("nan"), 0, 0, 1]] * 4}], "NaN"),
    "one_triangle": ([{"vertices": CUBE_V[:3], "faces": [[0, 1, 2]]}], "a solid needs at least 4"),
}


@pytest.mark.parametrize("case", list(BAD_POLYTOPES))
def test_malformed_polytopes_json_is_a_one_line_error(tmp_path, capsys, case):
    items, words = BAD_POLYTOPES[case]
    path = _polytopes(tmp_path, case, items)
    for command in (["export", path, "-o", tmp_path / "out"], ["check", path, "--quick"]):
        code, _, err = _cli(command, capsys)
        _one_line_error(code, err)
        assert str(path) in err and words in err, err
    assert not (tmp_path / "out").exists()


CUBE_OBJ = "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_V) + "".join(
    f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in CUBE_F)
BAD_OBJ = {
    "letters": (CUBE_OBJ + "f a b c\n", "OBJ line 21: malformed face 'f a b c'"),
    "empty_index": (CUBE_OBJ + "f /1 2 3\n", "OBJ line 21: malformed face 'f /1 2 3'"),
    "huge_index": (CUBE_OBJ + "f 99999999999999999999 1 2\n", "face index out of range (the file has 8 vertices)"),
    "index_0": (CUBE_OBJ + "f 0 1 2\n", "face index out of range"),
    "index_-99": (CUBE_OBJ + "f -99 1 2\n", "face index out of range"),
    "nan_vertex": (CUBE_OBJ.replace("v 0 0 0", "v nan 0 0", 1), "NaN or infinite"),
    "short_vertex": (CUBE_OBJ.replace("v 0 0 0", "v 0 0", 1), "OBJ line 1: a vertex needs 3 coordinates"),
    "one_triangle": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "a solid needs at least 4"),
}


@pytest.mark.parametrize("case", list(BAD_OBJ))
def test_malformed_obj_parts_are_a_one_line_error(tmp_path, capsys, case):
    text, words = BAD_OBJ[case]
    path = tmp_path / f"{case}.obj"
    path.write_text(text)
    for command in (["export", path, "-o", tmp_path / "out"], ["check", path, "--quick"]):
        code, _, err = _cli(command, capsys)
        _one_line_error(code, err)
        assert str(path) in err and words in err, err
    assert not (tmp_path / "out").exists()


def test_a_one_triangle_off_and_a_broken_glb_name_the_file_and_the_problem(tmp_path, capsys):
    off = tmp_path / "tri.off"
    off.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    code, _, err = _cli(["export", off, "-o", tmp_path / "out"], capsys)
    _one_line_error(code, err)
    assert str(off) in err and "1 triangle(s)" in err
    glb = _glb_with(tmp_path, "broken", _set(["accessors", 0, "count"], 10 ** 9))
    code, _, err = _cli(["export", glb, "-o", tmp_path / "out"], capsys)
    _one_line_error(code, err)
    assert str(glb) in err and "cannot read glTF: " in err
    assert err.strip() != f"polysim: error: {glb}: cannot read glTF (AssertionError)"
    assert len(err.split("cannot read glTF: ")[1].split()) >= 2, err  # the class and what it says


# --------------------------------------------------------------------- normals and scale
@pytest.mark.slow
def test_normals_that_all_point_one_way_are_re_estimated(tmp_path):
    from polysim.geometry.cloud import PointCloud
    from polysim.pipeline import reconstruct

    solid = get_solid("two_boxes")
    cloud = sample_surface(solid, 6000, noise=0.002, random_state=0)
    up = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
    path = save_ply(tmp_path / "up.ply", cloud.points, up)
    for source in (path, PointCloud(cloud.points, up, name="up")):
        result = reconstruct(source)
        assert result.cloud.meta["normals"].startswith("estimated (the file's normals disagree")
        assert len(result.polytopes) == solid.part_count
        volume = sum(m.volume for m in result.meshes())
        assert volume == pytest.approx(solid.volume, rel=0.05)


@pytest.mark.parametrize("noise", [0.0, 0.003, 0.01, 0.02])
def test_true_normals_are_never_taken_for_ones_that_ignore_the_geometry(noise):
    from polysim.io.normals import normals_ignore_geometry
    from polysim.evaluation.shapes import SOLIDS, random_rigid_transform

    for name in SOLIDS:
        solid = get_solid(name)
        cloud = sample_surface(solid, 20000, noise=noise, outliers=0.05, random_state=0)
        assert not normals_ignore_geometry(cloud.points, cloud.normals), (name, noise)
        flipped = cloud.normals * np.where(np.arange(len(cloud)) % 2, 1.0, -1.0)[:, None]
        assert not normals_ignore_geometry(cloud.points, flipped), (name, noise)  # signs do not matter
        rot = random_rigid_transform(1, size=solid.diagonal)[:3, :3]
        up = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
        assert normals_ignore_geometry(cloud.points @ rot.T, up), (name, noise)


@pytest.mark.parametrize("factor,offset", [(1e12, 0.0), (1.0, 1e12)], ids=["x1e12", "offset 1e12"])
def test_huge_coordinates_give_the_parts_without_tracebacks_or_warnings(tmp_path, capsys, factor, offset):
    """The reconstruction runs in a unit frame (same parts as at scale 1); exporters and the check's
    convexity report work in a centred unit frame too. What MuJoCo cannot do is said, never hidden:
    the drops of a 1e12 m object fail (the check says FAIL), and at an offset of 1e12 float32 mesh
    vertices coincide, so an MJCF is refused with MuJoCo's reason."""
    import warnings

    cloud = sample_surface(get_solid("two_boxes"), 4000, noise=0.002, random_state=0)
    scan = save_ply(tmp_path / "huge.ply", cloud.points * factor + offset, cloud.normals)
    out = tmp_path / "out"
    formats = "mjcf,urdf,gltf" if offset == 0 else "urdf,gltf"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code, stdout, err = _cli(["reconstruct", scan, "-o", out, "--quiet", "--no-preview", "--formats", formats],
                                 capsys)
    assert code == 0 or (code == 3 and "quality check FAILED" in stdout), err  # 3: the drops failed, said so
    assert "Traceback" not in err and "RuntimeWarning" not in err
    doc = json.loads((out / "huge.polytopes.json").read_text())
    assert len(doc["polytopes"]) == 2
    volume = sum(abs(trimesh_volume(p)) for p in doc["polytopes"]) / factor ** 3
    assert volume == pytest.approx(get_solid("two_boxes").volume, rel=0.05)
    if offset:  # MuJoCo holds mesh vertices in float32: at 1e12 a part's corners coincide; said in one line
        code, _, err = _cli(["export", out / "huge.polytopes.json", "-o", tmp_path / "mj", "--formats", "mjcf"],
                            capsys)
        _one_line_error(code, err)
        assert "MuJoCo cannot build the MJCF" in err and "colocated vertices" in err
        assert not (tmp_path / "mj").exists()


def trimesh_volume(item: dict) -> float:
    import trimesh

    v = np.asarray(item["vertices"], dtype=np.float64)
    v = v - v.mean(axis=0)
    return float(trimesh.Trimesh(v, np.asarray(item["faces"]), process=False).volume)
