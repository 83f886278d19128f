"""One batch item, as a worker runs it: reconstruct into a staging folder, then commit it to the cache."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
import uuid
from pathlib import Path

from polysim.batch import cache
from polysim.errors import PolysimError

#: Failures worth one more attempt (the item may pass on a fresh worker); input errors are final.
TRANSIENT = ("timeout", "memory", "crash")


def warm_up() -> None:
    """Import what every item needs, once per worker process, so items pay none of it."""
    import polysim.checks  # noqa: F401
    import polysim.evaluation.preview  # noqa: F401
    import polysim.pipeline  # noqa: F401
    import exporters  # noqa: F401


def record_of(out, name: str, path: Path, key: str) -> dict:
    """The deterministic record of a finished item (no timings: it is stored in the cache).
    ``fidelity``: the pipeline's verdict (``polysim.checks.fidelity``), ``fidelity_mean``/``_p95``
    its input -> parts distances (fractions of the input's diagonal)."""
    scores = [p.score for p in out.result.polytopes]
    fidelity = out.result.fidelity
    report = out.report
    return {
        "name": name, "input": str(path), "key": key, "parts": len(scores),
        "fit_min": round(min(scores), 6), "fit_mean": round(sum(scores) / len(scores), 6),
        "fidelity": fidelity.passed, "fidelity_mean": round(fidelity.input_to_parts.mean, 6),
        "fidelity_p95": round(fidelity.input_to_parts.p95, 6), "fidelity_failures": list(fidelity.failures),
        "check": None if report is None else ("PASS" if report.passed else "FAIL"), "error": None,
    }


def run_item(path: Path, name: str, options, outdir: Path, key: str) -> dict:
    """Reconstruct ``path`` into ``outdir/.cache/<key>/out`` and return its record (plus
    ``seconds``); an input the pipeline refuses gives a record with ``error`` and ``kind``."""
    from polysim.commands.reconstruct import reconstruct_files

    t0 = time.perf_counter()
    staging = Path(outdir) / cache.CACHE / f".staging-{key}-{uuid.uuid4().hex[:8]}"
    try:
        out = reconstruct_files(Path(path), staging / "out", dataclasses.replace(options, quiet=True, overwrite=False),
                                name)
        record = record_of(out, name, path, key)
        (staging / cache.RECORD).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        cache.commit(staging, outdir, key)
    except PolysimError as exc:  # deterministic for these bytes and settings: cached like a result
        shutil.rmtree(staging, ignore_errors=True)
        record = failure(name, path, key, "input", str(exc))
        staging.mkdir(parents=True)
        (staging / cache.RECORD).write_text(json.dumps({**record, "seconds": None}, indent=1, sort_keys=True) + "\n")
        cache.commit(staging, outdir, key)
        return {**record, "seconds": time.perf_counter() - t0}
    except MemoryError:
        shutil.rmtree(staging, ignore_errors=True)
        return failure(name, path, key, "memory", "out of memory (the per-item memory cap)", time.perf_counter() - t0)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {**record, "seconds": time.perf_counter() - t0}


def failure(name: str, path: Path, key: str | None, kind: str, message: str, seconds: float = 0.0) -> dict:
    """The record of an item that produced nothing."""
    return {"name": name, "input": str(path), "key": key, "parts": None, "fit_min": None, "fit_mean": None,
            "fidelity": None, "fidelity_mean": None, "fidelity_p95": None, "fidelity_failures": None, "check": None,
            "error": message, "kind": kind, "seconds": seconds}


def set_memory_cap(megabytes: float | None) -> None:
    """Cap this process's address space (``RLIMIT_AS``): an allocation beyond it raises MemoryError."""
    if megabytes:
        import resource

        limit = int(megabytes * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
