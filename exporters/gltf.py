"""glTF 2.0 binary (.glb) collision sets with the physics extensions engines read.

Layout: one root node (the rigid body: ``motion`` of KHR_physics_rigid_bodies and OMI_physics_body
with the union's mass, centre of mass and principal inertia). Its children are one collider node
per convex part: ``KHR_physics_rigid_bodies.collider.geometry = {node: <hull node>, convexHull:
true}``, the hull node holding the part's mesh outside the scene hierarchy (so viewers do not draw
it, as the extension allows), and ``OMI_physics_body.collider.shape`` -> an ``OMI_physics_shape``
shape of ``type: "convex"``; then the visual pieces with their materials and textures, the only
meshes a viewer renders. glTF is Y-up, so Z-up parts are rotated (x, y, z) -> (x, z, -y). With
``ucx`` the collider nodes are named ``UCX_<name>_NN`` and carry their meshes in the scene, beside
a render node ``<name>`` holding the visual, as Unreal's importer expects.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
import numpy as np
import trimesh

from .common import Prepared
from .files import atomic_write
from .options import ExportOptions

# Z-up (MuJoCo, URDF) to glTF's Y-up: x stays, up (z) becomes y, y becomes -z.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
EXTENSIONS = ["KHR_physics_rigid_bodies", "OMI_physics_body", "OMI_physics_shape"]
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _UNSIGNED_INT = 5126, 5125


#: The .glb embeds its meshes and textures: no shared files.
PART_FILES = False
TEXTURE_FILES = False


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The file :func:`write` makes for the safe name ``base``."""
    return [Path(outdir) / f"{base}.glb"]


def _quat_xyzw(rot: np.ndarray) -> list[float]:
    """Unit quaternion (glTF order x, y, z, w) of a proper rotation matrix."""
    w, x, y, z = trimesh.transformations.quaternion_from_matrix(np.vstack([
        np.hstack([rot, np.zeros((3, 1))]), [0.0, 0.0, 0.0, 1.0]]))
    q = np.array([x, y, z, w])
    q = q / np.linalg.norm(q)
    return [float(v) for v in (q if q[3] >= 0 else -q)]


