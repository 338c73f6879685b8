"""Isotropic BRDF tables in half/difference angles, with per-bin statistics.

The bins (their edges, centres, the horizon, the measure; MERL's conventions) are
:mod:`gonio.physics.table.bins`'s, the per-bin statistics and their exact
merge :mod:`gonio.physics.table.stats`'s, the coverage and the filled layer
:mod:`gonio.physics.table.coverage`'s; this module is the table, and
re-exports their names.

The standard error of a bin's mean is the propagated one, sqrt(V)/W, where
the samples carried variances (a measurement: the noise of each pixel's
HDR-merged value), and otherwise the scatter estimate
sqrt(M2 / (W - W2/W) · W2/W²) (defined when the effective sample count W²/W2
exceeds 1). The scatter itself — the BRDF's variation across the bin plus
noise — is :meth:`BRDFTable.spread`, kept apart because it is not an
uncertainty of the mean.
"""

from __future__ import annotations

import math

import numpy as np

from gonio.physics._jit import threads
from gonio.physics.geometry import to_half_diff
from gonio.physics.table.bins import (  # noqa: F401 - the names a table's users imported from here
    _HALF_PI,
    MAX_TABLE_BINS,
    MERL_SHAPE,
    _check_shape,
    above_horizon,
    bin_angles,
    bin_edges,
    bin_index,
    bin_measure,
    bin_values,
    reachable_bins,
)
from gonio.physics.table.coverage import (  # noqa: F401
    REACHABLE_KEY,
    THETA_H_STEP_KEY,
    VARIANCE_KEY,
    VARIANCE_SHOT,
    FilledLayer,
    coverage_counts,
    fill_nearest,
    negative_means,
    reachable_coverage,
)
from gonio.physics.table.stats import _BAD_UNIT, _FIELDS, _accumulate, _accumulate_unit, _merge, _Stats  # noqa: F401

__all__ = [
    "MERL_SHAPE",
    "MAX_TABLE_BINS",
    "BRDFTable",
    "BinnedStatistics",
    "FilledLayer",
    "above_horizon",
    "bin_angles",
    "bin_edges",
    "bin_index",
    "bin_measure",
    "bin_values",
    "coverage_counts",
    "reachable_bins",
    "reachable_coverage",
    "REACHABLE_KEY",
    "THETA_H_STEP_KEY",
    "VARIANCE_KEY",
    "VARIANCE_SHOT",
    "fill_nearest",
    "negative_means",
]


