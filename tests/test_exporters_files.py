"""Output hygiene: safe names, no clobbering, atomic writes, byte-identical re-exports, bad input."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
from lxml import etree

import exporters.files as files
from exporters import ExportOptions, export, safe_name
from polysim.errors import PolysimError
from polysim.evaluation.shapes import get_solid


def _parts():
    return [p.mesh() for p in get_solid("l_bracket").parts]


def test_hostile_names_stay_inside_the_output_folder(tmp_path):
    name = '../../evil dir/<tray & "box">é'
    out = tmp_path / "out"
    written = export(_parts(), out, name)
    assert all(out in p.parents or p == out / "assets" for p in written.values())
    assert {p.name for p in tmp_path.iterdir()} == {"out"}
    for p in out.rglob("*"):
        assert all(c.isalnum() or c in "_-." for c in p.name), p.name
    model = etree.parse(str(written["mjcf"])).getroot().get("model")
    assert model == name  # the title survives, escaped by the XML writer
    assert etree.parse(str(written["urdf"])).getroot().get("name") == name
    assert safe_name("../..") == "object" and "/" not in safe_name("a/b\\c")


def test_existing_outputs_are_kept_unless_overwrite(tmp_path):
    first = export(_parts(), tmp_path, "bracket", options=ExportOptions(density=100.0))
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(PolysimError, match="output exists"):
        export(_parts(), tmp_path, "bracket", options=ExportOptions(density=200.0))
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    export(_parts(), tmp_path, "bracket", options=ExportOptions(density=200.0, overwrite=True))
    assert first["urdf"].read_bytes() != before[first["urdf"]]


def test_same_input_gives_the_same_bytes_and_no_temp_files(tmp_path):
    a = export(_parts(), tmp_path / "a", "bracket")
    b = export(_parts(), tmp_path / "b", "bracket")
    for key in ("mjcf", "mjcf_scene", "urdf", "gltf"):
        assert a[key].read_bytes() == b[key].read_bytes()
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "x.xml"
    target.write_text("old")

    def broken(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        files.atomic_write(target, "new")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["x.xml"]


def test_bad_parts_are_clear_errors(tmp_path):
    with pytest.raises(PolysimError, match="no parts"):
        export([], tmp_path, "x")
    flat = trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float),
                           np.array([[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]]))
    with pytest.raises(PolysimError, match="part 0"):
        export([flat], tmp_path, "x")
    with pytest.raises(PolysimError, match="mesh format"):
        export(_parts(), tmp_path, "x", options=ExportOptions(mesh_format="ply"))
    with pytest.raises(PolysimError, match="density"):
        export(_parts(), tmp_path, "x", options=ExportOptions(density=-1.0))
    assert not list(tmp_path.iterdir())
