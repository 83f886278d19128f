"""Progress on stderr: stage names and a bar for long loops; silent when quiet."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, TextIO


@dataclass
class Progress:
    """Reports stage starts/ends and loop progress. ``Progress(quiet=True)`` prints nothing.

    Stage timings (seconds) are recorded in ``timings`` whether quiet or not.
    """

    quiet: bool = False
    stream: TextIO = field(default_factory=lambda: sys.stderr)
    timings: dict[str, float] = field(default_factory=dict)

    def message(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.stream, flush=True)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time a stage and print ``[name] ...`` / ``[name] done in Xs``."""
        self.message(f"[{name}] ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.timings[name] = self.timings.get(name, 0.0) + dt
            self.message(f"[{name}] done in {dt:.2f} s")

    def bar(self, done: int, total: int, label: str = "", width: int = 30) -> None:
        """Redraw a one-line bar (``done`` of ``total``); call with done == total to finish the line."""
        if self.quiet or total <= 0:
            return
        frac = min(1.0, done / total)
        fill = int(round(width * frac))
        end = "\n" if done >= total else ""
        print(f"\r  {label} [{'#' * fill}{'.' * (width - fill)}] {done}/{total}", end=end,
              file=self.stream, flush=True)
