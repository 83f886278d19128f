"""Batches of assets: ``run_batch(inputs, outdir, BatchOptions())``.

Every item gets ``OUT/<name>/`` (what ``polysim reconstruct`` writes), served from the content cache
``OUT/.cache/`` when the same bytes were already reconstructed with the same effective settings;
``OUT/batch.json`` and ``OUT/batch.md`` summarise every item. A failing item is recorded and the
batch goes on.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from polysim.batch import cache
from polysim.batch.items import Item, expand, item_options
from polysim.batch.work import failure, run_item
from polysim.util.atomic import atomic_write

__all__ = ["BatchOptions", "run_batch"]


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs.

    reconstruct: the ``ReconstructOptions`` every item starts from (a manifest overrides per item).
    executor: "local" (worker processes here) or "dask" (a cluster at ``scheduler``).
    jobs: local worker processes (None: the core count).
    timeout: seconds per item attempt (None: none); local executor only.
    memory_mb: address-space cap per worker process in MiB (None: none); local executor only.
    scheduler: the dask scheduler's address (``tcp://host:8786``).
    quiet: no progress lines on stderr.
    """

    reconstruct: object = None
    executor: str = "local"
    jobs: int | None = None
    timeout: float | None = None
    memory_mb: float | None = None
    scheduler: str | None = None
    quiet: bool = False


@dataclass
class BatchResult:
    records: list[dict]
    seconds: float
    json_path: Path
    md_path: Path

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.records if r["error"]]


def run_batch(inputs: Sequence[str | Path], outdir: Path, options: BatchOptions,
              work: Callable = run_item) -> BatchResult:
    """Run every item of ``inputs`` (see ``polysim.batch.items.expand``) into ``outdir``."""
    from polysim.commands.reconstruct import ReconstructOptions

    t0 = time.perf_counter()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    base = options.reconstruct or ReconstructOptions()
    items = expand(inputs)
    records: list[dict | None] = [None] * len(items)
    tasks, where = [], []
    progress = _Progress(len(items), options.quiet)
    for i, item in enumerate(items):
        try:
            opts = item_options(base, item)
            key = cache.cache_key(item.path, item.name, opts)
        except Exception as exc:  # unreadable input or a bad option: this item only
            records[i] = {**failure(item.name, item.path, None, "input", _message(item, exc)), "cache_hit": False}
            progress.done(records[i])
            continue
        hit = cache.lookup(outdir, key)
        if hit is not None:
            if not hit["error"]:
                cache.materialise(outdir, key, item.name)
            records[i] = {**hit, "name": item.name, "input": str(item.path), "seconds": 0.0, "cache_hit": True,
                          "attempts": 0}
            progress.done(records[i])
        else:
            tasks.append((item.path, item.name, opts, outdir, key))
            where.append(i)

    def on_done(index: int, record: dict) -> None:
        i = where[index]
        if not record["error"]:
            cache.materialise(outdir, record["key"], items[i].name)
        records[i] = {**record, "cache_hit": False}
        progress.done(records[i])

    if tasks:
        if options.executor == "dask":
            from polysim.batch.cluster import run_dask

            run_dask(tasks, options.scheduler, on_done, work)
        else:
            from polysim.batch.local import run_local

            run_local(tasks, options.jobs or os.cpu_count() or 1, options.timeout, options.memory_mb, on_done, work)
    seconds = time.perf_counter() - t0
    json_path = atomic_write(outdir / "batch.json", json.dumps(
        {"items": records, "seconds": seconds, "executor": options.executor}, indent=1, default=str) + "\n")
    md_path = atomic_write(outdir / "batch.md", markdown(records, seconds))
    return BatchResult(records, seconds, json_path, md_path)


def _message(item: Item, exc: Exception) -> str:
    text = str(exc)
    return text if str(item.path) in text else f"{item.path}: {text}"


def markdown(records: list[dict], seconds: float) -> str:
    """``batch.md``: one row per item."""
    ok = sum(not r["error"] for r in records)
    hits = sum(bool(r.get("cache_hit")) for r in records)
    lines = [f"# batch: {ok} of {len(records)} item(s) done, {hits} from the cache, {seconds:.1f} s", "",
             "| item | parts | fit min | fidelity | mean % | p95 % | check | time s | cache | attempts | error |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        show = lambda v: "-" if v is None else v
        pct = lambda v: "-" if v is None else f"{100 * v:.2f}"
        verdict = "-" if r["fidelity"] is None else ("PASS" if r["fidelity"] else "FAIL")
        lines.append(f"| {r['name']} | {show(r['parts'])} | {show(r['fit_min'])} | {verdict} | {pct(r['fidelity_mean'])} | "
                     f"{pct(r['fidelity_p95'])} | "
                     f"{show(r['check'])} | {r['seconds']:.1f} | {'hit' if r.get('cache_hit') else 'miss'} | "
                     f"{show(r.get('attempts'))} | {(r['error'] or '').replace('|', '/')} |")
    return "\n".join(lines) + "\n"


@dataclass
class _Progress:
    total: int
    quiet: bool
    finished: int = 0
    computed: int = 0
    start: float = field(default_factory=time.perf_counter)

    def done(self, record: dict) -> None:
        self.finished += 1
        elapsed = time.perf_counter() - self.start
        if not record.get("cache_hit"):
            self.computed += 1
        rate = elapsed / max(self.finished, 1)
        eta = rate * (self.total - self.finished)
        status = "cached" if record.get("cache_hit") else ("FAILED: " + record["error"] if record["error"]
                                                           else f"{record['parts']} part(s)")
        if not self.quiet:
            print(f"[{self.finished}/{self.total}] {record['name']}: {status} ({record['seconds']:.1f} s); "
                  f"elapsed {elapsed:.0f} s, ETA {eta:.0f} s", file=sys.stderr, flush=True)
