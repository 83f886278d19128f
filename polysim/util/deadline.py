"""A wall-clock budget for a search that can stop early and return its best result so far."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field


@dataclass
class Deadline:
    """``seconds`` of wall clock from creation (``None`` = no limit); ``hit`` records whether a
    search was cut short by it, so the caller can say so once.

    Runs without a limit never read the clock in a way that changes a result, so they stay
    byte-identical; a run that hits the limit depends on the machine's speed.
    """

    seconds: float | None = None
    start: float = field(default_factory=time.monotonic)
    hit: bool = False

    def remaining(self) -> float:
        """Seconds left (``inf`` without a limit, never negative)."""
        if self.seconds is None:
            return math.inf
        return max(0.0, self.seconds - (time.monotonic() - self.start))

    def expired(self) -> bool:
        """True (and ``hit`` set) once the budget is spent; always False without a limit."""
        if self.seconds is None or self.remaining() > 0.0:
            return False
        self.hit = True
        return True
