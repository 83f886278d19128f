"""The preview renderer never takes its caller down, whatever GL backend MuJoCo was imported with."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from polysim.evaluation.preview import mujoco_backend, render_image, render_preview
from polysim.evaluation.shapes import get_solid, sample_surface

REPO = Path(__file__).resolve().parents[1]

# A process that imported MuJoCo with GLFW and has no display: MuJoCo's first context fails with an
# exception, a second attempt aborts the process (the old preview did exactly that).
HOSTILE = """
import mujoco, numpy as np, trimesh
assert mujoco.GLContext.__module__ == "mujoco.glfw"
model = mujoco.MjModel.from_xml_string("<mujoco/>")
try:
    mujoco.Renderer(model, 32, 32)
except Exception:
    pass
from polysim.evaluation.preview import mujoco_backend, render_image, render_preview
assert mujoco_backend() == "glfw"
pts = np.random.default_rng(0).random((500, 3))
for _ in range(2):
    image, how = render_image(pts, [trimesh.creation.box(bounds=[[0.2] * 3, [0.8] * 3])], size=96)
    print(how, image.shape)
render_preview({out!r}, pts, [trimesh.creation.box()], size=96)
print("survived")
"""


def _scene():
    solid = get_solid("l_bracket")
    return sample_surface(solid, 3000, random_state=0).points, [p.mesh() for p in solid.parts]


@pytest.mark.slow
def test_a_process_with_mujoco_on_glfw_and_no_display_survives(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(MUJOCO_GL="glfw", PYTHONPATH=str(REPO))
    out = tmp_path / "p.png"
    run = subprocess.run([sys.executable, "-c", HOSTILE.format(out=str(out))], capture_output=True, text=True,
                         env=env, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.split("\n")
    assert lines[:2] == ["mujoco-child (192, 288, 3)"] * 2 and "survived" in lines
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_child_and_in_process_renders_agree(tmp_path):
    points, meshes = _scene()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco  # noqa: F401  (imported now: the in-process path must see its backend)

    image, how = render_image(points, meshes, size=120)
    if mujoco_backend() != "egl":  # this test process was started with another backend
        assert how in ("mujoco-child", "matplotlib")
        return
    assert how == "mujoco" and image.shape == (240, 360, 3) and image.dtype == np.uint8
    from polysim.evaluation.preview import render_in_child

    child = render_in_child(points, meshes, 120, ((45.0, -30.0), (135.0, -20.0), (-70.0, -60.0)))
    assert child is not None and child.shape == image.shape
    assert np.mean(np.abs(child.astype(int) - image.astype(int)) > 8) < 0.01
    # the parts are drawn in colour over a white background
    colourful = np.ptp(image[120:].astype(int), axis=2) > 60
    assert 0.02 < colourful.mean() < 0.8
    path = render_preview(tmp_path / "x.png", points, meshes, size=120)
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"] and path.stat().st_size > 5000


def test_matplotlib_fallback_draws_the_same_layout(monkeypatch):
    import polysim.evaluation.preview as preview

    monkeypatch.setattr(preview, "mujoco_backend", lambda: "none")
    monkeypatch.setattr(preview, "render_in_child", lambda *a: None)
    image, how = render_image(*_scene(), size=120)
    assert how == "matplotlib" and image.ndim == 3 and image.shape[1] > image.shape[0]
    assert np.mean(np.ptp(image.astype(int), axis=2) > 60) > 0.01  # coloured parts


def _two_boxes():
    import trimesh

    return [trimesh.creation.box(bounds=[[0, 0, 0], [2, 1, 1]]), trimesh.creation.box(bounds=[[1, 0, 0], [3, 1, 1]])]


def test_parts_are_drawn_as_their_union_so_shared_faces_do_not_fight():
    from polysim.evaluation.preview import surfaces

    drawn = surfaces(_two_boxes())
    assert sorted(part for _, _, part in drawn) == [0, 1]

    def area(vertices, faces):
        tri = vertices[faces]
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    total = sum(area(v, f).sum() for v, f, _ in drawn)
    assert total == pytest.approx(14.0)  # the 3 x 1 x 1 union's surface; the parts' own sum to 20
    # the top face (z = 1) is covered once: 3 square units, though both boxes have a top over x in [1, 2]
    top = 0.0
    for v, f, _ in drawn:
        on_top = np.all(np.isclose(v[f][..., 2], 1.0), axis=1)
        top += area(v, f)[on_top].sum()
    assert top == pytest.approx(3.0)


def test_a_part_that_is_not_closed_is_drawn_as_it_is():
    import trimesh

    from polysim.evaluation.preview import surfaces

    box = trimesh.creation.box()
    opened = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    drawn = surfaces([box, opened])
    assert [len(f) for _, f, _ in drawn] == [12, 10]


def test_a_warm_process_renders_each_scene_the_same_whatever_it_drew_before():
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco  # noqa: F401

    points, meshes = _scene()
    first, how = render_image(points, meshes, size=96)
    other, _ = render_image(points[::2] + 5.0, _two_boxes(), size=64, views=((10.0, -10.0),))
    again, _ = render_image(points, meshes, size=96)
    assert how == ("mujoco" if mujoco_backend() == "egl" else "mujoco-child")
    assert first.shape == (192, 288, 3) and other.shape == (128, 64, 3)
    assert np.array_equal(first, again)


def test_a_scene_mujoco_refuses_falls_back_once_and_the_next_preview_renders_in_process():
    import trimesh

    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco  # noqa: F401

    points, meshes = _scene()
    sliver = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    _, how = render_image(points, [sliver], size=64)
    _, after = render_image(points, meshes, size=64)
    if mujoco_backend() == "egl":
        assert (how, after) == ("matplotlib", "mujoco")
    else:  # the child refuses it too
        assert (how, after) == ("matplotlib", "mujoco-child")