class BinnedStatistics:
    """Per-bin statistics over a grid of bins of any number of axes, RGB: what the isotropic table
    (:class:`BRDFTable`) and the anisotropic one (:class:`gonio.physics.table.aniso.AnisoTable`) share — the
    accumulation, the exact merge, the standard errors, the coverage. A subclass gives the bins: ``_check``
    (the shape, checked) and the angles a bin index stands for.

    Attributes
    ----------
    count, sum_w, sum_w2, mean, m2, var_num : arrays of shape shape + (3,)
        See the module docstring. ``mean`` is meaningful only where ``measured``.
    """

    channels = 3

    #: the shape check of the table's bins (shape -> the checked tuple), set by each table class
    _check = None

    def __init__(self, shape, metadata: dict | None = None):
        self.shape = self._check(shape)
        full = self.shape + (self.channels,)
        self.count = np.zeros(full, dtype=np.int64)
        self.sum_w = np.zeros(full)
        self.sum_w2 = np.zeros(full)
        self.mean = np.zeros(full)
        self.m2 = np.zeros(full)
        self.var_num = np.zeros(full)
        self.metadata = dict(metadata or {})
        #: a flagged layer of estimates for unmeasured bins (FilledLayer), or None
        self.filled: FilledLayer | None = None

    # ------------------------------------------------------------------ state
    @property
    def n_bins(self) -> int:
        return int(np.prod(self.shape))

    @property
    def measured(self) -> np.ndarray:
        """Boolean mask, shape shape + (3,): the bins measured in each channel."""
        return self.count > 0

    def coverage(self, mask: np.ndarray | None = None) -> float:
        """Fraction of bins measured in every channel, among ``mask``'s bins
        (all bins by default; e.g. ``above_horizon(table.shape)``)."""
        full = np.all(self.measured, axis=-1)
        if mask is None:
            return float(np.mean(full))
        n = int(np.count_nonzero(mask))
        return float(np.count_nonzero(full & mask) / n) if n else 0.0

    def _field(self, name, where=None):
        a = getattr(self, name)
        return a if where is None else a[where]

    def _scatter_var(self, where=None):
        w = self._field("sum_w", where)
        has = w > 0
        ws = np.where(has, w, 1.0)
        # Effective sample count W²/W2 > 1 ⇔ W² > W2: only then does the
        # scatter estimate exist (a single sample has no scatter).
        dof = w - self._field("sum_w2", where) / ws
        ok = has & (dof > 1e-12 * ws)
        return has, ws, np.where(ok, self._field("m2", where) / np.where(ok, dof, 1.0), 0.0)

    def spread(self) -> np.ndarray:
        """Standard deviation of the samples within each bin (the BRDF's own
        variation across the bin plus noise), shape shape + (3,)."""
        has, _, var = self._scatter_var()
        return np.where(has, np.sqrt(np.maximum(var, 0.0)), 0.0)

    def std_error(self, kind: str = "auto", where=None) -> np.ndarray:
        """Standard error of each bin's mean, shape shape + (3,); 0 where unmeasured.

        kind "propagated": sqrt(Σ wᵢ² σᵢ²) / W from the samples' own variances
        (measurement noise); "scatter": from the spread of the samples,
        sqrt(var · W2) / W; "auto" (default): propagated where the samples
        carried variances, scatter elsewhere. ``where`` (a boolean mask or
        index of the shape + (3,) arrays) computes it for those entries only,
        1-D: a few measured bins of a MERL-size table cost little.
        """
        has, ws, var = self._scatter_var(where)
        scatter = var * self._field("sum_w2", where) / (ws * ws)
        var_num = self._field("var_num", where)
        propagated = var_num / (ws * ws)
        if kind == "scatter":
            v = scatter
        elif kind == "propagated":
            v = propagated
        elif kind == "auto":
            v = np.where(var_num > 0, propagated, scatter)
        else:
            raise ValueError(f"unknown standard-error kind {kind!r}; expected auto, propagated or scatter")
        return np.where(has, np.sqrt(np.maximum(v, 0.0)), 0.0)

    def _stats(self) -> _Stats:
        return _Stats(*(getattr(self, f).reshape(-1) for f in _FIELDS))

    def _set_stats(self, flat_idx, s: _Stats) -> None:
        for f in _FIELDS:
            getattr(self, f).reshape(-1)[flat_idx] = getattr(s, f)

    def copy(self):
        t = type(self)(self.shape, self.metadata)
        for f in _FIELDS:
            getattr(t, f)[...] = getattr(self, f)
        t.filled = self.filled  # frozen, its arrays never written to
        return t

    # --------------------------------------------------------- accumulation
    def add(self, index, values, weights=None, variances=None) -> None:
        """Accumulate samples into their bins (streaming, exact merge).

        Parameters
        ----------
        index : one integer array of shape (n,) per axis of the bins, e.g. (i, j, k) from :func:`bin_index`
        values : (n, 3) BRDF samples in 1/sr
        weights : (n,) or (n, 3) non-negative weights (1 by default); a
            weight of 0 leaves the sample out (e.g. a saturated channel)
        variances : (n,) or (n, 3) variance of each sample, if known
        """
        idx = [np.asarray(a, dtype=np.intp).reshape(-1) for a in index]
        if len(idx) != len(self.shape):
            raise ValueError(f"{len(idx)} index arrays for a table of {len(self.shape)} bin axes")
        i = idx[0]
        values = np.asarray(values, dtype=np.float64).reshape(len(i), self.channels)
        if not np.all(np.isfinite(values)):
            raise ValueError("sample values must be finite")
        n = len(i)
        w = np.ones((n, self.channels)) if weights is None else np.broadcast_to(
            np.asarray(weights, dtype=np.float64).reshape(n, -1), (n, self.channels))
        if not np.all(np.isfinite(w) & (w >= 0)):
            raise ValueError("sample weights must be finite and non-negative")
        var = np.zeros((n, self.channels)) if variances is None else np.broadcast_to(
            np.asarray(variances, dtype=np.float64).reshape(n, -1), (n, self.channels))
        if not np.all(np.isfinite(var) & (var >= 0)):
            raise ValueError("sample variances must be finite and non-negative")
        if n and any(a.min() < 0 or a.max() >= m for a, m in zip(idx, self.shape)):
            raise ValueError(f"bin indices out of range for a table of shape {self.shape}")
        keep = w > 0
        b = idx[0]
        for a, m in zip(idx[1:], self.shape[1:]):  # C order, as the isotropic ((i n_θd + j) n_φd + k)
            b = b * m + a
        flat = b[:, None] * self.channels + np.arange(self.channels)
        flat, values, w, var = flat[keep], values[keep], w[keep], var[keep]
        if flat.size == 0:
            return
        if _accumulate is not None:
            for f, dt in zip(_FIELDS, (np.int64,) + (np.float64,) * 5):
                a = getattr(self, f)
                if not (a.flags.c_contiguous and a.flags.writeable and a.dtype == dt):
                    setattr(self, f, np.array(a, dtype=dt, order="C"))  # so that the flat views below write through
            _accumulate(flat.reshape(-1), w.reshape(-1), values.reshape(-1), var.reshape(-1),
                        *(getattr(self, f).reshape(-1) for f in _FIELDS))
            return
        self._add_batch(flat, values, w, var)

    def _add_batch(self, flat, values, w, var) -> None:
        """The numpy form of the accumulation (the reference; used without numba):
        the batch's statistics per bin, merged into the table's (Chan et al.)."""
        uniq, inv = np.unique(flat, return_inverse=True)
        m = len(uniq)
        bw = np.bincount(inv, w, m)
        bmean = np.bincount(inv, w * values, m) / bw
        dev = values - bmean[inv]
        batch = _Stats(
            np.bincount(inv, None, m).astype(np.int64),
            bw,
            np.bincount(inv, w * w, m),
            bmean,
            np.bincount(inv, w * dev * dev, m),
            np.bincount(inv, w * w * var, m),
        )
        cur = _Stats(*(getattr(self, f).reshape(-1)[uniq] for f in _FIELDS))
        self._set_stats(uniq, _merge(cur, batch))

    def add_unit(self, flat, values, variances) -> int:
        """Accumulate samples of unit weight, one channel each: ``flat`` indexes the flattened shape + (3,)
        arrays ((bin index) · 3 + channel; entries < 0 are skipped), ``values`` and ``variances`` (n,).
        The same as :meth:`add` of those samples with a one-hot weight on their channel, bit for bit, in
        parallel where numba is installed. Returns the number of samples added."""
        flat = np.asarray(flat, dtype=np.int64).reshape(-1)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        variances = np.asarray(variances, dtype=np.float64).reshape(-1)
        if not (values.shape == variances.shape == flat.shape):
            raise ValueError(f"add_unit: {flat.size} indices, {values.size} values and {variances.size} variances")
        if _accumulate_unit is None:
            keep = flat >= 0
            n = int(np.count_nonzero(keep))
            if n and int(flat.max()) >= self.n_bins * self.channels:
                raise ValueError(f"bin indices out of range for a table of shape {self.shape}")
            v, s2 = values[keep], variances[keep]
            if not (np.all(np.isfinite(v)) and np.all(np.isfinite(s2) & (s2 >= 0))):
                raise ValueError(_BAD_UNIT.format(shape=self.shape))
            if n == 0:
                return 0
            i, c = np.divmod(flat[keep], self.channels)
            w = np.zeros((n, self.channels))
            w[np.arange(n), c] = 1.0
            self.add(np.unravel_index(i, self.shape), np.repeat(v[:, None], self.channels, axis=1),
                     weights=w, variances=np.repeat(s2[:, None], self.channels, axis=1))
            return n
        for f, dt in zip(_FIELDS, (np.int64,) + (np.float64,) * 5):
            a = getattr(self, f)
            if not (a.flags.c_contiguous and a.flags.writeable and a.dtype == dt):
                setattr(self, f, np.array(a, dtype=dt, order="C"))  # so that the flat views below write through
        n = _accumulate_unit(flat, values, variances, *(getattr(self, f).reshape(-1) for f in _FIELDS), threads())
        if n < 0:
            raise ValueError(_BAD_UNIT.format(shape=self.shape))
        return int(n)

    def merge(self, other):
        """A new table holding the samples of both (exact merge); kinds and shapes must match."""
        if type(other) is not type(self):
            raise ValueError(f"cannot merge a {type(self).__name__} and a {type(other).__name__}")
        if other.shape != self.shape:
            raise ValueError(f"cannot merge tables of shapes {self.shape} and {other.shape}")
        out = type(self)(self.shape, self.metadata)
        merged = _merge(self._stats(), other._stats())
        out._set_stats(slice(None), merged)
        return out

    #: the per-entry statistics, in the order :meth:`entries` and :meth:`merge_entries` use
    STATISTICS = _FIELDS

    def entries(self) -> tuple[np.ndarray, dict]:
        """The entries this table holds, as (flat_idx, {statistic: values}) into the flattened shape + (3,)
        arrays: a table of a few poses, sent or kept, at a few percent of a MERL-size table's 210 MB. An
        unmeasured entry holds 0 in every statistic, so :meth:`merge_entries` of these into an empty table
        gives this table back exactly."""
        idx = np.flatnonzero(self.count.reshape(-1) > 0)
        return idx, {f: getattr(self, f).reshape(-1)[idx] for f in _FIELDS}

    def merge_entries(self, flat_idx, stats: dict) -> None:
        """Merge in place another table's statistics given only at the entries it holds: ``flat_idx`` into
        the flattened shape + (3,) arrays, ``stats`` {field: values there} (count, sum_w, sum_w2, mean, m2,
        var_num). The result is :meth:`merge`'s, bit for bit: where the other table holds nothing the merge
        leaves each value as it is (a + 0, a + δ·0), so only its own entries need the arithmetic — a chunk
        of a few poses fills a few percent of a MERL-size table."""
        idx = np.asarray(flat_idx, dtype=np.intp)
        mine = _Stats(*(getattr(self, f).reshape(-1)[idx] for f in _FIELDS))
        other = _Stats(*(np.asarray(stats[f]) for f in _FIELDS))
        self._set_stats(idx, _merge(mine, other))



