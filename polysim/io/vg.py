"""Vertex-group files of PolyFit / Easy3D / abspy: ``.vg`` (ascii) and ``.bvg`` (binary).

Layout (Easy3D ``point_cloud_io_vg.cpp``): ``num_points`` and the points, ``num_colors`` and colours,
``num_normals`` and normals (colour and normal counts are 0 or the point count), ``num_groups``, then
per group: type (0 = plane), parameter count and parameters (``a b c d`` of ``a·x + b·y + c·z + d = 0``
for planes; abspy writes zeros), label, colour, point count and point indices, then ``num_children``
and the children (same group layout). The binary file stores the same fields as little-endian int32
counts, float32 values and a length-prefixed label.

Points of top-level plane groups get that group's label (as Easy3D does); children and non-plane
groups are counted in ``meta`` and their points stay unlabelled. Every count is checked against what
the file still holds before it is used.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from polysim.io._common import RawCloud, check_room, fail, parse_count, parse_floats, parse_ints

_PLANE = 0
_KEYS = (
    "num_points", "num_colors", "num_normals", "num_groups", "group_type", "num_group_parameters",
    "group_parameters", "group_label", "group_color", "group_num_points", "group_num_point", "num_children",
)  # fmt: skip
_KEY_RE = re.compile(r"(?:^|(?<=\s))(" + "|".join(_KEYS) + r"):")


def _labels_from_groups(path: Path, n: int, groups: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple:
    """Per-point labels and per-group parameters from (type, params, indices) of top-level groups."""
    labels = np.full(n, -1, dtype=np.int64)
    params = []
    skipped = 0
    for kind, par, idx in groups:
        if kind != _PLANE or len(par) != 4:
            skipped += 1
            continue
        if len(idx) and (idx.min() < 0 or idx.max() >= n):
            raise fail(path, f"group point index out of range (the file has {n} points)")
        labels[idx] = len(params)
        params.append(par)
    return labels, np.array(params, dtype=np.float64).reshape(-1, 4), skipped


def read_vg(path: Path) -> RawCloud:
    """Read an ascii ``.vg`` file."""
    text = path.read_bytes().decode("latin-1")
    parts = _KEY_RE.split(text)
    if parts[0].strip():
        raise fail(path, "malformed vg file: it must start with 'num_points:'")
    fields = [(parts[i], parts[i + 1]) for i in range(1, len(parts), 2)]
    cursor = _Cursor(path, fields)
    n = cursor.count("num_points", 3)
    points = cursor.values.reshape(n, 3)
    cursor.count("num_colors", 3, allowed=(0, n))
    n_normals = cursor.count("num_normals", 3, allowed=(0, n))
    normals = cursor.values.reshape(n, 3) if n_normals else None
    n_groups = cursor.count("num_groups", 0)
    groups, children = [], 0
    for _ in range(n_groups):
        groups.append(cursor.group())
        n_children = cursor.count("num_children", 0)
        for _ in range(n_children):
            cursor.group()
        children += n_children
    labels, params, skipped = _labels_from_groups(path, n, groups)
    meta = {"format": "vg", "groups": n_groups, "child_groups": children, "non_plane_groups": skipped}
    return RawCloud(points, normals, labels, params, meta)


class _Cursor:
    """Walks the ``key: values`` fields of a vg file in order, with checks and clear errors."""

    def __init__(self, path: Path, fields: list[tuple[str, str]]):
        self.path, self.fields, self.position, self.values = path, fields, 0, np.zeros(0)

    def take(self, key: str) -> list[str]:
        if self.position >= len(self.fields):
            raise fail(self.path, f"truncated vg file: expected '{key}:' but the file ends")
        found, body = self.fields[self.position]
        if found != key and {found, key} != {"group_num_point", "group_num_points"}:
            raise fail(self.path, f"malformed vg file: expected '{key}:' but found '{found}:'")
        self.position += 1
        return body.split()

    def count(self, key: str, width: int, allowed: tuple[int, ...] | None = None) -> int:
        """The count after ``key``; with ``width`` > 0 the following ``width·count`` numbers too."""
        tokens = self.take(key)
        if not tokens:
            raise fail(self.path, f"malformed vg file: '{key}:' has no value")
        value = parse_count(self.path, tokens[0], key)
        if allowed is not None and value not in allowed:
            raise fail(self.path, f"malformed vg file: {key} is {value}, expected one of {sorted(set(allowed))}")
        if width:
            if len(tokens) - 1 != width * value:
                raise fail(self.path, f"{key} declares {value} rows ({width * value} numbers) but "
                           f"{len(tokens) - 1} numbers follow")  # fmt: skip
            self.values = parse_floats(self.path, tokens[1:], key)
        elif len(tokens) != 1:
            raise fail(self.path, f"malformed vg file: unexpected values after '{key}: {tokens[0]}'")
        return value

    def group(self) -> tuple[int, np.ndarray, np.ndarray]:
        kind = parse_ints(self.path, self.take("group_type")[:1] or ["?"], "group_type")[0]
        n_par = parse_count(self.path, (self.take("num_group_parameters") or ["?"])[0], "num_group_parameters")
        par = parse_floats(self.path, self.take("group_parameters"), "group_parameters")
        if len(par) != n_par:
            raise fail(self.path, f"group declares {n_par} parameters but has {len(par)}")
        self.take("group_label")
        self.take("group_color")
        tokens = self.take("group_num_point")
        n_idx = parse_count(self.path, tokens[0] if tokens else "?", "group_num_point")
        if len(tokens) - 1 != n_idx:
            raise fail(self.path, f"group declares {n_idx} point indices but {len(tokens) - 1} follow")
        return int(kind), par, parse_ints(self.path, tokens[1:], "group point indices")


def read_bvg(path: Path) -> RawCloud:
    """Read a binary ``.bvg`` file (little-endian int32 counts, float32 values)."""
    reader = _Binary(path, path.read_bytes())
    n = reader.count("num_points")
    points = reader.floats(3 * n, "points").reshape(n, 3)
    n_colors = reader.count("num_colors")
    if n_colors not in (0, n):
        raise fail(path, f"malformed bvg file: num_colors is {n_colors}, expected 0 or {n}")
    reader.floats(3 * n_colors, "colors")
    n_normals = reader.count("num_normals")
    if n_normals not in (0, n):
        raise fail(path, f"malformed bvg file: num_normals is {n_normals}, expected 0 or {n}")
    normals = reader.floats(3 * n_normals, "normals").reshape(n, 3) if n_normals else None
    n_groups = reader.count("num_groups")
    groups, children = [], 0
    for _ in range(n_groups):
        groups.append(reader.group())
        n_children = reader.count("num_children")
        for _ in range(n_children):
            reader.group()
        children += n_children
    labels, params, skipped = _labels_from_groups(path, n, groups)
    meta = {"format": "bvg", "groups": n_groups, "child_groups": children, "non_plane_groups": skipped}
    return RawCloud(points.astype(np.float64), None if normals is None else normals.astype(np.float64),
                    labels, params, meta)  # fmt: skip


class _Binary:
    """Sequential reads from a bvg byte string; each read checks the bytes that remain."""

    def __init__(self, path: Path, data: bytes):
        self.path, self.data, self.offset = path, data, 0

    def _room(self, count: int, what: str, size: int) -> None:
        check_room(self.path, count, what, size, len(self.data) - self.offset)

    def count(self, what: str) -> int:
        self._room(1, what, 4)
        (value,) = struct.unpack_from("<i", self.data, self.offset)
        self.offset += 4
        if value < 0:
            raise fail(self.path, f"malformed bvg file: {what} is negative ({value})")
        return value

    def floats(self, count: int, what: str) -> np.ndarray:
        self._room(count, what, 4 * count)
        out = np.frombuffer(self.data, "<f4", count, self.offset)
        self.offset += 4 * count
        return out

    def ints(self, count: int, what: str) -> np.ndarray:
        self._room(count, what, 4 * count)
        out = np.frombuffer(self.data, "<i4", count, self.offset).astype(np.int64)
        self.offset += 4 * count
        return out

    def group(self) -> tuple[int, np.ndarray, np.ndarray]:
        self._room(1, "group type", 4)
        (kind,) = struct.unpack_from("<i", self.data, self.offset)
        self.offset += 4
        par = self.floats(self.count("group parameter count"), "group parameters").astype(np.float64)
        label = self.count("group label length")
        self._room(label, "label bytes", label)
        self.offset += label
        self.floats(3, "group color")
        idx = self.ints(self.count("group point count"), "group point indices")
        return kind, par, idx
