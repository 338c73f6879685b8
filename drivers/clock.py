"""Clocks: where devices read time and how they wait.

Every wait of every device goes through a :class:`Clock`, injected at
construction, so that the simulator runs on a :class:`VirtualClock` (waits
advance it, the wall clock is never slept on) and real drivers run on
:class:`WallClock`.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod

__all__ = ["Clock", "WallClock", "VirtualClock"]


class Clock(ABC):
    """A source of time in seconds, and a way to let time pass."""

    @abstractmethod
    def now(self) -> float:
        """Seconds since an arbitrary origin (monotonic)."""

    @abstractmethod
    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass (>= 0)."""


class WallClock(Clock):
    """Real time: time.monotonic and time.sleep."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock(Clock):
    """Simulated time: starts at ``start`` and moves only when slept on.

    Thread-safe: concurrent sleeps each advance the clock by their own amount.

    >>> c = VirtualClock()
    >>> c.sleep(2.5); c.now()
    2.5
    """

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep(self, seconds: float) -> None:
        if not seconds >= 0:
            raise ValueError(f"cannot sleep a negative or NaN time: {seconds!r}")
        with self._lock:
            self._t += float(seconds)

    def advance_to(self, t: float) -> None:
        """Move the clock forward to ``t`` (no-op if it is already past)."""
        with self._lock:
            self._t = max(self._t, float(t))
