"""Small numerical helpers shared by the physics modules.

Every physics function computes in one floating dtype: float64 unless every
array input is float32 (or float16, promoted to float32). Guards take their
thresholds from that dtype, so a float32 evaluation is guarded as carefully as
a float64 one.

Non-finite input (docs/decisions/0023-non-finite-physics-input.md). The rule "no NaN or
inf leaves a public function" is for finite input. A direction with a NaN or
an infinite component has no BRDF value: every BRDF evaluation (``eval`` and
``specular`` of the models, on the compiled and the numpy path alike) returns
NaN in all channels for that pair, silently (no RuntimeWarning), and computes
every other pair of the batch as if it were alone. NaN, not 0: 0 is a valid
BRDF value (a direction below the surface), so it would pass a bad direction
off as a measurement; and not an exception, so that one bad pixel direction
does not lose a frame's million good ones. :func:`finite_directions` and
:func:`nan_where` implement it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["float_dtype", "as_float", "clamp_unit", "safe_sqrt", "tiny", "huge", "finite_directions", "nan_where"]


def float_dtype(*arrays) -> np.dtype:
    """The floating dtype a computation on ``arrays`` runs in.

    float32 when every array-valued input is float32 or float16, float64
    otherwise (integers, Python scalars and float64 all give float64 unless an
    explicit float32 array is present and nothing wider is).
    """
    dts = [np.asarray(a).dtype for a in arrays if isinstance(a, np.ndarray | np.generic)]
    if dts and all(dt in (np.float32, np.float16) for dt in dts):
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def as_float(x, dtype: np.dtype) -> np.ndarray:
    """``x`` as an array of ``dtype`` (no copy when it already is one)."""
    return np.asarray(x, dtype=dtype)


def tiny(dtype) -> float:
    """Smallest positive normal number of ``dtype``: the floor of divisors."""
    return float(np.finfo(dtype).tiny)


def huge(dtype) -> float:
    """Largest finite number of ``dtype``: stands in for +inf of a divergent limit."""
    return float(np.finfo(dtype).max)


def clamp_unit(x: np.ndarray) -> np.ndarray:
    """Clamp to [-1, 1].

    A dot product or a cosine of unit vectors can land a rounding step outside
    [-1, 1]; acos of it is NaN and sqrt(1 - x²) of it is NaN.
    """
    return np.clip(x, -1.0, 1.0)


def safe_sqrt(x: np.ndarray) -> np.ndarray:
    """sqrt(max(x, 0)): for quantities that are non-negative in exact arithmetic
    (1 - cos², sums of squares minus a square) but may round a step below 0."""
    return np.sqrt(np.maximum(x, 0.0))


_UP = np.array([0.0, 0.0, 1.0])


def finite_directions(wi, wo, dtype):
    """``(wi, wo, bad)`` for a BRDF evaluation under the non-finite rule (module
    docstring): the directions as ``dtype`` arrays with every non-finite one
    replaced by the normal (so no guard sees a NaN and nothing warns), and
    ``bad``, the broadcast mask of the pairs that held one — None when none did
    (the common case costs one ``isfinite`` pass)."""
    wi = as_float(wi, dtype)
    wo = as_float(wo, dtype)
    fi = np.isfinite(wi).all(axis=-1)
    fo = np.isfinite(wo).all(axis=-1)
    if fi.all() and fo.all():
        return wi, wo, None
    up = _UP.astype(dtype)
    wi = np.where(fi[..., None], wi, up)
    wo = np.where(fo[..., None], wo, up)
    return wi, wo, ~(fi & fo)


def nan_where(out: np.ndarray, bad) -> np.ndarray:
    """``out`` (..., channels) with NaN in every channel of the pairs ``bad`` marks (None: ``out`` as it is)."""
    if bad is None:
        return out
    return np.where(bad[..., None], out.dtype.type(np.nan), out)
