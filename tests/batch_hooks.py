"""Item functions for the batch tests: each misbehaves on the item it names, else runs the real one.
Workers import them by name (this folder is on the path pytest gives its subprocesses)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from polysim.batch.work import run_item


def hang(path, name, options, outdir, key):
    while name == "hang":
        time.sleep(3600)
    return run_item(path, name, options, outdir, key)


def hog(path, name, options, outdir, key):
    if name == "hog":
        blob = bytearray(64 << 30)  # far beyond the test's memory cap
        return {"never": len(blob)}
    return run_item(path, name, options, outdir, key)


def killed_once(path, name, options, outdir, key):
    """On item "victim", the first attempt writes ``victim.started`` (with its pid) beside the output
    folder and then waits to be killed; later attempts run normally."""
    marker = Path(outdir).parent / "victim.started"
    if name == "victim" and not marker.exists():
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(str(os.getpid()))
        tmp.rename(marker)  # the test reads a whole pid or nothing
        while True:
            time.sleep(3600)
    return run_item(path, name, options, outdir, key)
