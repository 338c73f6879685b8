"""Small numerical helpers shared by the physics modules.

Every physics function computes in one floating dtype: float64 unless every
array input is float32 (or float16, promoted to float32). Guards take their
thresholds from that dtype, so a float32 evaluation is guarded as carefully as
a float64 one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["float_dtype", "as_float", "clamp_unit", "safe_sqrt", "tiny", "huge"]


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
