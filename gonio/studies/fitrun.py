"""A fit that knows where each bin's samples lay (``gonio fit TABLE --run RUN``; issue 18, decision 0032).

A measured bin holds the BRDF averaged over its own pixels, which do not spread evenly within it; the fit of
:mod:`gonio.studies.fit` takes the model at the bin's centre. On the simulated rigs that difference moves the
fitted parameters by a few per cent, far beyond their standard errors. Given the run the table was reduced
from, each bin's correction c = (the model averaged over the bin's own pixels) / (the model at its centre) is
computed for the current fit — :func:`gonio.studies.truth.truth_as_measured`, the very pixels and bins the
reducer took — and the model refitted with its centre values times c. c depends on the model only through its
curvature across a bin, so each round shrinks the step by a factor of a few hundred (measured on both test
rigs: 96, 0.24, 0.001 standard errors of α on the sphere); the rounds stop when one moves every parameter by
under 0.3 of its standard error, which leaves the fit within a hundredth of one of where more rounds go. For
χ² on a reducer's table, each round also takes the bins' variances at its model (the reweighting of
:mod:`gonio.studies.fit`), so one loop converges both.
"""

from __future__ import annotations

import numpy as np

from gonio.studies.compare import material_table
from gonio.studies.fit import CUTOFF_DEG, fit_table, small_step
from gonio.studies.truth import truth_as_measured

__all__ = ["fit_with_run"]


def fit_with_run(table, family, run, rig, cal, noise, metric: str = "log", channels: str = "rgb", bounds=None,
                 cutoff_deg: float = CUTOFF_DEG, source: str = "TABLE", rounds: int = 4):
    """The fit of ``table`` with each bin's pixel-average correction from ``run`` (see the module docstring).
    Returns (result, the parameter vectors of each round, starting with the uncorrected fit's)."""
    r = fit_table(table, family, metric, channels, bounds, cutoff_deg, source, reweight=False)  # the rounds do it
    history = [r.x.copy()]
    for _ in range(max(1, int(rounds))):
        model = r.model
        avg, has = truth_as_measured(run, rig, model, cal, noise)
        centre = material_table(model, tuple(table.shape))
        ok = has & (centre > 0) & (avg > 0)
        corr = np.where(ok, avg / np.where(ok, centre, 1.0), 1.0)
        # the χ² variances at this round's model too, where the table's follow its means (fit's docstring)
        new = fit_table(table, family, metric, channels, bounds, cutoff_deg, source, correction=corr, x0=r.x,
                        variance_at=model)
        history.append(new.x.copy())
        done = small_step(new, r.x)
        r = new
        if done:
            break
    r.metrics = {**r.metrics, "rounds": len(history) - 1}
    return r, history


