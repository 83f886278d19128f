"""Read convex parts that came from elsewhere: OBJ objects/groups, GLB scenes, a folder of meshes,
or polysim's ``.polytopes.json`` (through the input readers of ``polysim.io``). Every reader returns Z-up ``trimesh.Trimesh`` parts, each with
``metadata["name"]``; glTF is Y-up by specification and is rotated back to Z-up."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from polysim.errors import PolysimError, describe
from polysim.io import polytopes_json
from polysim.io.mesh import read_gltf_scene, read_obj_objects, solid_mesh

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")


def _named(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    mesh.metadata["name"] = name
    return mesh


def _split_components(mesh: trimesh.Trimesh, name: str) -> list[trimesh.Trimesh]:
    """A mesh without object structure: one part per connected component (V-HACD style files)."""
    pieces = mesh.split(only_watertight=False) if mesh.body_count > 1 else [mesh]
    if len(pieces) == 1:
        return [_named(mesh, name)]
    return [_named(p, f"{name}_{i:02d}") for i, p in enumerate(pieces)]


def read_obj_parts(path: Path) -> list[trimesh.Trimesh]:
    """One part per ``o``/``g`` block of an OBJ file (``polysim.io.mesh``'s reader: ``v/vt/vn``,
    negative indices, polygons). Vertices shared through texture/normal seams are merged by position."""
    parts = []
    for label, raw in read_obj_objects(Path(path)):
        used, inverse = np.unique(raw.faces, return_inverse=True)
        if not np.all(np.isfinite(raw.vertices[used])):  # before trimesh, which would drop them silently
            raise PolysimError(f"{path}: object {label!r} has vertices with NaN or infinite coordinates")
        mesh = solid_mesh(raw.vertices[used], inverse.reshape(-1, 3))
        parts.append(_named(mesh, label))
    if len(parts) == 1:
        return _split_components(parts[0], parts[0].metadata["name"])
    return parts


def _field(path: Path, obj: dict, key: str, kind: type, where: str):
    """``obj[key]`` when it is a ``kind`` (an empty one when absent), else a one-line error."""
    value = obj.get(key, kind())
    if not isinstance(value, kind):
        raise PolysimError(f"{path}: glTF {where}{key!r} is a {type(value).__name__}, not a "
                           f"{'JSON object' if kind is dict else 'list'}")
    return value


def _index(path: Path, value, count: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < count:
        raise PolysimError(f"{path}: glTF {what} {value!r} is not an index from 0 to {count - 1}")
    return value


def _collider_nodes(doc: dict, path: Path = Path("glTF")) -> list[tuple[int, int]]:
    """(collider node, node holding its mesh) per KHR_physics_rigid_bodies / OMI_physics_body;
    malformed metadata (wrong types, indices out of range) is a one-line ``PolysimError``."""
    if not isinstance(doc, dict):
        raise PolysimError(f"{path}: glTF JSON is a {type(doc).__name__}, not an object")
    nodes = _field(path, doc, "nodes", list, "")
    omi = _field(path, _field(path, doc, "extensions", dict, ""), "OMI_physics_shape", dict, "extensions.")
    shapes = _field(path, omi, "shapes", list, "OMI_physics_shape.")
    found: list[int] = []
    for i, node in enumerate(nodes):
        if not isinstance(node, dict):
            raise PolysimError(f"{path}: glTF node {i} is a {type(node).__name__}, not a JSON object")
        where = f"node {i} "
        ext = _field(path, node, "extensions", dict, where)
        body = _field(path, ext, "KHR_physics_rigid_bodies", dict, where)
        geometry = _field(path, _field(path, body, "collider", dict, where), "geometry", dict, where)
        if "node" in geometry:
            found.append((i, _index(path, geometry["node"], len(nodes), f"node {i}: collider geometry node")))
            continue
        omi_body = _field(path, ext, "OMI_physics_body", dict, where)
        shape = _field(path, omi_body, "collider", dict, where).get("shape")
        if shape is not None:
            entry = shapes[_index(path, shape, len(shapes), f"node {i}: collider shape")]
            if not isinstance(entry, dict):
                raise PolysimError(f"{path}: glTF OMI_physics_shape shape {shape} is not a JSON object")
            if entry.get("type") != "convex":
                continue
            if "mesh" in node:
                found.append((i, i))
                continue
            mesh = _field(path, entry, "convex", dict, f"OMI_physics_shape shape {shape} ").get("mesh")
            holders = [k for k, other in enumerate(nodes) if isinstance(other, dict) and other.get("mesh") == mesh]
            if not holders:
                raise PolysimError(f"{path}: glTF node {i}: collider shape {shape}: no node holds mesh {mesh!r}")
            found.append((i, holders[0]))
    return sorted(set(found))


def _in_scene(doc: dict) -> set[int]:
    """The nodes of the default scene's hierarchy."""
    scenes = doc.get("scenes") or [{}]
    scene = scenes[doc.get("scene", 0)] if isinstance(doc.get("scene", 0), int) and doc.get("scene", 0) < len(scenes) else {}
    todo, seen = list(scene.get("nodes", [])), set()
    while todo:
        i = todo.pop()
        if isinstance(i, int) and 0 <= i < len(doc["nodes"]) and i not in seen:
            seen.add(i)
            todo += doc["nodes"][i].get("children", [])
    return seen


