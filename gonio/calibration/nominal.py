"""Keep nominal what a calibration cannot tell from it (issue 14, decision 0020).

A geometric calibration estimates deviations d from the rig's drawing (axis
zeros, the sample's tilt and offset, the lamp's place, the focal length),
each with a standard uncertainty σ. An estimate with |d| < k σ (k = 2: a
Gaussian estimate of a zero deviation lands there 95 % of the time) is not
evidence that the rig differs from its drawing, and applying it would make
an ideal rig worse by d; such a parameter keeps its nominal value and the
others are refitted with it held there, until every parameter still free is
significant (a backward elimination; Draper & Smith, *Applied Regression
Analysis*, 3rd ed., §15.2). Each parameter's reported σ is the one of the
fit with every parameter free (its marginal uncertainty, which includes its
correlation with those held), so a kept-nominal value is stated as uncertain
as it is.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["K_SIGNIFICANT", "keep_nominal", "nominal_note"]

#: an estimate moves the geometry only when |d| ≥ K_SIGNIFICANT σ
K_SIGNIFICANT = 2.0


def keep_nominal(d, sd, refit: Callable[[np.ndarray], np.ndarray], k: float = K_SIGNIFICANT):
    """Backward elimination of the insignificant deviations.

    Parameters
    ----------
    d : (n,) the deviations from nominal of the fit with every parameter free
    sd : (n,) their standard uncertainties (inf: not observable, always held)
    refit : free mask (n,) bool → (n,) deviations of the fit with the others
        held at 0 (nominal)
    k : the significance threshold in σ

    Returns
    -------
    (deviations (n,), held mask (n,)): held entries are exactly 0.

    >>> keep_nominal([0.1, 5.0], [1.0, 1.0], lambda free: np.where(free, [0.0, 4.9], 0.0))
    (array([0. , 4.9]), array([ True, False]))
    """
    d = np.asarray(d, dtype=np.float64).copy()
    sd = np.asarray(sd, dtype=np.float64)
    free = np.ones(d.shape, dtype=bool)
    while True:
        # not significant, or not observable (σ inf, or nan from a singular fit: treated as unknown)
        weak = free & ~(np.abs(d) >= k * sd)
        if not weak.any():
            break
        free &= ~weak
        d = np.asarray(refit(free.copy()), dtype=np.float64) if free.any() else np.zeros_like(d)
        d[~free] = 0.0
    return d, ~free


def nominal_note(k: float = K_SIGNIFICANT) -> str:
    """The words printed beside a parameter kept at its nominal value."""
    return f"consistent with nominal (|d| < {k:g}σ): nominal kept"
