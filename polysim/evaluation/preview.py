"""A preview PNG: the input points and the reconstructed parts in distinct colours, several views.

Rendered with MuJoCo's offscreen renderer (EGL, headless) so the parts look as the simulator will
see them; falls back to matplotlib when no GL context can be made.

The renderer must never take the caller down. MuJoCo picks its GL backend once, when it is first
imported (``MUJOCO_GL``); a process that imported it with GLFW and no display can create no
context, and a second attempt there aborts the whole process ("Fatal Python error: Aborted"). So
the preview renders in this process only when MuJoCo's backend is (or will be) EGL; otherwise, or
after an EGL failure here, it renders in a child process with ``MUJOCO_GL=egl``, and a failed child
costs only the matplotlib fallback.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

#: (azimuth, elevation) in degrees of the panels.
VIEWS = ((45.0, -30.0), (135.0, -20.0), (-70.0, -60.0))
#: Part colours (tab10-like), cycled.
PALETTE = np.array([
    [0.12, 0.47, 0.71], [1.00, 0.50, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16], [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13], [0.09, 0.75, 0.81], [0.50, 0.50, 0.50],
])
MAX_POINTS = 2500
#: Colours of the input points by their distance to the parts, in multiples of the fit tolerance:
#: within it, up to 2x, up to 4x, beyond (green, yellow, orange, red); grey for points not judged
#: (NaN: an open scan's ground sheet).
DISTANCE_COLOURS = np.array([[0.10, 0.62, 0.20], [0.85, 0.75, 0.05], [0.95, 0.45, 0.05], [0.85, 0.05, 0.05],
                             [0.62, 0.62, 0.62]])
DISTANCE_STEPS = (1.0, 2.0, 4.0)


def distance_bins(distances: np.ndarray, tolerance: float) -> np.ndarray:
    """(n,) index into ``DISTANCE_COLOURS`` of each distance (same units as ``tolerance``; NaN: grey)."""
    distances = np.asarray(distances, np.float64)
    bins = np.digitize(distances, tolerance * np.asarray(DISTANCE_STEPS), right=True)
    return np.where(np.isnan(distances), len(DISTANCE_STEPS) + 1, bins)


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    step = max(1, int(np.ceil(len(points) / count)))
    return points[::step]


def _tetrahedra(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """One small tetrahedron per point (corners 1.2 ``radius`` from it, so it looks about as big as
    a ball of that radius), as a single mesh (vertices, faces): points drawn in one geom, with the
    fewest triangles a closed marker can have (the scene's cost grows with them)."""
    corners = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64) * (1.2 * radius / np.sqrt(3.0))
    tris = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    verts = (points[:, None, :] + corners[None]).reshape(-1, 3)
    faces = (tris[None] + 4 * np.arange(len(points))[:, None, None]).reshape(-1, 3)
    return verts, faces


def surfaces(meshes: Sequence) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """What the preview draws of the parts: (vertices, faces, part index) per part, the boundary of
    their union with each triangle kept by the part it came from. Faces the parts share, inside the
    union or coincident on its surface, are drawn once, so no two coloured faces fight for the same
    pixels; the parts as they are when the union cannot be made (a part not closed)."""
    import manifold3d

    from polysim.errors import PolysimError
    from polysim.geometry.polytope import to_manifold

    given = [(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), i) for i, m in enumerate(meshes)]
    try:
        solids = [to_manifold(m).as_original() for m in meshes]
        union = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).to_mesh64()
    except (PolysimError, manifold3d.ManifoldError, ValueError):
        return given
    owner = {s.original_id(): i for i, s in enumerate(solids) if s.original_id() >= 0}
    verts = np.asarray(union.vert_properties, np.float64)[:, :3]
    tris = np.asarray(union.tri_verts, np.int64).reshape(-1, 3)
    starts = np.asarray(union.run_index, np.int64) // 3
    ids = np.asarray(union.run_original_id, np.int64)
    if len(tris) == 0 or any(int(i) not in owner for i in ids):
        return given
    part = np.repeat([owner[int(i)] for i in ids], np.diff(starts))
    out = []
    for i in range(len(meshes)):
        faces = tris[part == i]
        if len(faces):
            used, local = np.unique(faces, return_inverse=True)
            out.append((verts[used], local.reshape(-1, 3), i))
    return out


#: The process's offscreen GL context, made on first use and kept: making one is the slow part of
#: a preview, and a long-lived worker draws many. MuJoCo draws into its own framebuffer, so the
#: context's size does not matter.
_GL_CONTEXT: list = []


