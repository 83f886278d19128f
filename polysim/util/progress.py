"""Progress on stderr: on a terminal, stage names and a redrawn bar with an ETA for long loops; in a
log file (not a TTY), one line per finished stage and no redraws; silent when quiet."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, TextIO


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a file
        return False


@dataclass
class Progress:
    """Reports stages and loop progress. ``Progress(quiet=True)`` prints nothing.

    ``tty`` (default: whether ``stream`` is a terminal) chooses the terminal form (a start line per
    stage, a bar redrawn with ``\\r`` and an ETA) or the log form (``[name] done in X s`` per stage,
    no bars). Stage timings (seconds) are recorded in ``timings`` whether quiet or not.
    """

    quiet: bool = False
    stream: TextIO = field(default_factory=lambda: sys.stderr)
    timings: dict[str, float] = field(default_factory=dict)
    tty: bool | None = None
    _bar_start: dict[str, float] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.tty is None:
            self.tty = _is_tty(self.stream)

    def message(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.stream, flush=True)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time a stage; print ``[name] ...`` at its start (terminal only) and ``[name] done in X s``."""
        if self.tty:
            self.message(f"[{name}] ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.timings[name] = self.timings.get(name, 0.0) + dt
            self.message(f"[{name}] done in {dt:.2f} s")

    def bar(self, done: int, total: int, label: str = "", width: int = 30) -> None:
        """Redraw a one-line bar with an ETA (``done`` of ``total``; done == total ends the line).
        Terminal only: a log file gets the stage lines, not hundreds of redraws."""
        if self.quiet or total <= 0 or not self.tty:
            return
        now = time.perf_counter()
        start = self._bar_start.setdefault(label, now)
        frac = min(1.0, done / total)
        fill = int(round(width * frac))
        if done >= total:
            self._bar_start.pop(label, None)
            tail, end = f" {now - start:.1f} s", "\n"
        else:
            eta = (now - start) * (total - done) / done if done > 0 else None
            tail, end = (f" ETA {eta:.0f} s" if eta is not None else ""), ""
        print(f"\r  {label} [{'#' * fill}{'.' * (width - fill)}] {done}/{total}{tail}\033[K", end=end,
              file=self.stream, flush=True)
