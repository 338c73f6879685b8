"""A simulated light: on/off, a level, and an optional warm-up.

The light's output (a fraction of its full radiant intensity) is ``level``
when warm; with ``warmup_s`` > 0 it rises after switching on as
1 - (1 - warmup_start) exp(-t/warmup_s) on the rig clock (the usual first-order
rise of a halogen or LED source settling thermally).
"""

from __future__ import annotations

import math

from drivers.clock import Clock, VirtualClock
from drivers.devices import Light

__all__ = ["SimLight"]


class SimLight(Light):
    def __init__(self, name: str = "light", clock: Clock | None = None, warmup_s: float = 0.0, warmup_start: float = 0.8):
        super().__init__(name, clock or VirtualClock())
        self.warmup_s = float(warmup_s)
        self.warmup_start = float(warmup_start)
        self._on_since: float | None = None

    def _do_set(self, on: bool, level: float) -> None:
        if on and not self._on:
            self._on_since = self.clock.now()
        if not on:
            self._on_since = None

    def output(self, t: float | None = None) -> float:
        """Fraction of full radiant intensity emitted at rig time ``t`` (now by default)."""
        if not self._on or self._on_since is None:
            return 0.0
        t = self.clock.now() if t is None else t
        if self.warmup_s <= 0:
            return self._level
        age = max(0.0, t - self._on_since)
        return self._level * (1.0 - (1.0 - self.warmup_start) * math.exp(-age / self.warmup_s))
