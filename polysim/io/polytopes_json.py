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

from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope
from polysim.util.atomic import atomic_write

SCHEMA = 1
SUFFIX = ".polytopes.json"


def dumps(polytopes: Sequence, units: str, timings: Mapping[str, float], config: dict,
          fidelity: dict | None = None) -> str:
    """The file's text for parts with ``planes``, ``vertices``, ``faces``, ``score`` and ``cluster``;
    ``fidelity``: the parts' measures against their input (``polysim.checks.fidelity``), if known."""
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
    return json.dumps(doc, indent=1, sort_keys=False) + "\n"


def write(path: str | os.PathLike, text: str) -> Path:
    """Write :func:`dumps`'s text atomically (temp file in the same folder, then rename)."""
    return atomic_write(Path(path), text)


def read_meshes(path: str | os.PathLike) -> list[trimesh.Trimesh]:
    """The parts of a polytopes file as meshes named ``polytopeNN``: ``vertices``/``faces`` when
    present, else the solid rebuilt from ``planes``."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise PolysimError(f"{path}: not a readable JSON file") from exc
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or not isinstance(doc.get("polytopes"), list):
        raise PolysimError(f"{path}: expected a polytopes file with schema {SCHEMA} and a 'polytopes' list")
    parts = []
    for i, item in enumerate(doc["polytopes"]):
        if item.get("vertices") and item.get("faces"):
            mesh = trimesh.Trimesh(np.asarray(item["vertices"], float), np.asarray(item["faces"], int),
                                   process=True)
        elif item.get("planes"):
            mesh = Polytope(np.asarray(item["planes"], dtype=np.float64)).mesh()
        else:
            raise PolysimError(f"{path}: polytope {i} has neither vertices/faces nor planes")
        mesh.metadata["name"] = f"polytope{i:02d}"
        parts.append(mesh)
    if not parts:
        raise PolysimError(f"{path}: the file holds no polytopes")
    return parts
