"""The one reader and writer of ``<name>.polytopes.json``, polysim's result file (docs/design.md).

Schema 1: ``{"schema": 1, "units": str, "polytopes": [{"planes", "vertices", "faces", "score",
"cluster"}, ...], "timings": {stage: seconds}, "config": {...}, "fidelity": {...}}`` (fidelity:
the parts against their input, ``polysim.checks.fidelity.Fidelity.to_dict``, when measured). Planes are rows ``nx ny nz d``
(unit outward normal, inside ``n·x <= d``), faces outward-wound triangles into ``vertices``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import trimesh

from polysim.errors import PolysimError, describe
from polysim.geometry.polytope import Polytope
from polysim.io.mesh import solid_mesh
from polysim.util.atomic import atomic_write

SCHEMA = 1
SUFFIX = ".polytopes.json"


def dumps(polytopes: Sequence, units: str, timings: Mapping[str, float], config: dict,
          fidelity: dict | None = None, open_scan: dict | None = None) -> str:
    """The file's text for parts with ``planes``, ``vertices``, ``faces``, ``score`` and ``cluster``;
    ``fidelity``: the parts' measures against their input (``polysim.checks.fidelity``), if known;
    ``open_scan``: the ground left out and the sides closed by assumption
    (``polysim.stages.open_scan.OpenScan.to_dict``), for an open scan."""
    doc = {
        "schema": SCHEMA,
        "units": units,
        "polytopes": [
            {
                "planes": p.planes.tolist(),
                "vertices": p.vertices.tolist(),
                "faces": p.faces.tolist(),
                "score": float(p.score),
                "cluster": int(p.cluster),
            }
            for p in polytopes
        ],
        "timings": {k: float(v) for k, v in timings.items()},
        "config": config,
    }
    if fidelity is not None:
        doc["fidelity"] = fidelity
    if open_scan is not None:
        doc["open_scan"] = open_scan
    return json.dumps(doc, indent=1, sort_keys=False) + "\n"


def write(path: str | os.PathLike, text: str) -> Path:
    """Write :func:`dumps`'s text atomically (temp file in the same folder, then rename)."""
    return atomic_write(Path(path), text)


#: Largest coordinate a part may have: hull volumes and inertias of larger ones overflow float64.
MAX_COORDINATE = 1e100


def _table(path, value, width: int, what: str, integer: bool = False) -> np.ndarray:
    """A JSON list of rows as an (n, width) array of finite numbers, or a one-line error."""
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):  # ragged rows
        arr = np.asarray([], dtype=object)
    if arr.dtype.kind not in ("iu" if integer else "iuf") or arr.ndim != 2 or arr.shape[1] != width or len(arr) == 0:
        raise PolysimError(f"{path}: {what} must be a list of [{', '.join(['…'] * width)}] rows of "
                           f"{'integers' if integer else 'numbers'}")
    arr = arr.astype(np.int64 if integer else np.float64)
    if not integer and not (np.all(np.isfinite(arr)) and np.abs(arr).max() <= MAX_COORDINATE):
        raise PolysimError(f"{path}: {what} has NaN, infinite or values beyond ±{MAX_COORDINATE:g}")
    return arr


def read_meshes(path: str | os.PathLike) -> list[trimesh.Trimesh]:
    """The parts of a polytopes file as meshes named ``polytopeNN``: ``vertices``/``faces`` when
    present, else the solid rebuilt from ``planes``. Every malformed entry (not an object, ragged or
    non-numeric rows, face indices out of range, planes bounding nothing) is a one-line error."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise PolysimError(f"{path}: not a readable JSON file") from exc
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or not isinstance(doc.get("polytopes"), list):
        raise PolysimError(f"{path}: expected a polytopes file with schema {SCHEMA} and a 'polytopes' list")
    parts = []
    for i, item in enumerate(doc["polytopes"]):
        where = f"polytope {i}"
        if not isinstance(item, dict):
            raise PolysimError(f"{path}: {where} is a {type(item).__name__}, not a JSON object")
        if item.get("vertices") and item.get("faces"):
            verts = _table(path, item["vertices"], 3, f"{where} vertices")
            faces = _table(path, item["faces"], 3, f"{where} faces", integer=True)
            if faces.min() < 0 or faces.max() >= len(verts):
                bad = faces.min() if faces.min() < 0 else faces.max()
                raise PolysimError(f"{path}: {where}: face index {bad} out of range (0 to {len(verts) - 1})")
            mesh = solid_mesh(verts, faces)  # merged in a unit frame: exact at any offset
        elif item.get("planes"):
            planes = _table(path, item["planes"], 4, f"{where} planes")
            try:
                mesh = Polytope(planes).mesh()
            except PolysimError as exc:
                raise PolysimError(f"{path}: {where}: {exc}") from exc
            except (ValueError, ArithmeticError, IndexError) as exc:
                raise PolysimError(f"{path}: {where}: its planes bound no polytope ({describe(exc)})") from exc
        else:
            raise PolysimError(f"{path}: {where} has neither vertices/faces nor planes")
        mesh.metadata["name"] = f"polytope{i:02d}"
        parts.append(mesh)
    if not parts:
        raise PolysimError(f"{path}: the file holds no polytopes")
    return parts
