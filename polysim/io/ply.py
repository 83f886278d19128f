"""PLY (ascii, binary little- and big-endian): vertices with optional normals, optional faces.

Our own parser rather than trimesh's, so that every declared count is checked against the bytes
that follow before anything is allocated (a lying header gives a clear error, never a huge
allocation), and so that point clouds with extra properties (rgb, alpha, quality...) load as clouds.
A PLY whose face element is non-empty is a mesh and is returned as ``RawMesh`` (sampled by ``load``).
"""

from __future__ import annotations

from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import numpy as np

from polysim.io._common import RawCloud, RawMesh, atomic_write, check_room, fail, parse_count, parse_floats, parse_ints, triangulate_fans

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_FACE_LISTS = ("vertex_indices", "vertex_index")
#: The header must end within this many bytes (real headers are a few hundred bytes).
_MAX_HEADER = 1 << 20


@dataclass(frozen=True)
class _Property:
    name: str
    dtype: str  # numpy type code without byte order
    count_dtype: str | None = None  # set for list properties


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    properties: tuple[_Property, ...]

    @property
    def has_lists(self) -> bool:
        return any(p.count_dtype for p in self.properties)

    def names(self) -> list[str]:
        return [p.name for p in self.properties]


def _parse_header(path: Path, data: bytes) -> tuple[str, list[_Element], int]:
    """(format, elements, offset of the body) from the header, or a clear error."""
    if not data.startswith(b"ply"):
        raise fail(path, "not a PLY file (missing 'ply' magic)")
    end = data.find(b"\nend_header", 0, _MAX_HEADER) + 1
    if end <= 0:
        raise fail(path, "malformed PLY header: no 'end_header' line")
    body = end + len(b"end_header")
    body += 2 if data[body : body + 2] == b"\r\n" else 1 if data[body : body + 1] == b"\n" else 0
    if body < len(data) and data[body - 1 : body] not in (b"\n",):
        raise fail(path, "malformed PLY header: 'end_header' is not followed by a line break")
    lines = data[:end].decode("latin-1").splitlines()[1:]
    fmt = None
    declared: list[tuple[str, int, list[_Property]]] = []
    for raw in lines:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in _FORMATS:
                raise fail(path, f"malformed PLY header: unknown format line {raw.strip()!r}")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3:
                raise fail(path, f"malformed PLY header: bad element line {raw.strip()!r}")
            declared.append((words[1], parse_count(path, words[2], f"element {words[1]} count"), []))
        elif key == "property":
            if not declared:
                raise fail(path, "malformed PLY header: property before any element")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _TYPES or words[3] not in _TYPES:
                    raise fail(path, f"malformed PLY header: unknown list types in {raw.strip()!r}")
                declared[-1][2].append(_Property(words[4], _TYPES[words[3]], _TYPES[words[2]]))
            elif len(words) == 3 and words[1] in _TYPES:
                declared[-1][2].append(_Property(words[2], _TYPES[words[1]]))
            else:
                raise fail(path, f"malformed PLY header: bad property line {raw.strip()!r}")
        else:
            raise fail(path, f"malformed PLY header: unexpected line {raw.strip()!r}")
    if fmt is None:
        raise fail(path, "malformed PLY header: no format line")
    elements = [_Element(name, count, tuple(props)) for name, count, props in declared]
    return fmt, elements, body


def read_ply(path: Path) -> RawCloud | RawMesh:
    """Read a PLY file; a non-empty face element makes it a mesh."""
    data = path.read_bytes()
    fmt, elements, offset = _parse_header(path, data)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise fail(path, "PLY has no vertex element")
    vertex = elements[names.index("vertex")]
    for axis in "xyz":
        if axis not in vertex.names():
            raise fail(path, f"PLY vertex element has no '{axis}' property")
    if vertex.has_lists:
        raise fail(path, "PLY vertex element with list properties is not supported")
    face = elements[names.index("face")] if "face" in names else None
    if face is not None and face.count and not any(p.name in _FACE_LISTS for p in face.properties):
        raise fail(path, "PLY face element has no vertex_indices list")
    wanted = {"vertex"} | ({"face"} if face is not None and face.count else set())
    if _FORMATS[fmt] is None:
        tables = _read_ascii(path, data[offset:], elements, wanted)
    else:
        tables = _read_binary(path, data, offset, elements, wanted, _FORMATS[fmt])
    columns = tables["vertex"]
    points = np.column_stack([columns[a] for a in "xyz"]).astype(np.float64)
    normals = None
    for triple in _NORMAL_NAMES:
        if all(t in columns for t in triple):
            normals = np.column_stack([columns[t] for t in triple]).astype(np.float64)
    meta = {"format": f"ply/{fmt}", "extra_properties": [n for n in vertex.names() if n not in "xyz"]}
    if "face" in tables:
        faces = triangulate_fans(path, tables["face"], len(points))
        return RawMesh(points, faces, meta)
    return RawCloud(points, normals, meta=meta)