def _gl_context(mujoco):
    if not _GL_CONTEXT:
        import atexit

        context = mujoco.GLContext(16, 16)
        _GL_CONTEXT.append(context)
        atexit.register(context.free)
    _GL_CONTEXT[0].make_current()
    return _GL_CONTEXT[0]


def _model(mujoco, points: np.ndarray, meshes: Sequence, width: int, height: int, diag: float,
           bins: np.ndarray | None = None):
    """Scene: group 1 = points (large; coloured by ``bins`` when given), group 2 = parts (their
    :func:`surfaces`), group 3 = points (small, faint). Built as an ``MjSpec`` from the arrays."""
    spec = mujoco.MjSpec()
    spec.compiler.boundmass, spec.compiler.boundinertia = 1e-6, 1e-9
    spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
    spec.visual.quality.shadowsize = 0
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.add_texture(type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
                     rgb1=[1, 1, 1], rgb2=[1, 1, 1], width=8, height=8)

    def add(name, vertices, faces, group, rgba):
        spec.add_mesh(name=name, uservert=np.asarray(vertices, np.float64).ravel().tolist(),
                      userface=np.asarray(faces, np.int64).ravel().tolist(),
                      inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)  # parts' surfaces may be open
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, group=group, rgba=rgba,
                                contype=0, conaffinity=0)

    for k, (vertices, faces, part) in enumerate(surfaces(meshes)):
        add(f"part{k}", vertices, faces, 2, [*PALETTE[part % len(PALETTE)], 1.0])
    sets = [("big", points, 0.005, 1, [0.15, 0.15, 0.15, 1.0]), ("small", points, 0.0025, 3, [0.1, 0.1, 0.1, 0.6])]
    if bins is not None:
        sets[:1] = [(f"big{k}", points[bins == k], 0.005, 1, [*DISTANCE_COLOURS[k], 1.0])
                    for k in range(len(DISTANCE_COLOURS)) if np.any(bins == k)]
    for name, pts, radius, group, rgba in sets:
        add(f"points_{name}", *_tetrahedra(pts, radius * diag), group, rgba)
    try:
        return spec.compile()
    except ValueError as exc:  # the scene, not the GL context: this process may still render others
        raise SceneError(str(exc)) from exc


class SceneError(Exception):
    """MuJoCo refused the preview's scene (a degenerate part surface)."""


def mujoco_backend() -> str:
    """MuJoCo's GL backend in this process: the one it was imported with ("egl", "glfw", "osmesa"
    ...), or, before its import, the one ``MUJOCO_GL`` will select (EGL when unset: we set it)."""
    module = sys.modules.get("mujoco")
    if module is None:
        return os.environ.get("MUJOCO_GL", "egl").strip().lower() or "glfw"
    context = getattr(module, "GLContext", None)
    return getattr(context, "__module__", "mujoco.none").rsplit(".", 1)[-1]


#: Set when an in-process EGL render failed: MuJoCo is not asked for a second context here.
_IN_PROCESS_FAILED: list[bool] = []
#: Seconds a child renderer may take.
CHILD_TIMEOUT = 120.0


