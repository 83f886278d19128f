"""NumPy arrays: ``.npy`` (an (n, 3) or (n, 6) array) and ``.npz`` (keys ``points``/``normals``, or
the first array).

Always ``allow_pickle=False``. The array header's shape is checked against the bytes the file (or the
zip member) actually holds before numpy allocates anything, so a lying header is an error, not a
multi-gigabyte allocation.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import BinaryIO

import numpy as np

from polysim.io._common import RawCloud, check_room, fail

#: Deflate cannot expand data by more than ~1032:1; a member claiming more is lying.
_MAX_RATIO = 1100


def _checked_header(path: Path, handle: BinaryIO, available: int, what: str) -> tuple[tuple, np.dtype]:
    """Shape and dtype from an .npy header, refusing object dtypes and sizes beyond ``available``."""
    try:
        version = np.lib.format.read_magic(handle)
        if version not in ((1, 0), (2, 0), (3, 0)):
            raise ValueError(f"unknown format version {version}")
        start = handle.tell()  # the header length, checked before numpy reads (and allocates) it
        width = 2 if version == (1, 0) else 4
        declared = int.from_bytes(handle.read(width), "little")
        if declared > min(available, 1 << 20):
            raise ValueError(f"the header claims {declared} bytes, more than the file holds")
        handle.seek(start)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
    except Exception as exc:  # numpy's header parser raises ValueError, SyntaxError, TokenError...
        raise fail(path, f"malformed .npy header in {what}: {type(exc).__name__}: {exc}") from None
    if dtype.hasobject or dtype.kind not in "iuf":  # bools are no coordinates, complex ones neither
        raise fail(path, f"{what} has dtype {dtype}; only integer or real arrays are read (no pickles)")
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    check_room(path, count, f"values of {what}", count * dtype.itemsize, available)
    return shape, dtype


def _as_columns(path: Path, array: np.ndarray, what: str, widths: tuple[int, ...]) -> np.ndarray:
    if array.ndim != 2 or array.shape[1] not in widths:
        raise fail(path, f"{what} must be an (n, {' or '.join(map(str, widths))}) array, got shape {array.shape}")
    return np.asarray(array, dtype=np.float64)


def read_npy(path: Path) -> RawCloud:
    """An (n, 3) array of points or an (n, 6) array of points and normals."""
    size = path.stat().st_size
    with path.open("rb") as handle:
        _checked_header(path, handle, size, "the array")
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise fail(path, f"cannot read .npy array: {exc}") from None
    table = _as_columns(path, array, "the array", (3, 6))
    normals = table[:, 3:6].copy() if table.shape[1] == 6 else None
    return RawCloud(table[:, :3].copy(), normals, meta={"format": "npy"})


def read_npz(path: Path) -> RawCloud:
    """``points`` (n, 3) [+ ``normals`` (n, 3)], or else the first array read like an .npy."""
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, NotImplementedError) as exc:  # a zip feature the module lacks
        raise fail(path, f"not a valid .npz archive: {exc}") from None
    with archive:
        members = {info.filename.removesuffix(".npy"): info for info in archive.infolist()}
        if not members:
            raise fail(path, "the .npz archive holds no arrays")
        key = "points" if "points" in members else next(iter(members))
        first = _read_member(path, archive, members[key])
        if key == "points":
            points = _as_columns(path, first, "'points'", (3,))
            normals = None
            if "normals" in members:
                normals = _as_columns(path, _read_member(path, archive, members["normals"]), "'normals'", (3,))
                if len(normals) != len(points):
                    raise fail(path, f"'normals' has {len(normals)} rows but 'points' has {len(points)}")
        else:
            table = _as_columns(path, first, f"array '{key}'", (3, 6))
            points, normals = table[:, :3].copy(), (table[:, 3:6].copy() if table.shape[1] == 6 else None)
    return RawCloud(points, normals, meta={"format": "npz", "key": key})


def _read_member(path: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    what = f"member '{info.filename}'"
    available = min(info.file_size, _MAX_RATIO * max(info.compress_size, 1) + 4096)
    try:
        with archive.open(info) as handle:
            _checked_header(path, handle, available, what)
        with archive.open(info) as handle:
            return np.lib.format.read_array(handle, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, NotImplementedError) as exc:
        raise fail(path, f"cannot read {what}: {exc}") from None
