"""Read convex parts that came from elsewhere: OBJ objects/groups, GLB scenes, a folder of meshes,
or polysim's ``.polytopes.json`` (through the input readers of ``polysim.io``). Every reader returns Z-up ``trimesh.Trimesh`` parts, each with
``metadata["name"]``; glTF is Y-up by specification and is rotated back to Z-up."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from polysim.errors import PolysimError
from polysim.io import polytopes_json
from polysim.io.mesh import read_gltf_scene, read_obj_objects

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
        mesh = trimesh.Trimesh(raw.vertices[used], inverse.reshape(-1, 3), process=True)
        parts.append(_named(mesh, label))
    if len(parts) == 1:
        return _split_components(parts[0], parts[0].metadata["name"])
    return parts


def _collider_nodes(doc: dict) -> list[int]:
    """Indices of nodes holding collision geometry per KHR_physics_rigid_bodies / OMI_physics_body."""
    nodes = doc.get("nodes", [])
    shapes = doc.get("extensions", {}).get("OMI_physics_shape", {}).get("shapes", [])
    found: list[int] = []
    for i, node in enumerate(nodes):
        ext = node.get("extensions", {})
        geometry = ext.get("KHR_physics_rigid_bodies", {}).get("collider", {}).get("geometry", {})
        if "node" in geometry:
            found.append(int(geometry["node"]))
            continue
        shape = ext.get("OMI_physics_body", {}).get("collider", {}).get("shape")
        if shape is not None and 0 <= shape < len(shapes) and shapes[shape].get("type") == "convex":
            if "mesh" in node:
                found.append(i)
    return sorted(set(found))


def read_gltf_parts(path: Path) -> list[trimesh.Trimesh]:
    """Collider nodes of a glTF/GLB (every mesh node when it declares no colliders), Z-up."""
    from .gltf import Z_UP_TO_Y_UP, read_glb_json

    data = Path(path).read_bytes()
    try:
        doc = read_glb_json(data) if data[:4] == b"glTF" else json.loads(data)
    except Exception as exc:
        raise PolysimError(f"{path}: cannot read glTF ({exc.__class__.__name__})") from exc
    scene = read_gltf_scene(Path(path))
    names = [doc["nodes"][i].get("name", f"node{i}") for i in _collider_nodes(doc)]
    if not names:
        names = [n for n in scene.graph.nodes_geometry]
    parts = []
    for node in names:
        if node not in scene.graph.nodes_geometry:
            raise PolysimError(f"{path}: collider node {node!r} has no mesh")
        transform, geom = scene.graph[node]
        mesh = scene.geometry[geom].copy()
        mesh.apply_transform(transform)
        mesh = trimesh.Trimesh(mesh.vertices @ Z_UP_TO_Y_UP, mesh.faces, process=True)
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
            raise PolysimError(f"{path}: cannot read mesh ({exc.__class__.__name__})") from exc
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise PolysimError(f"{path}: no triangles in mesh file")
        return _split_components(mesh, path.stem)
    raise PolysimError(f"{path}: unsupported parts format {suffix!r} (use OBJ, STL, PLY, OFF, GLB, "
                       ".polytopes.json or a folder)")