def _render_mujoco(points: np.ndarray, meshes: Sequence, size: int, views, bins: np.ndarray | None = None) -> np.ndarray:
    """Every panel drawn into one framebuffer (a viewport each) and read back once."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    shown = None if bins is None else _subsample(bins, MAX_POINTS)
    rows = ((1,), (2, 3))
    width, height = size * len(views), size * len(rows)
    model = _model(mujoco, _subsample(points, MAX_POINTS), meshes, width, height, diag, shown)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    _gl_context(mujoco)
    context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, context)
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 8)
        cam = mujoco.MjvCamera()
        cam.lookat[:] = centre
        cam.distance = 1.25 * diag
        option = mujoco.MjvOption()
        for r, groups in enumerate(rows):
            option.geomgroup[:] = [1 if g in groups else 0 for g in range(len(option.geomgroup))]
            for c, (az, el) in enumerate(views):
                cam.azimuth, cam.elevation = az, el
                mujoco.mjv_updateScene(model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, scene)
                mujoco.mjr_render(mujoco.MjrRect(c * size, (len(rows) - 1 - r) * size, size, size), scene, context)
        image = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(image, None, mujoco.MjrRect(0, 0, width, height), context)
    finally:
        context.free()
    return np.flipud(image).copy()


def _render_matplotlib(points: np.ndarray, meshes: Sequence, size: int, views, bins: np.ndarray | None = None) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    pts = _subsample(points, MAX_POINTS)
    colour = "k" if bins is None else DISTANCE_COLOURS[_subsample(bins, MAX_POINTS)]
    lo, hi = points.min(axis=0), points.max(axis=0)
    drawn = surfaces(meshes)
    fig = plt.figure(figsize=(3 * len(views), 6), dpi=size / 3)
    for row in range(2):
        for j, (az, el) in enumerate(views):
            ax = fig.add_subplot(2, len(views), row * len(views) + j + 1, projection="3d")
            ax.scatter(*pts.T, s=0.5, c=colour if row == 0 else "k", alpha=1.0 if row == 0 else 0.3)
            if row == 1:
                for vertices, faces, part in drawn:
                    ax.add_collection3d(Poly3DCollection(vertices[faces], facecolor=PALETTE[part % len(PALETTE)],
                                                         alpha=0.8))
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_box_aspect(hi - lo + 1e-12)
            ax.view_init(elev=-el, azim=az)
            ax.set_axis_off()
    fig.tight_layout()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


def render_in_child(points: np.ndarray, meshes: Sequence, size: int, views, bins: np.ndarray | None = None) -> np.ndarray | None:
    """:func:`_render_mujoco` in a child process with ``MUJOCO_GL=egl``; None when it fails."""
    with tempfile.TemporaryDirectory(prefix="polysim-preview-") as tmp:
        src, out = Path(tmp) / "scene.npz", Path(tmp) / "image.npy"
        arrays = {"points": points, "size": np.array(size), "views": np.asarray(views, dtype=np.float64)}
        if bins is not None:
            arrays["bins"] = np.asarray(bins, np.int64)
        for i, m in enumerate(meshes):
            arrays[f"mesh_v{i}"], arrays[f"mesh_f{i}"] = np.asarray(m.vertices), np.asarray(m.faces)
        np.savez(src, **arrays)
        root = str(Path(__file__).resolve().parents[1])  # this checkout's polysim, whatever is installed
        env = {**os.environ, "MUJOCO_GL": "egl",
               "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
        try:
            run = subprocess.run([sys.executable, "-m", "polysim.evaluation.preview", str(src), str(out)], env=env,
                                 capture_output=True, timeout=CHILD_TIMEOUT)
        except (OSError, subprocess.TimeoutExpired):
            return None
        if run.returncode != 0 or not out.is_file():
            return None
        return np.load(out, allow_pickle=False)


def render_image(points: np.ndarray, meshes: Sequence, size: int = 360, views=VIEWS,
                 bins: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """The preview image (h, w, 3) uint8 and how it was drawn: "mujoco" (here), "mujoco-child" (in
    a child process, see the module docstring) or "matplotlib" (no GL context could be made).
    ``bins``: per point, its colour in ``DISTANCE_COLOURS`` (None: all dark)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if mujoco_backend() == "egl" and not _IN_PROCESS_FAILED:
        try:
            return _render_mujoco(pts, meshes, size, views, bins), "mujoco"
        except SceneError:
            return _render_matplotlib(pts, meshes, size, views, bins), "matplotlib"
        except Exception:  # no EGL device or driver: never try a second context in this process
            _IN_PROCESS_FAILED.append(True)
    image = render_in_child(pts, meshes, size, views, bins)
    if image is not None:
        return image, "mujoco-child"
    return _render_matplotlib(pts, meshes, size, views, bins), "matplotlib"


def render_preview(path: str | os.PathLike, points: np.ndarray, meshes: Sequence, size: int = 360,
                   views=VIEWS, distances: np.ndarray | None = None, tolerance: float | None = None) -> Path:
    """Write a PNG: top row the input points (coloured by ``distances`` to the parts against the fit
    ``tolerance`` when given: green within it, yellow, orange, red beyond 4x), bottom row the parts
    (one colour each) over faint points, one column per view. Written atomically; returns the path."""
    from polysim.util.atomic import atomic_write

    bins = None if distances is None or tolerance is None else distance_bins(distances, tolerance)
    image, _ = render_image(points, meshes, size, views, bins)
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, image, format="png")
    return atomic_write(Path(path), buf.getvalue())


def _child_main(src: str, out: str) -> None:
    """Entry of the child renderer: scene arrays in ``src`` (.npz), the image to ``out`` (.npy)."""
    import trimesh

    data = np.load(src, allow_pickle=False)
    count = sum(1 for k in data.files if k.startswith("mesh_v"))
    meshes = [trimesh.Trimesh(data[f"mesh_v{i}"], data[f"mesh_f{i}"], process=False) for i in range(count)]
    views = [tuple(v) for v in data["views"]]
    bins = data["bins"] if "bins" in data.files else None
    np.save(out, _render_mujoco(data["points"], meshes, int(data["size"]), views, bins), allow_pickle=False)


if __name__ == "__main__":
    _child_main(sys.argv[1], sys.argv[2])
