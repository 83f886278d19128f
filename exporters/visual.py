"""The visual of an exported object, apart from its collision parts.

A mesh input keeps its own look: every mesh of the file (OBJ+MTL, glTF, ...), in the input's frame,
with its colour, texture coordinates and texture image. Anything else gets the boolean union of
the convex parts as one mesh, so overlapping parts show no shared faces (no z-fighting).
"""

from __future__ import annotations

import hashlib
import io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from polysim.errors import PolysimError

from .files import safe_name
from polysim.geometry.mass import hull_union_mesh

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
    union = hull_union_mesh(parts)
    return (VisualPiece("union", np.asarray(union.vertices, float), np.asarray(union.faces, np.int64)),)


def _png(image) -> bytes:
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=False)
    return out.getvalue()


def _material(mesh: trimesh.Trimesh, encoded: dict) -> tuple[np.ndarray | None, tuple, bytes | None]:
    """(uv, rgba, PNG texture) of a trimesh visual; untextured meshes give their main colour.
    ``encoded`` caches PNG bytes per image (pieces of one file often share one texture)."""
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        material = visual.material
        if isinstance(material, trimesh.visual.material.PBRMaterial):
            color = material.baseColorFactor
            image = material.baseColorTexture
        else:
            color, image = getattr(material, "diffuse", None), getattr(material, "image", None)
        rgba = GREY if color is None else tuple(float(c) / 255.0 for c in color)
        uv = None if visual.uv is None or len(visual.uv) != len(mesh.vertices) else np.asarray(visual.uv, float)
        if image is None or uv is None:
            return uv, rgba, None
        key = hashlib.sha256(image.tobytes() + repr((image.mode, image.size)).encode()).digest()
        if key not in encoded:
            encoded[key] = _png(image)
        return uv, rgba, encoded[key]
    try:
        rgba = tuple(float(c) / 255.0 for c in visual.main_color)
    except Exception:  # trimesh has no colour for it: grey
        rgba = GREY
    return None, rgba, None


def _obj_labels(path: Path) -> list[str]:
    """The ``o``/``g`` names of an OBJ file in file order (trimesh renames split objects)."""
    from polysim.io.mesh import read_obj_objects

    try:
        return [label for label, _ in read_obj_objects(path)]
    except PolysimError:
        return []


def load_visual(path, scale: float = 1.0) -> tuple[VisualPiece, ...]:
    """Every mesh of ``path`` with its material, in file order, scaled by ``scale`` (metres per
    unit); OBJ objects keep their ``o``/``g`` names."""
    path = Path(path)
    logging.getLogger("trimesh").setLevel(logging.ERROR)
    if not path.is_file():
        raise PolysimError(f"{path}: no such visual mesh")
    obj = path.suffix.lower() == ".obj"
    try:
        scene = trimesh.load(str(path), force="scene", process=False,
                             **({"split_object": True, "group_material": False} if obj else {}))
        nodes = {geom: (name, transform) for name, (transform, geom) in
                 ((n, scene.graph[n]) for n in scene.graph.nodes_geometry)}
        meshes = [(nodes[geom][0], mesh.copy(), nodes[geom][1]) for geom, mesh in scene.geometry.items()
                  if geom in nodes]
    except Exception as exc:  # trimesh raises many types on malformed files
        raise PolysimError(f"{path}: cannot read the visual mesh ({type(exc).__name__})") from None
    labels = _obj_labels(path) if obj else []
    if len(labels) != len(meshes):
        labels = [name for name, _, _ in meshes]
    pieces, seen, encoded = [], set(), {}
    for label, (_, mesh, transform) in zip(labels, meshes):
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        mesh.apply_transform(transform)
        uv, rgba, texture = _material(mesh, encoded)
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


def texture_names(base: str, pieces: Sequence[VisualPiece]) -> list[str | None]:
    """One texture asset name per piece (None when untextured); equal images share one name,
    ``<base>_texNN``."""
    names: dict[bytes, str] = {}
    for piece in pieces:
        if piece.texture is not None and piece.texture not in names:
            names[piece.texture] = f"{base}_tex{len(names):02d}"
    return [None if p.texture is None else names[p.texture] for p in pieces]


def obj_files(name: str, piece: VisualPiece, texture: str | None) -> dict[str, bytes]:
    """``<name>.obj`` and ``<name>.mtl`` (its material, ``map_Kd <texture>.png`` when textured):
    the files of one piece, deterministic text with 9 significant digits."""
    lines = ["# polysim visual", f"mtllib {name}.mtl", f"o {safe_name(piece.label)}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in piece.vertices]
    faces = piece.faces + 1
    lines.append(f"usemtl {name}")
    if piece.uv is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in piece.uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in faces]
    r, g, b, a = piece.rgba
    mtl = [f"newmtl {name}", f"Kd {r:.6g} {g:.6g} {b:.6g}", f"d {a:.6g}"]
    if texture is not None:
        mtl.append(f"map_Kd {texture}.png")
    return {f"{name}.obj": ("\n".join(lines) + "\n").encode("utf-8"),
            f"{name}.mtl": ("\n".join(mtl) + "\n").encode("utf-8")}