class _Buffer:
    """Accumulates 4-byte-aligned buffer views and their accessors."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, raw: bytes, target: int | None = None) -> int:
        """A buffer view over ``raw``; its index."""
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        self.views.append(view if target is None else {**view, "target": target})
        self.data += raw + b"\0" * (-len(raw) % 4)
        return len(self.views) - 1

    def add(self, array: np.ndarray, target: int, accessor: dict) -> int:
        self.accessors.append({"bufferView": self.view(array.tobytes(), target), **accessor})
        return len(self.accessors) - 1

    def mesh(self, vertices: np.ndarray, faces: np.ndarray, name: str, uv: np.ndarray | None = None,
             material: int | None = None) -> dict:
        pos = np.ascontiguousarray(vertices, dtype="<f4")
        idx = np.ascontiguousarray(faces.ravel(), dtype="<u4")
        attributes = {"POSITION": self.add(pos, _ARRAY_BUFFER, {
            "componentType": _FLOAT, "count": len(pos), "type": "VEC3",
            "min": [float(v) for v in pos.min(axis=0)], "max": [float(v) for v in pos.max(axis=0)]})}
        if uv is not None:  # glTF puts the texture origin top left, OBJ (and trimesh) bottom left
            st = np.ascontiguousarray(np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]), dtype="<f4")
            attributes["TEXCOORD_0"] = self.add(st, _ARRAY_BUFFER, {
                "componentType": _FLOAT, "count": len(st), "type": "VEC2"})
        i = self.add(idx, _ELEMENT_ARRAY_BUFFER, {
            "componentType": _UNSIGNED_INT, "count": len(idx), "type": "SCALAR"})
        primitive = {"attributes": attributes, "indices": i, "mode": 4}
        return {"name": name, "primitives": [primitive if material is None else {**primitive, "material": material}]}


def _materials(prep: Prepared, buf: _Buffer) -> dict:
    """``materials``, ``textures``, ``images`` and ``samplers`` of the visual pieces (one material
    per piece, equal textures stored once)."""
    materials, textures, images = [], [], []
    index: dict[bytes, int] = {}
    for name, piece in zip(prep.visual_names, prep.visual):
        pbr = {"baseColorFactor": [float(c) for c in piece.rgba], "metallicFactor": 0.0, "roughnessFactor": 1.0}
        if piece.texture is not None and piece.uv is not None:
            if piece.texture not in index:
                images.append({"bufferView": buf.view(piece.texture), "mimeType": "image/png"})
                textures.append({"sampler": 0, "source": len(images) - 1})
                index[piece.texture] = len(textures) - 1
            pbr["baseColorTexture"] = {"index": index[piece.texture]}
        material = {"name": name, "pbrMetallicRoughness": pbr}
        materials.append(material if piece.rgba[3] >= 1.0 else {**material, "alphaMode": "BLEND"})
    out: dict = {"materials": materials}
    if textures:
        out.update(textures=textures, images=images, samplers=[{}])
    return out


def gltf_document(prep: Prepared, options: ExportOptions) -> tuple[dict, bytes]:
    """The glTF JSON tree and its binary buffer."""
    buf = _Buffer()
    rot = Z_UP_TO_Y_UP
    meshes, nodes, shapes = [], [], []
    m = prep.mass
    moments, axes = m.principal()
    friction = float(options.friction[0])
    motion = {"mass": m.mass, "centerOfMass": [float(v) for v in rot @ m.com],
              "inertiaDiagonal": [float(v) for v in moments],
              "inertiaOrientation": _quat_xyzw(rot @ axes)}
    root = {"name": prep.title, "children": [], "extensions": {
        "KHR_physics_rigid_bodies": {"motion": dict(motion)},
        "OMI_physics_body": {"motion": {"type": "dynamic", **motion}}}}
    nodes.append(root)
    materials = _materials(prep, buf)
    visual = [{"name": name, "mesh": None} for name in prep.visual_names]
    group = options.ucx and len(visual) > 1  # Unreal pairs UCX_<name>_NN with the render mesh <name>
    if options.ucx and not group:
        visual[0]["name"] = prep.base
    first_hull = 1 + len(prep.parts) + group + len(visual)  # the hull nodes come last (not ucx)
    for i, (part, name) in enumerate(zip(prep.parts, prep.names)):
        node_name = f"UCX_{prep.base}_{i:02d}" if options.ucx else name
        meshes.append(buf.mesh(part.vertices @ rot.T, part.faces, node_name))
        shapes.append({"type": "convex", "convex": {"mesh": len(meshes) - 1}})
        node = {"name": node_name, "mesh": len(meshes) - 1} if options.ucx else {"name": node_name}
        hull = len(nodes) if options.ucx else first_hull + i
        nodes.append({**node, "extensions": {
            "KHR_physics_rigid_bodies": {"collider": {
                "geometry": {"node": hull, "convexHull": True}, "physicsMaterial": 0}},
            "OMI_physics_body": {"collider": {"shape": len(shapes) - 1}}}})
        root["children"].append(len(nodes) - 1)
    for material, (node, piece) in enumerate(zip(visual, prep.visual)):
        meshes.append(buf.mesh(piece.vertices @ rot.T, piece.faces, node["name"], piece.uv, material))
        node["mesh"] = len(meshes) - 1
    if group:
        nodes.append({"name": prep.base, "children": list(range(len(nodes) + 1, len(nodes) + 1 + len(visual)))})
        root["children"].append(len(nodes) - 1)
    else:
        root["children"] += list(range(len(nodes), len(nodes) + len(visual)))
    nodes += visual
    if not options.ucx:
        nodes += [{"name": f"{name}_hull", "mesh": k} for k, name in enumerate(prep.names)]  # meshes 0..P-1
    doc = {
        "asset": {"version": "2.0", "generator": "polysim exporters"},
        "extensionsUsed": list(EXTENSIONS),
        "extensions": {
            "KHR_physics_rigid_bodies": {"physicsMaterials": [
                {"staticFriction": friction, "dynamicFriction": friction, "restitution": 0.0}]},
            "OMI_physics_shape": {"shapes": shapes},
        },
        "scene": 0,
        "scenes": [{"name": prep.title, "nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        **materials,
        "accessors": buf.accessors,
        "bufferViews": buf.views,
        "buffers": [{"byteLength": len(buf.data)}],
    }
    return doc, bytes(buf.data)


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    """Pack a glTF JSON tree and its buffer as GLB (12-byte header, JSON chunk, BIN chunk)."""
    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary = binary + b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([
        struct.pack("<4sII", b"glTF", 2, total),
        struct.pack("<I4s", len(text), b"JSON"), text,
        struct.pack("<I4s", len(binary), b"BIN\0"), binary,
    ])


def read_glb_json(data: bytes) -> dict:
    """The JSON chunk of a GLB file (for readers and tests)."""
    magic, version, _ = struct.unpack_from("<4sII", data, 0)
    length, kind = struct.unpack_from("<I4s", data, 12)
    if magic != b"glTF" or kind != b"JSON":
        raise ValueError("not a GLB file")
    return json.loads(data[20:20 + length].decode("utf-8"))


def replace_glb_json(data: bytes, doc: dict) -> bytes:
    """GLB ``data`` with its JSON chunk replaced by ``doc`` and every other chunk kept as it is."""
    length, _ = struct.unpack_from("<I4s", data, 12)
    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    rest = data[20 + length:]
    return b"".join([struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(rest)),
                     struct.pack("<I4s", len(text), b"JSON"), text, rest])


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.glb``; returns ``{"gltf": path}``."""
    path = Path(outdir) / f"{prep.base}.glb"
    atomic_write(path, glb_bytes(*gltf_document(prep, options)))
    return {"gltf": path}
