"""Meshes (OBJ, STL, OFF, GLB/glTF; PLY meshes come from ``ply.py``) and their sampling to a cloud.

OBJ, STL and OFF are parsed here (small formats; our own parsers check every count and do not depend
on trimesh's OFF reader, which crashes on polygon faces under numpy 2.4); glTF goes through trimesh.
Polygons are triangulated by fans. ``sample_mesh`` spreads points over the surface in proportion to
area (systematic sampling: each triangle gets the floor or ceiling of its share) with the triangle's
normal, after ``orient_components`` has made each connected component's winding enclose positive
volume, so normals point out of closed parts even when a file winds some parts inward.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from polysim.errors import PolysimError, describe
from polysim.io._common import RawMesh, check_room, fail, parse_count, parse_floats, parse_ints, triangulate_fans

#: Offset of the probe point along a sample's normal in ``buried_mask`` (fraction of the diagonal).
BURIED_PROBE = 1e-6
#: A component whose |signed volume| is below this fraction of (area · diagonal) is an open sheet.
OPEN_SHEET_TOLERANCE = 1e-6


def _parse_obj(path: Path) -> tuple[np.ndarray, list[list[int]], list[tuple[str, int]]]:
    """Vertices, polygons (0-based) and the ``o``/``g`` blocks (name, index of its first polygon)."""
    vertices: list[str] = []
    polygons: list[list[int]] = []
    blocks: list[tuple[str, int]] = []
    for number, raw in enumerate(path.read_bytes().decode("latin-1").splitlines(), start=1):
        words = raw.split("#", 1)[0].split()
        if not words:
            continue
        if words[0] == "v":
            if len(words) < 4:
                raise fail(path, f"OBJ line {number}: a vertex needs 3 coordinates")
            vertices.extend(words[1:4])
        elif words[0] == "f":
            try:
                index = [int(w.split("/", 1)[0]) for w in words[1:]]
            except ValueError:
                raise fail(path, f"OBJ line {number}: malformed face {raw.strip()!r}") from None
            count = len(vertices) // 3
            polygons.append([i - 1 if i > 0 else count + i for i in index])
        elif words[0] in ("o", "g"):
            name = " ".join(words[1:]).encode("latin-1").decode("utf-8", errors="replace")
            blocks.append((name, len(polygons)))
    points = parse_floats(path, vertices, "OBJ vertices").reshape(-1, 3)
    return points, polygons, blocks


def solid_mesh(vertices: np.ndarray, faces: np.ndarray):
    """``trimesh.Trimesh(vertices, faces, process=True)`` (duplicate vertices merged, degenerate faces
    dropped) computed in a centred unit frame: trimesh's merge rounds to absolute digits, which
    overflows int64 near 1e12 and merges a whole part into one vertex at an offset of 1e12."""
    import trimesh

    vertices = np.asarray(vertices, dtype=np.float64)
    if len(vertices) == 0:
        return trimesh.Trimesh(vertices, faces, process=True)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre, scale = 0.5 * lo + 0.5 * hi, float(np.max(0.5 * hi - 0.5 * lo)) or 1.0
    unit = trimesh.Trimesh((vertices - centre) / scale, faces, process=True)
    return trimesh.Trimesh(np.asarray(unit.vertices) * scale + centre, np.asarray(unit.faces), process=False)


def read_obj(path: Path) -> RawMesh:
    """Wavefront OBJ: ``v`` and ``f`` lines (``i``, ``i/t``, ``i/t/n``, ``i//n``, negative indices)."""
    points, polygons, _ = _parse_obj(path)
    return RawMesh(points, triangulate_fans(path, polygons, len(points)), {"format": "obj"})


def read_obj_objects(path: Path) -> list[tuple[str, RawMesh]]:
    """One mesh per ``o``/``g`` block of an OBJ file, named by it (faces before the first block are
    named after the file; blocks without faces are dropped). Each keeps every vertex of the file."""
    points, polygons, blocks = _parse_obj(path)
    starts = [(path.stem, 0), *blocks]
    objects = []
    for i, (name, start) in enumerate(starts):
        end = starts[i + 1][1] if i + 1 < len(starts) else len(polygons)
        if end > start:
            faces = triangulate_fans(path, polygons[start:end], len(points))
            objects.append((name or path.stem, RawMesh(points, faces, {"format": "obj"})))
    if not objects:
        raise fail(path, "no faces found in the OBJ file")
    return objects


def read_stl(path: Path) -> RawMesh:
    """Binary STL (84-byte header + 50 bytes per triangle) or ascii STL (``vertex x y z`` lines)."""
    data = path.read_bytes()
    if len(data) >= 84:
        declared = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if len(data) == 84 + 50 * declared:
            rows = np.frombuffer(data, [("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")], declared, 84)
            vertices = rows["v"].reshape(-1, 3).astype(np.float64)
            return RawMesh(vertices, np.arange(len(vertices)).reshape(-1, 3), {"format": "stl/binary"})
    head = data[:1024].lstrip().lower()
    if head.startswith(b"solid") and (b"facet" in data[:4096].lower() or b"endsolid" in head):
        values = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
        if len(values) % 3:
            raise fail(path, f"ascii STL has {len(values)} vertices, not a multiple of 3")
        vertices = parse_floats(path, [v for row in values for v in row], "STL vertices").reshape(-1, 3)
        return RawMesh(vertices, np.arange(len(vertices)).reshape(-1, 3), {"format": "stl/ascii"})
    if len(data) >= 84:
        declared = int(np.frombuffer(data, "<u4", 1, 80)[0])
        check_room(path, declared, "STL triangles", 50 * declared, len(data) - 84)
        raise fail(path, f"binary STL has {len(data) - 84 - 50 * declared} trailing bytes after {declared} triangles")
    raise fail(path, "not an STL file (too short for binary, no 'solid' header)")


def read_off(path: Path) -> RawMesh:
    """OFF (also COFF/NOFF/CNOFF): counts line, vertex lines, then ``k i1 .. ik [colour]`` face lines."""
    lines = [ln.split("#", 1)[0].split() for ln in path.read_bytes().decode("latin-1").splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or not re.fullmatch(r"C?N?OFF", lines[0][0]):
        raise fail(path, "not an OFF file (missing 'OFF' header)")
    counts = lines[0][1:] if len(lines[0]) > 1 else (lines[1] if len(lines) > 1 else [])
    body = lines[1:] if len(lines[0]) > 1 else lines[2:]
    if len(counts) < 2:
        raise fail(path, "malformed OFF header: expected 'vertices faces [edges]' counts")
    nv = parse_count(path, counts[0], "OFF vertex count")
    nf = parse_count(path, counts[1], "OFF face count")
    if nv + nf > len(body):
        raise fail(path, f"truncated OFF: header declares {nv} vertices and {nf} faces but only {len(body)} lines follow")
    short = next((i for i, ln in enumerate(body[:nv]) if len(ln) < 3), None)
    if short is not None:
        raise fail(path, f"OFF vertex {short} has fewer than 3 coordinates")
    vertices = parse_floats(path, [v for ln in body[:nv] for v in ln[:3]], "OFF vertices").reshape(nv, 3)
    polygons = []
    for row, words in enumerate(body[nv : nv + nf]):
        k = parse_count(path, words[0], f"OFF face {row} size")
        if len(words) < k + 1:
            raise fail(path, f"OFF face {row} declares {k} vertices but lists {len(words) - 1}")
        polygons.append(parse_ints(path, words[1 : k + 1], f"OFF face {row}"))
    return RawMesh(vertices, triangulate_fans(path, polygons, nv), {"format": "off"})


def read_gltf_scene(path: Path, data: bytes | None = None):
    """A glTF 2.0 file (``.glb`` or ``.gltf``) as a ``trimesh.Scene`` (from ``data`` instead of
    the file's bytes when given; external buffers resolve beside ``path``); one-line error when
    malformed."""
    import io

    import trimesh

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    try:
        if data is None:
            return trimesh.load_scene(str(path))
        return trimesh.load_scene(io.BytesIO(data), file_type="glb" if data[:4] == b"glTF" else "gltf",
                                  resolver=trimesh.resolvers.FilePathResolver(str(Path(path).resolve().parent)))
    except Exception as exc:  # trimesh raises many types on malformed glTF
        raise fail(path, f"cannot read glTF: {describe(exc)}") from None


def read_gltf(path: Path) -> RawMesh:
    """glTF 2.0 (``.glb`` or ``.gltf``) through trimesh: all mesh primitives with their node transforms."""
    import trimesh

    scene = read_gltf_scene(path)
    try:
        meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
    except Exception as exc:  # trimesh raises many types on malformed glTF
        raise fail(path, f"cannot read glTF: {describe(exc)}") from None
    if not meshes:
        raise fail(path, "the glTF file holds no triangle meshes")
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])
    vertices = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
    faces = np.concatenate([np.asarray(m.faces, dtype=np.int64) + o for m, o in zip(meshes, offsets)])
    return RawMesh(vertices, faces.reshape(-1, 3), {"format": "gltf", "meshes": len(meshes)})


