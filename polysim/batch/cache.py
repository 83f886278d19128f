"""The content-addressed cache of a batch: ``OUT/.cache/<key>/`` holds one item's outputs.

The key is the sha256 of the input's bytes, the effective configuration (every stage setting after
the config file and the item's options), the asset options, what is written (formats, preview, check) and polysim's
version (and the item's name, which the output files carry), so a rerun finds finished items and a changed option misses only the items it touches.
A cache entry appears whole (its folder is renamed into place) and is never rewritten.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

CACHE = ".cache"
#: The item's record inside its cache entry (parts, fidelity, check verdict; no timings).
RECORD = "record.json"


def cache_key(path: Path, name: str, options) -> str:
    """The cache key of reconstructing ``path`` as ``name`` (the output files are named after it)
    with ``options`` (``ReconstructOptions``)."""
    from polysim import __version__
    from polysim.commands.reconstruct import build_config

    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    effective = {
        "input": digest.hexdigest(), "config": build_config(options).to_dict(), "seed": options.seed,
        "formats": list(options.formats), "preview": options.preview, "check": options.check,
        "timings": options.timings, "version": __version__, "name": name,
        "assets": dataclasses.asdict(options.assets),
    }
    return hashlib.sha256(json.dumps(effective, sort_keys=True, default=str).encode()).hexdigest()[:32]


def entry(outdir: Path, key: str) -> Path:
    return Path(outdir) / CACHE / key


def lookup(outdir: Path, key: str) -> dict | None:
    """The record of a finished entry, or None."""
    try:
        return json.loads((entry(outdir, key) / RECORD).read_text())
    except (OSError, ValueError):
        return None


def commit(staging: Path, outdir: Path, key: str) -> Path:
    """Move a finished ``staging`` folder into the cache as ``key``; when another run got there
    first, its entry wins and ``staging`` is dropped (the same inputs give the same bytes)."""
    target = entry(outdir, key)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(staging, target)
    except OSError:
        if not (target / RECORD).is_file():
            raise
        shutil.rmtree(staging, ignore_errors=True)
    return target


def materialise(outdir: Path, key: str, name: str) -> Path:
    """``OUT/<name>/`` as a copy of the cache entry's outputs (replacing what was there)."""
    source = entry(outdir, key) / "out"
    target = Path(outdir) / name
    staging = Path(outdir) / f".{name}.{os.getpid()}.tmp"
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(source, staging)
    if target.exists():
        shutil.rmtree(target)
    os.rename(staging, target)
    return target