def _read_ascii(path: Path, body: bytes, elements: list[_Element], wanted: set[str]) -> dict:
    """Element tables from an ascii body: scalar elements as column dicts, faces as index lists."""
    lines = [ln for ln in body.decode("latin-1").splitlines() if ln.strip()]
    needed = 0
    for element in elements:
        needed += element.count
        if element.name in wanted and needed > len(lines):
            raise fail(path, f"truncated PLY: header declares {element.count} {element.name} rows "
                       f"but only {len(lines) - needed + element.count} data lines follow")  # fmt: skip
    tables: dict = {}
    start = 0
    for element in elements:
        block = lines[start : start + element.count]
        start += element.count
        if element.name not in wanted:
            continue
        if element.name == "vertex":
            width = len(element.properties)
            tokens = " ".join(block).split()
            if len(tokens) != width * element.count:
                row = next(i for i, ln in enumerate(block) if len(ln.split()) != width)
                raise fail(path, f"PLY vertex row {row} has {len(block[row].split())} values, expected {width}")
            values = parse_floats(path, tokens, "PLY vertex data").reshape(element.count, width)
            tables["vertex"] = {p.name: values[:, i] for i, p in enumerate(element.properties)}
        else:
            tables["face"] = _ascii_faces(path, element, block)
    return tables


def _ascii_faces(path: Path, element: _Element, block: list[str]) -> list[np.ndarray]:
    """Vertex-index lists of ascii face rows (the list is located among the face's properties)."""
    position = next(i for i, p in enumerate(element.properties) if p.name in _FACE_LISTS)
    if any(p.count_dtype for p in element.properties[:position]):
        raise fail(path, "PLY face element with a list before vertex_indices is not supported")
    polygons = []
    for row, line in enumerate(block):
        tokens = line.split()
        if len(tokens) <= position:
            raise fail(path, f"PLY face row {row} is too short")
        n = parse_ints(path, tokens[position : position + 1], f"PLY face row {row}")[0]
        if n < 0 or len(tokens) < position + 1 + n:
            raise fail(path, f"PLY face row {row} declares {n} indices but has {len(tokens) - position - 1}")
        polygons.append(parse_ints(path, tokens[position + 1 : position + 1 + n], f"PLY face row {row}"))
    return polygons


def _read_binary(path: Path, data: bytes, offset: int, elements: list[_Element], wanted: set[str], order: str) -> dict:
    """Element tables from a binary body; each element's byte size is checked before it is viewed."""
    tables: dict = {}
    for element in elements:
        if not wanted - set(tables):
            break
        if not element.has_lists:
            dtype = np.dtype([(p.name, order + p.dtype) for p in element.properties])
            size = dtype.itemsize * element.count
            check_room(path, element.count, f"PLY {element.name} rows", size, len(data) - offset)
            if element.name in wanted:
                table = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
                tables[element.name] = {p.name: table[p.name] for p in element.properties}
            offset += size
        else:
            polygons, offset = _binary_lists(path, data, offset, element, order)
            if element.name in wanted:
                tables[element.name] = polygons
    return tables


