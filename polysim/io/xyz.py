"""Plain-text point lists: XYZ, PWN (CGAL's ``x y z nx ny nz``) and TXT/CSV.

One point per line, 3 columns (points) or 6 (points and normals), separated by whitespace or commas;
``#`` starts a comment; one leading non-numeric line is taken as a column header and skipped. Other
column counts keep the first three columns as points (LiDAR files carry intensity, colour...), and 6
columns whose last three are not unit-length vectors (e.g. rgb) are taken as points plus colour.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np

from polysim.io._common import RawCloud, fail

#: Six-column rows are normals when this fraction of them has unit length (±10%).
_UNIT_FRACTION = 0.9


def read_xyz(path: Path) -> RawCloud:
    """Read a whitespace- or comma-separated point list; see the module docstring for the columns."""
    text = path.read_bytes().decode("latin-1")
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    first = next((ln for ln in lines if ln), None)
    if first is None:
        raise fail(path, "no points (the file is empty or only comments)")
    delimiter = "," if "," in first else None
    skip = 0 if _numeric(first, delimiter) else 1
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(io.StringIO(text), comments="#", delimiter=delimiter, ndmin=2, skiprows=skip)
    except ValueError as exc:
        raise fail(path, f"malformed text point list: {str(exc).split(';')[0]}") from None
    if table.size == 0:
        raise fail(path, "no points (the file has no data rows)")
    columns = table.shape[1]
    if columns < 3:
        raise fail(path, f"each row needs at least 3 values (x y z), found {columns}")
    meta = {"format": path.suffix.lower().lstrip("."), "columns": columns}
    normals = None
    if columns == 6:
        candidate = table[:, 3:6]
        finite = np.all(np.isfinite(candidate), axis=1)
        length = np.linalg.norm(candidate[finite], axis=1)
        # NaN is no colour: rows of NaN/inf normals are normals (and refused, as in .npy files)
        if not finite.any() or np.mean(np.abs(length - 1.0) < 0.1) >= _UNIT_FRACTION:
            normals = candidate
        else:
            meta["ignored_columns"] = "3-5 (not unit vectors, taken as colour)"
    elif columns != 3:
        meta["ignored_columns"] = f"3-{columns - 1}"
    return RawCloud(table[:, :3].copy(), None if normals is None else normals.copy(), meta=meta)


def _numeric(line: str, delimiter: str | None) -> bool:
    try:
        [float(t) for t in line.split(delimiter) if t.strip()]
    except ValueError:
        return False
    return True
