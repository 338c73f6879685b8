"""Progress of a long phase: a bar on a terminal, one line in a log.

A :class:`Phase` draws a tqdm bar when its stream is a terminal (tqdm's own
``disable=None``: no bar on a pipe, a file or a CI log) and, when it is not,
prints one line as the phase ends — ``plan: 81 poses in 0.9 s`` — so that a
log keeps a record of every phase without a bar's carriage returns. Its
``total`` is known before the phase starts and is never raised afterwards, so
the bar's fraction only grows (work found on the way is counted apart, in the
postfix or the closing line).

>>> import io
>>> log = io.StringIO()
>>> with Phase("plan", total=3, unit="pose", file=log) as ph:
...     for _ in range(3):
...         ph.update()
...     ph.done("3 poses")
>>> log.getvalue().split(" in ")[0]
'plan: 3 poses'
"""

from __future__ import annotations

import sys
import time

__all__ = ["Phase"]


class Phase:
    """One phase of a long job (see the module docstring). ``enabled`` False
    (``--quiet``) draws and prints nothing; ``total`` None is a phase whose
    size is unknown until :meth:`start` gives it (a bar of steps counted as
    they come); ``initial`` counts work already done (a resumed run)."""

    def __init__(self, name: str, total: int | None = None, unit: str = "it", enabled: bool = True, file=None,
                 initial: int = 0):
        self.name = name
        self.enabled = enabled
        self.file = sys.stderr if file is None else file
        self.t0 = time.perf_counter()
        self.t1: float | None = None  # when it closed
        self.summary: str | None = None
        self.bar = None
        if enabled:
            from tqdm import tqdm

            # disable=None: tqdm draws no bar when the stream is not a terminal (logs, CI); we print a line instead
            self.bar = tqdm(total=total, initial=initial, unit=unit, desc=name, file=self.file, dynamic_ncols=True,
                            disable=None)

    def start(self, total: int):
        """Give the phase its size (before any step is counted) and return the
        function a step calls: the ``progress`` protocol of
        :func:`gonio.reduction.reducer.reduce_run` and
        :func:`gonio.acquisition.planner.make_plan`."""
        if self.bar is not None:
            self.bar.total = total
            self.bar.refresh()
        return self.update

    def update(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def postfix(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)

    def done(self, summary: str) -> None:
        """What the phase did, for its closing line (``NAME: SUMMARY in T s``)."""
        self.summary = summary

    @property
    def elapsed(self) -> float:
        """Seconds from its start to its close (or to now, while it runs)."""
        return (time.perf_counter() if self.t1 is None else self.t1) - self.t0

    def close(self) -> None:
        if self.t1 is None:
            self.t1 = time.perf_counter()
        bar, self.bar = self.bar, None
        if bar is None:
            return
        on_terminal = not bar.disable
        bar.close()
        if not on_terminal and self.summary is not None:
            print(f"{self.name}: {self.summary} in {self.elapsed:.1f} s", file=self.file, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        # a phase cut short by an error or Ctrl+C closes its bar but prints no line
        # claiming it finished
        if exc[0] is not None:
            self.summary = None
        self.close()
