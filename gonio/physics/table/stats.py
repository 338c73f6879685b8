"""Per-bin statistics of a table: how samples are accumulated and tables merged.

Statistics. Per bin and channel a table keeps the sample count, the sum of
weights W, the sum of squared weights W2, the weighted mean, the weighted sum
of squared deviations M2, and the propagated variance numerator
V = Σ wᵢ² σᵢ² of samples that carry their own variance σᵢ². Batches are
accumulated and tables merged with the exact pairwise update of Chan, Golub &
LeVeque ("Algorithms for Computing the Sample Variance", 1983; weighted form
of D. H. D. West, CACM 22(9), 1979), so a table built from parts equals one
built at once up to rounding. A bin with count 0 is unmeasured in that
channel: its mean is not a value and is never exported as one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gonio.physics._jit import jit, pjit
from gonio.physics._jit import prange as _prange

#: the statistics a table keeps per bin and channel, in this order
_FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


@dataclass(frozen=True)
class _Stats:
    """Per-bin statistics of a batch or a table, flattened to 1-D over the bins touched."""

    count: np.ndarray
    sum_w: np.ndarray
    sum_w2: np.ndarray
    mean: np.ndarray
    m2: np.ndarray
    var_num: np.ndarray


def _merge(a: _Stats, b: _Stats) -> _Stats:
    """Exact pairwise merge (Chan et al. 1983, weighted): bins with W = 0 stay empty."""
    w = a.sum_w + b.sum_w
    has = w > 0
    ws = np.where(has, w, 1.0)
    delta = b.mean - a.mean
    mean = np.where(has, a.mean + delta * (b.sum_w / ws), 0.0)
    m2 = np.where(has, a.m2 + b.m2 + delta * delta * (a.sum_w * b.sum_w / ws), 0.0)
    return _Stats(a.count + b.count, w, a.sum_w2 + b.sum_w2, mean, m2, a.var_num + b.var_num)


def _accumulate_py(flat, w, x, var, count, sum_w, sum_w2, mean, m2, var_num):  # pragma: no cover - compiled
    """Add samples one at a time, in order, with West's weighted update
    (D. H. D. West, CACM 22(9), 1979): W' = W + w, δ = x - mean,
    mean += δ w / W', M2 += W δ (δ w / W'). Equal to the batch form followed
    by the pairwise merge up to rounding, in O(n) and without a sort. Every
    w > 0 here (the caller drops zero weights), so W' > 0."""
    for s in range(flat.shape[0]):
        b = flat[s]
        ws = w[s]
        w_old = sum_w[b]
        w_new = w_old + ws
        d = x[s] - mean[b]
        r = d * ws / w_new
        mean[b] += r
        m2[b] += w_old * d * r
        sum_w[b] = w_new
        sum_w2[b] += ws * ws
        var_num[b] += ws * ws * var[s]
        count[b] += 1


_accumulate = jit(_accumulate_py)


def _accumulate_unit_py(flat, x, var, count, sum_w, sum_w2, mean, m2, var_num, parts):  # pragma: no cover
    """:func:`_accumulate_py` for unit weights, skipping samples with ``flat`` < 0, in parallel: part p of
    ``parts`` updates only the entries in its p-th contiguous range, each in the samples' order, so every
    entry sees its samples in the same order as the serial loop, and the result is that loop's bit for bit
    (W' = W + 1; δ w / W' = δ / W'). Each part reads all samples (a sequential scan) and writes its own
    range of the table (random access): two cores halve the part that costs. Returns −1 (nothing added)
    if an index is out of range or a value or variance is not finite (or a variance negative), else the
    number of samples added."""
    total = count.shape[0]
    n = flat.shape[0]
    bad = 0
    added = 0
    for s in range(n):  # checked before anything is written: a bad batch leaves the table as it was
        b = flat[s]
        ok = (b < total) & np.isfinite(x[s]) & np.isfinite(var[s]) & (var[s] >= 0.0)
        bad += (b >= 0) & ~ok
        added += b >= 0
    if bad:
        return -1
    span = (total + parts - 1) // parts
    for part in _prange(parts):
        lo = part * span
        hi = min(total, lo + span)
        for s in range(n):
            b = flat[s]
            if b < lo or b >= hi:
                continue
            w_new = sum_w[b] + 1.0
            d = x[s] - mean[b]
            r = d * 1.0 / w_new
            mean[b] += r
            m2[b] += sum_w[b] * d * r
            sum_w[b] = w_new
            sum_w2[b] += 1.0
            var_num[b] += 1.0 * 1.0 * var[s]
            count[b] += 1
    return added


_accumulate_unit = pjit(_accumulate_unit_py)
_BAD_UNIT = ("samples not added: a bin index out of range for a table of shape {shape}, a value that is not finite "
             "or a variance that is not finite and non-negative")