def _weld(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces re-indexed so that bitwise-equal vertices share one index (STL stores them per face)."""
    _, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return inverse.reshape(-1)[faces]


def face_components(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) connected-component label of each face (faces sharing a welded vertex connect)."""
    welded = _weld(vertices, faces)
    n = int(welded.max()) + 1
    rows = np.repeat(welded[:, 0], 2)
    cols = welded[:, 1:].reshape(-1)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, vertex_label = connected_components(graph, directed=False)
    return vertex_label[welded[:, 0]]


def orient_components(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces with each connected component's winding flipped where it encloses negative volume.

    Components whose signed volume is negligible (open sheets) keep the file's winding.
    """
    label = face_components(vertices, faces)
    tri = vertices[faces]
    centre = np.zeros((label.max() + 1, 3))
    np.add.at(centre, label, tri.mean(axis=1))
    centre /= np.bincount(label)[:, None]
    rel = tri - centre[label][:, None, :]
    cross = np.cross(rel[:, 1] - rel[:, 0], rel[:, 2] - rel[:, 0])
    volume = np.bincount(label, np.einsum("ij,ij->i", rel[:, 0], np.cross(rel[:, 1], rel[:, 2])))
    area = np.bincount(label, 0.5 * np.linalg.norm(cross, axis=1))
    diag = np.linalg.norm(np.ptp(vertices, axis=0))
    inward = volume < -OPEN_SHEET_TOLERANCE * area * diag
    out = faces.copy()
    flip = inward[label]
    out[flip] = out[flip][:, ::-1]
    return out


def buried_mask(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(n,) True where a surface sample's outside is inside another closed component of the mesh.

    Multi-body meshes (V-HACD hull sets, CAD exports of overlapping boxes) have faces buried inside
    other bodies or pressed against them; a scan of the object would never see those, so samples
    there are not part of the object's surface. A sample is buried when the point a hair along its
    outward normal (1e-6 of the diagonal) lies inside some watertight component.
    """
    import trimesh

    label = face_components(vertices, faces)
    buried = np.zeros(len(points), dtype=bool)
    if label.max() == 0:
        return buried
    probe = points + BURIED_PROBE * np.linalg.norm(np.ptp(vertices[faces.reshape(-1)], axis=0)) * normals
    for component in range(label.max() + 1):  # one ray query per body (few bodies)
        body = trimesh.Trimesh(vertices, faces[label == component], process=True)
        if body.is_watertight and body.volume > 0:
            buried |= body.contains(probe)
    return buried


def sample_mesh(
    vertices: np.ndarray, faces: np.ndarray, n_samples: int, rng: np.random.Generator, name: str = "mesh"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n, 3), unit face normals (n, 3), face index (n,)) spread over the triangles by area.

    Systematic sampling (one random offset, evenly spaced positions along the cumulative area) gives
    each triangle the floor or ceiling of its expected share, a more even cloud than independent
    draws; positions inside each triangle are uniform. Same ``rng`` state -> same points.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        raise PolysimError(f"{name}: the mesh has no faces")
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    total = float(area.sum())
    diag = float(np.linalg.norm(np.ptp(vertices[faces.reshape(-1)], axis=0)))
    if not np.isfinite(total) or total <= 1e-14 * diag * diag or diag == 0.0:
        raise PolysimError(f"{name}: the mesh has zero surface area")
    cumulative = np.cumsum(area) / total
    positions = (np.arange(n_samples) + rng.random()) / n_samples
    chosen = np.minimum(np.searchsorted(cumulative, positions, side="right"), len(faces) - 1)
    r1, r2 = rng.random(n_samples), rng.random(n_samples)
    root = np.sqrt(r1)
    weights = np.stack([1.0 - root, root * (1.0 - r2), root * r2], axis=1)
    points = np.einsum("ij,ijk->ik", weights, tri[chosen])
    unit = cross[chosen] / np.maximum(np.linalg.norm(cross[chosen], axis=1), 1e-300)[:, None]
    return points, unit, chosen