def _hulls_in_scene(doc: dict, pairs: list[tuple[int, int]]) -> tuple[dict, list[int]]:
    """A copy of ``doc`` in which a collider's mesh node outside the scene (the extension allows it:
    viewers then do not draw it) becomes a child of its collider node, so a scene reader places it
    in the collider's frame; the nodes to read the parts from."""
    doc = {**doc, "nodes": [dict(n) for n in doc["nodes"]]}
    inside, nodes, moved = _in_scene(doc), [], {}
    for collider, hull in pairs:
        if hull in inside or collider not in inside:
            nodes.append(hull)
            continue
        if hull not in moved:
            original = doc["nodes"][hull]
            doc["nodes"].append({k: v for k, v in original.items() if k in ("name", "mesh")})
            original["name"] = f"{original.get('name', hull)}#outside"  # the copy keeps the name
            moved[hull] = len(doc["nodes"]) - 1
        node = doc["nodes"][collider]
        node["children"] = list(node.get("children", [])) + [moved[hull]]
        nodes.append(moved[hull])
    return doc, nodes


def read_gltf_parts(path: Path) -> list[trimesh.Trimesh]:
    """Collider nodes of a glTF/GLB (every mesh node when it declares no colliders), Z-up."""
    from .gltf import Z_UP_TO_Y_UP, read_glb_json, replace_glb_json

    data = Path(path).read_bytes()
    try:
        doc = read_glb_json(data) if data[:4] == b"glTF" else json.loads(data)
    except Exception as exc:
        raise PolysimError(f"{path}: cannot read glTF: {describe(exc)}") from exc
    pairs = _collider_nodes(doc, path)  # checked first
    moved, hulls = _hulls_in_scene(doc, pairs)
    names = [str(moved["nodes"][i].get("name", f"node{i}")) for i in hulls]
    if len(moved["nodes"]) > len(doc["nodes"]):  # read the copy with every hull in the scene
        data = replace_glb_json(data, moved) if data[:4] == b"glTF" else json.dumps(moved).encode()
    scene = read_gltf_scene(Path(path), data)
    if not names:
        names = [n for n in scene.graph.nodes_geometry]
    parts = []
    for node in names:
        if node not in scene.graph.nodes_geometry:
            raise PolysimError(f"{path}: collider node {node!r} has no mesh")
        try:  # trimesh reads buffers lazily: a lying accessor surfaces only here
            transform, geom = scene.graph[node]
            source = scene.geometry[geom]
            vertices = np.asarray(source.vertices, dtype=np.float64)
            faces = np.asarray(source.faces, dtype=np.int64).reshape(-1, 3)
            if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
                raise PolysimError(f"{path}: collider node {node!r}: face index out of range "
                                   f"({len(vertices)} vertices)")
            moved = vertices @ np.asarray(transform, dtype=np.float64)[:3, :3].T + np.asarray(transform)[:3, 3]
            if not np.all(np.isfinite(moved)):
                raise PolysimError(f"{path}: collider node {node!r} has NaN or infinite coordinates")
            mesh = solid_mesh(moved @ Z_UP_TO_Y_UP, faces)
        except PolysimError:
            raise
        except Exception as exc:
            raise PolysimError(f"{path}: cannot read glTF node {node!r}: {describe(exc)}") from exc
        parts.append(_named(mesh, node))
    if not parts:
        raise PolysimError(f"{path}: no meshes in glTF file")
    return parts


def read_parts(path) -> list[trimesh.Trimesh]:
    """Convex parts from a file or folder (see module doc). Raises ``PolysimError`` on bad input."""
    path = Path(path)
    if not path.exists():
        raise PolysimError(f"{path}: no such file or folder")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        if not files:
            raise PolysimError(f"{path}: folder holds no mesh files ({', '.join(MESH_SUFFIXES)})")
        return [part for f in files for part in read_parts(f)]
    return _checked(path, _read_file(path))


#: Largest coordinate a part may have (the readers' own bound; larger ones overflow hull volumes).
MAX_COORDINATE = polytopes_json.MAX_COORDINATE


def _checked(path: Path, parts: list[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Every part of ``path`` with finite vertices and at least 4 faces (a solid), else an error
    naming the file and the part."""
    for part in parts:
        label = part.metadata.get("name", "part")
        vertices = np.asarray(part.vertices)
        if not np.all(np.isfinite(vertices)):
            raise PolysimError(f"{path}: part {label!r} has NaN or infinite vertex coordinates")
        if vertices.size and np.abs(vertices).max() > MAX_COORDINATE:
            raise PolysimError(f"{path}: part {label!r} has coordinates beyond ±{MAX_COORDINATE:g}")
        if len(part.faces) < 4:
            raise PolysimError(f"{path}: part {label!r} has {len(part.faces)} triangle(s); a solid needs at least 4")
        part.metadata["source"] = str(path)
    return parts


def _read_file(path: Path) -> list[trimesh.Trimesh]:
    suffix = path.suffix.lower()
    if path.name.lower().endswith(polytopes_json.SUFFIX):
        return polytopes_json.read_meshes(path)
    if suffix == ".obj":
        return read_obj_parts(path)
    if suffix in (".glb", ".gltf"):
        return read_gltf_parts(path)
    if suffix in MESH_SUFFIXES:
        try:
            mesh = trimesh.load(str(path), force="mesh", process=True)
        except Exception as exc:
            raise PolysimError(f"{path}: cannot read mesh: {describe(exc)}") from exc
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise PolysimError(f"{path}: no triangles in mesh file")
        return _split_components(mesh, path.stem)
    raise PolysimError(f"{path}: unsupported parts format {suffix!r} (use OBJ, STL, PLY, OFF, GLB, "
                       ".polytopes.json or a folder)")