def _binary_lists(path: Path, data: bytes, offset: int, element: _Element, order: str) -> tuple:
    """The vertex-index lists of a binary element with list properties, and the offset after it.

    Fast path: every row has the first row's list length (all triangles, or all quads), so the whole
    element is one structured view. Otherwise rows are walked one by one (mixed polygons are rare).
    """
    if element.count == 0:
        return np.zeros((0, 3), dtype=np.int64), offset
    target = next((p.name for p in element.properties if p.name in _FACE_LISTS), None)
    lengths = _first_row_lengths(path, data, offset, element, order)
    fields = []
    for p, n in zip(element.properties, lengths):
        if p.count_dtype:
            fields.append((p.name + "#n", order + p.count_dtype))
            fields.append((p.name, order + p.dtype, (n,)))
        else:
            fields.append((p.name, order + p.dtype))
    dtype = np.dtype(fields)
    if dtype.itemsize * element.count <= len(data) - offset:
        table = np.frombuffer(data, dtype=dtype, count=element.count, offset=offset)
        if all(np.all(table[p.name + "#n"] == n) for p, n in zip(element.properties, lengths) if p.count_dtype):
            polygons = table[target].reshape(element.count, -1).astype(np.int64) if target else None
            return polygons, offset + dtype.itemsize * element.count
    polygons = []
    # Each row takes at least one byte, so this loop ends after at most len(data) steps.
    for row in range(element.count):
        for p in element.properties:
            if p.count_dtype:
                cdt, idt = np.dtype(order + p.count_dtype), np.dtype(order + p.dtype)
                check_room(path, element.count, f"PLY {element.name} rows", offset + cdt.itemsize, len(data))
                n = int(np.frombuffer(data, cdt, 1, offset)[0])
                offset += cdt.itemsize
                if n < 0:
                    raise fail(path, f"PLY {element.name} row {row} has a negative list length")
                check_room(path, element.count, f"PLY {element.name} rows", offset + n * idt.itemsize, len(data))
                if p.name == target:
                    polygons.append(np.frombuffer(data, idt, n, offset).astype(np.int64))
                offset += n * idt.itemsize
            else:
                size = np.dtype(p.dtype).itemsize
                check_room(path, element.count, f"PLY {element.name} rows", offset + size, len(data))
                offset += size
    return polygons, offset


def _first_row_lengths(path: Path, data: bytes, offset: int, element: _Element, order: str) -> list[int]:
    """List lengths of the element's first row (0 for scalar properties)."""
    lengths = []
    for p in element.properties:
        if p.count_dtype:
            cdt = np.dtype(order + p.count_dtype)
            check_room(path, element.count, f"PLY {element.name} rows", offset + cdt.itemsize, len(data))
            n = int(np.frombuffer(data, cdt, 1, offset)[0])
            if n < 0:
                raise fail(path, f"PLY {element.name} row 0 has a negative list length")
            lengths.append(n)
            offset += cdt.itemsize + n * np.dtype(p.dtype).itemsize
        else:
            lengths.append(0)
            offset += np.dtype(p.dtype).itemsize
    return lengths


def save_ply(
    path: Path | str,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    faces: np.ndarray | None = None,
    binary: bool = True,
    big_endian: bool = False,
) -> Path:
    """Write points (float64 x y z), optional normals (nx ny nz) and optional triangles as PLY.

    Written atomically (temporary file + ``os.replace``). Used for round trips and test fixtures.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    columns = [points] if normals is None else [points, np.asarray(normals, dtype=np.float64).reshape(-1, 3)]
    table = np.hstack(columns)
    names = ["x", "y", "z"] + ([] if normals is None else ["nx", "ny", "nz"])
    fmt = "ascii" if not binary else ("binary_big_endian" if big_endian else "binary_little_endian")
    header = ["ply", f"format {fmt} 1.0", "comment written by polysim", f"element vertex {len(points)}"]
    header += [f"property double {n}" for n in names]
    tri = None if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if tri is not None:
        header += [f"element face {len(tri)}", "property list uchar int vertex_indices"]
    out = BytesIO()
    out.write(("\n".join(header + ["end_header"]) + "\n").encode("ascii"))
    order = ">" if big_endian else "<"
    if binary:
        out.write(table.astype(order + "f8").tobytes())
        if tri is not None:
            rows = np.zeros(len(tri), dtype=[("n", "u1"), ("v", order + "i4", (3,))])
            rows["n"], rows["v"] = 3, tri
            out.write(rows.tobytes())
    else:
        np.savetxt(out, table, fmt="%.17g")
        if tri is not None:
            np.savetxt(out, np.hstack([np.full((len(tri), 1), 3), tri]), fmt="%d")
    return atomic_write(path, out.getvalue())
