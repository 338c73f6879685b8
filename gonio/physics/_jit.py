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