class BRDFTable(BinnedStatistics):
    """An isotropic half/difference BRDF table with per-bin statistics, RGB.

    Parameters
    ----------
    shape : (n_θh, n_θd, n_φd), MERL's (90, 90, 180) by default
    metadata : a JSON-serialisable dict recorded with the table (its source,
        the material, the software version, …)

    Attributes
    ----------
    count, sum_w, sum_w2, mean, m2, var_num : arrays of shape shape + (3,)
        See the module docstring. ``mean`` is meaningful only where ``measured``.
    """

    _check = staticmethod(_check_shape)

    def __init__(self, shape=MERL_SHAPE, metadata: dict | None = None):
        super().__init__(shape, metadata)
        # Set by the MERL reader: the stored values the table was read from,
        # written back verbatim while the table still holds exactly their values
        # (see gonio.physics.table.formats and docs/decisions/0004).
        self._merl_stored: np.ndarray | None = None

    def copy(self) -> BRDFTable:
        t = super().copy()
        t._merl_stored = self._merl_stored  # never written to; the writer checks it still applies
        return t

    # ------------------------------------------------------- analytic fill
    @classmethod
    def from_material(cls, material, shape=MERL_SHAPE, metadata: dict | None = None, chunk: int = 1 << 18,
                      samples: int = 1):
        """A table of ``material.eval`` over every bin (φh = 0; isotropic): the
        values of :func:`bin_values` (see there: the bin centre by default,
        the bin average with ``samples`` > 1).

        The bins filled are those of :func:`above_horizon` (some pair above
        the surface), each with one exact sample (standard error 0). The
        others stand for no physical configuration: they stay unmeasured
        (negative in a MERL file), so that lookups and interpolation never
        mistake them for a measured 0.
        """
        t = cls(shape, metadata)
        values = bin_values(material, t.shape, samples=samples, chunk=chunk)
        value = "bin centre" if samples == 1 else f"bin average, {int(samples)}³ Gauss-Legendre points"
        t.metadata = {"source": "analytic", "uncertainty": "none", "bin_value": value,
                      "samples_per_axis": int(samples), **(metadata or {})}
        upc = above_horizon(t.shape)[..., None]
        t.mean[...] = values
        t.count[...] = upc
        t.sum_w[...] = upc
        t.sum_w2[...] = upc
        return t

    # --------------------------------------------------------------- lookup
    def lookup(self, wi, wo, method: str = "nearest") -> tuple[np.ndarray, np.ndarray]:
        """Table values at direction pairs.

        Parameters
        ----------
        wi, wo : (..., 3) unit vectors, local frame
        method : "nearest" (the bin the pair falls in, as MERL's reader picks
            it) or "trilinear" (between the bins' centres; φd periodic; only
            measured neighbours count, their weights renormalised)

        Returns
        -------
        values : (..., 3) in 1/sr; 0 where either direction is below the
            surface (the BRDF is 0 there) and where no value is known
        valid : (..., 3) bool, False where no measured bin supplies a value
        """
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        wi, wo = np.broadcast_arrays(wi, wo)
        lead = wi.shape[:-1]
        above = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        th, _, td, pd = to_half_diff(wi, wo)
        measured = self.measured
        if method == "nearest":
            i, j, k = bin_index(th, td, pd, self.shape)
            vals = self.mean[i, j, k]
            valid = measured[i, j, k]
        elif method == "trilinear":
            nh, nd, nphi = self.shape
            # Positions in index space where bin n's centre is at n (hence the
            # - ½): the nodes are the angles the bins stand for. θh and θd hold
            # the end bins' values beyond the outer centres; φd is periodic.
            u = np.clip(np.sqrt(np.clip(th, 0, _HALF_PI) / _HALF_PI) * nh - 0.5, 0, nh - 1)
            v = np.clip(np.clip(td, 0, _HALF_PI) / _HALF_PI * nd - 0.5, 0, nd - 1)
            x = np.mod(np.mod(pd, math.pi) / math.pi * nphi - 0.5, nphi)
            i0 = np.minimum(np.floor(u).astype(np.intp), max(nh - 2, 0))
            j0 = np.minimum(np.floor(v).astype(np.intp), max(nd - 2, 0))
            k0 = np.floor(x).astype(np.intp) % nphi
            fu, fv, fx = u - i0, v - j0, x - np.floor(x)
            acc = np.zeros(lead + (self.channels,))
            wsum = np.zeros(lead + (self.channels,))
            for di, wu in ((0, 1 - fu), (1, fu)):
                ii = np.minimum(i0 + di, nh - 1)
                for dj, wv in ((0, 1 - fv), (1, fv)):
                    jj = np.minimum(j0 + dj, nd - 1)
                    for dk, wx in ((0, 1 - fx), (1, fx)):
                        kk = (k0 + dk) % nphi
                        wgt = (wu * wv * wx)[..., None] * measured[ii, jj, kk]
                        acc += wgt * self.mean[ii, jj, kk]
                        wsum += wgt
            # Guard: all eight neighbours unmeasured (or zero-weight): no value.
            valid = wsum > 1e-12
            vals = np.where(valid, acc / np.where(valid, wsum, 1.0), 0.0)
        else:
            raise ValueError(f"unknown lookup method {method!r}; expected 'nearest' or 'trilinear'")
        vals = np.where(valid & above[..., None], vals, 0.0)
        valid = valid | ~above[..., None]
        return vals, valid
