"""numba, where it is installed, for the few loops numpy cannot vectorise.

numba is a dependency (decision 0014); this guard keeps gonio importable
where it cannot be installed, and ``GONIO_NO_JIT=1`` turns every compiled
path off (the numpy forms remain the references the tests compare with).
"""

from __future__ import annotations

import os

try:
    import numba as _nb
except ImportError:  # pragma: no cover
    _nb = None

AVAILABLE = _nb is not None and os.environ.get("GONIO_NO_JIT", "") not in ("1", "true", "yes")

#: numpy's floating-point semantics (no ZeroDivisionError checks, which also
#: keep LLVM from vectorising), no bounds checks, cached beside the module
OPTIONS = dict(error_model="numpy", boundscheck=False, cache=True)


def jit(fn):
    """``fn`` compiled with :data:`OPTIONS`, or None without numba (the caller
    then takes its numpy path)."""
    if not AVAILABLE:
        return None
    return _nb.njit(**OPTIONS)(fn)


def pjit(fn):
    """``fn`` compiled to run its ``prange`` loops on every core numba has (or None without numba)."""
    if not AVAILABLE:
        return None
    return _nb.njit(parallel=True, nogil=True, **OPTIONS)(fn)  # nogil: other threads (a decode) run meanwhile


#: numba's parallel range where it is available, Python's range otherwise (a pjit function's source runs
#: uncompiled only in a test of it)
prange = _nb.prange if _nb is not None else range


def threads() -> int:
    """How many threads numba's parallel loops use (1 without numba)."""
    return int(_nb.get_num_threads()) if AVAILABLE else 1


class serial:
    """A context in which numba's parallel loops run on one thread (restored after): for many small calls,
    where waking the pool costs more than the loop (gonio fit's coarse starts; under pytest-xdist, where two
    processes' pools share two cores, 5 to 8 times more)."""

    def __enter__(self):
        self._n = threads()
        if AVAILABLE:
            _nb.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        if AVAILABLE:
            _nb.set_num_threads(self._n)
        return False
