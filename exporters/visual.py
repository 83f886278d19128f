"""The visual of an exported object, apart from its collision parts.

A mesh input keeps its own look: every mesh of the file (OBJ+MTL, glTF, ...), in the input's frame,
with its colour, texture coordinates and texture image. Anything else gets the boolean union of
the convex parts as one mesh, so overlapping parts show no shared faces (no z-fighting).
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from polysim.errors import PolysimError

from .files import safe_name
from .inertia import union_mesh

GREY = (0.7, 0.7, 0.72, 1.0)


@dataclass(frozen=True)
class VisualPiece:
    """One visual mesh with one material.

    ``label`` is the mesh's own name in the source file (kept for geom names), ``vertices`` in
    metres, ``uv`` (n, 2) texture coordinates or None, ``rgba`` the base colour in [0, 1],
    ``texture`` the colour image as PNG bytes or None.
    """

    label: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    rgba: tuple[float, float, float, float] = GREY
    texture: bytes | None = None


def union_visual(parts: Sequence[trimesh.Trimesh]) -> tuple[VisualPiece, ...]:
    """The union of the parts as one grey mesh."""
    union = union_mesh(parts)
    return (VisualPiece("union", np.asarray(union.vertices, float), np.asarray(union.faces, np.int64)),)


def _png(image) -> bytes:
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=False)
    return out.getvalue()


def _material(mesh: trimesh.Trimesh) -> tuple[np.ndarray | None, tuple, bytes | None]:
    """(uv, rgba, PNG texture) of a trimesh visual; untextured meshes give their main colour."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        material = visual.material
        if isinstance(material, trimesh.visual.material.PBRMaterial):
            color = material.baseColorFactor
            image = material.baseColorTexture
        else:
            color, image = getattr(material, "diffuse", None), getattr(material, "image", None)
        rgba = tuple(float(c) / 255.0 for c in (color if color is not None else [178, 178, 184, 255]))
        uv = None if visual.uv is None or len(visual.uv) != len(mesh.vertices) else np.asarray(visual.uv, float)
        return uv, rgba, (_png(image) if image is not None and uv is not None else None)
    try:
        rgba = tuple(float(c) / 255.0 for c in visual.main_color)
    except Exception:  # trimesh has no colour for it: grey
        rgba = GREY
    return None, rgba, None


def load_visual(path, scale: float = 1.0) -> tuple[VisualPiece, ...]:
    """Every mesh of ``path`` with its material, scaled by ``scale`` (metres per unit)."""
    path = Path(path)
    logging.getLogger("trimesh").setLevel(logging.ERROR)
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        meshes = [(name, scene.geometry[geom].copy(), transform) for name, (transform, geom) in
                  ((n, scene.graph[n]) for n in scene.graph.nodes_geometry)]
    except Exception as exc:  # trimesh raises many types on malformed files
        raise PolysimError(f"{path}: cannot read the visual mesh ({type(exc).__name__})") from None
    pieces, seen = [], set()
    for name, mesh, transform in sorted(meshes, key=lambda item: item[0]):
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        mesh.apply_transform(transform)
        uv, rgba, texture = _material(mesh)
        label = str(getattr(mesh, "metadata", {}).get("name") or name)
        while label in seen:
            label += "_"
        seen.add(label)
        pieces.append(VisualPiece(label, np.asarray(mesh.vertices, float) * scale,
                                  np.asarray(mesh.faces, np.int64), uv, rgba, texture))
    if not pieces:
        raise PolysimError(f"{path}: the visual mesh holds no triangles")
    return tuple(pieces)


def piece_names(base: str, pieces: Sequence[VisualPiece]) -> list[str]:
    """File/asset names ``<base>_visual`` (one piece) or ``<base>_visualNN``."""
    if len(pieces) == 1:
        return [f"{base}_visual"]
    width = max(2, len(str(len(pieces) - 1)))
    return [f"{base}_visual{i:0{width}d}" for i in range(len(pieces))]


def obj_files(name: str, piece: VisualPiece) -> dict[str, bytes]:
    """``<name>.obj`` (+ ``<name>.mtl`` and ``<name>.png`` for its material): the files of one
    piece, deterministic text with 9 significant digits."""
    lines = ["# polysim visual", f"mtllib {name}.mtl", f"o {safe_name(piece.label)}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in piece.vertices]
    faces = piece.faces + 1
    if piece.uv is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in piece.uv]
        lines.append(f"usemtl {name}")
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces]
    else:
        lines.append(f"usemtl {name}")
        lines += [f"f {a} {b} {c}" for a, b, c in faces]
    r, g, b, a = piece.rgba
    mtl = [f"newmtl {name}", f"Kd {r:.6g} {g:.6g} {b:.6g}", f"d {a:.6g}"]
    out = {f"{name}.obj": ("\n".join(lines) + "\n").encode("utf-8")}
    if piece.texture is not None:
        mtl.append(f"map_Kd {name}.png")
        out[f"{name}.png"] = piece.texture
    out[f"{name}.mtl"] = ("\n".join(mtl) + "\n").encode("utf-8")
    return out
