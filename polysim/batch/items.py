"""Batch inputs: files, folders, globs and manifests become a list of named items with options."""

from __future__ import annotations

import dataclasses
import glob
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from polysim.errors import PolysimError

#: Manifest keys an item may set, each a ``ReconstructOptions`` field.
ITEM_OPTIONS = ("seed", "solver", "clustering", "config", "time_limit", "formats", "preview", "check")


@dataclass(frozen=True)
class Item:
    """One asset of a batch: its input file, its output subfolder name and its own options
    (``ReconstructOptions`` fields overriding the batch's)."""

    path: Path
    name: str
    options: dict = field(default_factory=dict)


def _readable(path: Path) -> bool:
    from polysim.io import READERS

    return path.is_file() and path.suffix.lower() in READERS


def _manifest(path: Path) -> list[tuple[Path, dict]]:
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(path.read_text())
        else:
            data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise PolysimError(f"{path}: unreadable manifest ({exc})") from exc
    entries = data.get("items") if isinstance(data, dict) else data
    if not isinstance(entries, list):
        raise PolysimError(f"{path}: a manifest holds a list 'items' of {{\"input\": ..., options}}")
    out = []
    for i, entry in enumerate(entries):
        entry = {"input": entry} if isinstance(entry, str) else entry
        if not isinstance(entry, dict) or "input" not in entry:
            raise PolysimError(f"{path}: item {i} has no 'input'")
        unknown = sorted(set(entry) - {"input", "name", *ITEM_OPTIONS})
        if unknown:
            raise PolysimError(f"{path}: item {i}: unknown option(s) {', '.join(unknown)}")
        options = {k: v for k, v in entry.items() if k in ITEM_OPTIONS}
        if "formats" in options and isinstance(options["formats"], str):
            from polysim.commands.reconstruct import parse_formats

            options["formats"] = parse_formats(options["formats"])
        if "config" in options:
            options["config"] = str((path.parent / options["config"]).resolve())
        target = Path(entry["input"])
        target = target if target.is_absolute() else path.parent / target
        out.append((target, {**options, **({"name": entry["name"]} if "name" in entry else {})}))
    return out


def expand(inputs: Sequence[str | Path]) -> list[Item]:
    """The items of ``inputs``, in order: a file is one item (a ``.json``/``.toml`` file is a
    manifest), a folder every readable file in it (sorted, recursively), a glob pattern its
    matches. Names are the file stems made safe, numbered when two clash."""
    from exporters.files import safe_name

    found: list[tuple[Path, dict]] = []
    for text in inputs:
        path = Path(text)
        if path.is_dir():
            found += [(p, {}) for p in sorted(path.rglob("*")) if _readable(p)]
        elif path.suffix.lower() in (".json", ".toml") and path.is_file():
            found += _manifest(path)
        elif path.exists() or not glob.has_magic(str(text)):
            found.append((path, {}))  # a missing or unreadable file is reported as its item's error
        else:
            matches = sorted(Path(p) for p in glob.glob(str(text), recursive=True))
            if not matches:
                raise PolysimError(f"{text}: the pattern matches no file")
            found += [(p, {}) for p in matches if p.is_file()]
    items, names = [], set()
    for path, options in found:
        base = safe_name(options.pop("name", None) or path.name.split(".")[0], "item")
        name, i = base, 2
        while name in names:
            name, i = f"{base}_{i}", i + 1
        names.add(name)
        items.append(Item(path, name, options))
    if not items:
        raise PolysimError("batch: no input files")
    return items


def item_options(base, item: Item):
    """The ``ReconstructOptions`` of ``item``: the batch's with the item's own on top."""
    options = dict(item.options)
    if "config" in options and options["config"] is not None:
        options["config"] = Path(options["config"])
    if "formats" in options:
        options["formats"] = tuple(options["formats"])
    return dataclasses.replace(base, **options)
