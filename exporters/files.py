"""Safe output files: sanitised names, refusal to clobber, atomic writes (temp file + os.replace)."""

from __future__ import annotations

import os
import re
import unicodedata
from pathlib import Path
from typing import Iterable

from polysim.util.atomic import atomic_write, refuse_escaping
from polysim.errors import PolysimError

__all__ = ["atomic_write", "check_writable", "display_name", "mesh_bytes", "part_names", "safe_name"]

_UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")


def safe_name(name: str, default: str = "object") -> str:
    """A file/asset-safe form of ``name``: ASCII letters, digits, ``_`` and ``-`` only.

    Path separators, ``..``, spaces, XML specials and non-ASCII letters all become ``_`` (accents
    are first folded to their base letter), so a name can never leave the output folder.
    """
    folded = unicodedata.normalize("NFKD", str(name)).encode("ascii", "ignore").decode("ascii")
    cleaned = _UNSAFE.sub("_", folded).strip("_-")
    return cleaned[:80] or default


# Characters XML 1.0 cannot hold at all (C0 controls but tab/newline/return, lone surrogates, U+FFFE/F),
# plus tab/newline/return, which attribute normalisation would turn into spaces anyway.
_NOT_XML = re.compile("[\x00-\x1f\ud800-\udfff\ufffe\uffff]")


def display_name(name: str, default: str = "object") -> str:
    """The user's name as a title every format can store: characters XML/JSON/UTF-8 cannot hold
    (controls, NUL, lone surrogates) become spaces; everything else (unicode, ``<&"``) is kept and
    escaped by the writers."""
    cleaned = " ".join(_NOT_XML.sub(" ", str(name)).split())
    return cleaned or default


def check_writable(paths: Iterable[Path], overwrite: bool, outdir: Path | None = None) -> None:
    """Refuse to replace existing outputs unless ``overwrite`` (a dangling symlink at an output path
    is an existing output), and refuse outputs that a symlink inside ``outdir`` would send outside it;
    called before anything is written."""
    paths = [Path(p) for p in paths]
    if outdir is not None:
        refuse_escaping(paths, Path(outdir))
    existing = [str(p) for p in paths if os.path.lexists(p)]
    if existing and not overwrite:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise PolysimError(f"{existing[0]}: output exists{more}; pass overwrite=True to replace it",
                           cli=f"{existing[0]}: output exists{more}; pass --overwrite to replace it")


def mesh_bytes(mesh, fmt: str, name: str = "part") -> bytes:
    """A triangle mesh as OBJ text (``fmt="obj"``, one named object, 9 significant digits, exact
    for MuJoCo's float32) or binary STL (``fmt="stl"``). Deterministic: same mesh, same bytes."""
    import numpy as np

    if fmt == "stl":
        return mesh.export(file_type="stl")
    if fmt != "obj":
        raise PolysimError(f"mesh format must be 'obj' or 'stl', got {fmt!r}")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64) + 1
    lines = [f"# polysim convex part\no {name}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    lines += [f"f {a} {b} {c}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode("ascii")


def part_names(base: str, count: int) -> list[str]:
    """``<base>_part00``, ``<base>_part01``, ...: zero-padded so they sort in part order."""
    width = max(2, len(str(count - 1)))
    return [f"{base}_part{i:0{width}d}" for i in range(count)]
