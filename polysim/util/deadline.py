"""A wall-clock budget for a search that can stop early and return its best result so far."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Deadline:
    """``seconds`` of wall clock from creation (``None`` = no limit); ``hit`` records whether a
    search was cut short by it, so the caller can say so once.

    Runs without a limit never read the clock in a way that changes a result, so they stay
    byte-identical; a run that hits the limit depends on the machine's speed. ``clock`` is the
    time source in seconds (tests pass a counter instead of the wall clock).
    """

    seconds: float | None = None
    clock: Callable[[], float] = field(default=time.monotonic, repr=False)
    start: float | None = None
    hit: bool = False

    def __post_init__(self) -> None:
        if self.start is None:
            self.start = self.clock()

    def remaining(self) -> float:
        """Seconds left (``inf`` without a limit, never negative)."""
        if self.seconds is None:
            return math.inf
        return max(0.0, self.seconds - (self.clock() - self.start))

    def expired(self) -> bool:
        """True (and ``hit`` set) once the budget is spent; always False without a limit."""
        if self.seconds is None or self.remaining() > 0.0:
            return False
        self.hit = True
        return True

    def portion(self, fraction: float) -> "Deadline":
        """A budget of ``fraction`` of what is left, on the same clock, for a stage that must leave
        time to the ones after it (report its ``hit`` with :meth:`absorb`)."""
        return Deadline(None if self.seconds is None else fraction * self.remaining(), self.clock)

    def absorb(self, part: "Deadline") -> None:
        """Record that ``part`` (from :meth:`portion`) was cut short."""
        self.hit |= part.hit


def expired(deadline: Deadline | None) -> bool:
    """``deadline.expired()``, False for no deadline (the stages take ``None`` for no limit)."""
    return deadline is not None and deadline.expired()


def portion(deadline: Deadline | None, fraction: float) -> Deadline | None:
    """``deadline.portion(fraction)``, None for no deadline."""
    return None if deadline is None else deadline.portion(fraction)
