"""Isotropic BRDF tables in half/difference angles, with per-bin statistics.

The bins are those of the MERL database (Matusik et al. 2003), at any
resolution (n_θh, n_θd, n_φd), MERL's being (90, 90, 180):

* θh ∈ [0, π/2] with the square-root mapping: bin i starts at (i/n_θh)² π/2,
  so bins are dense near the specular peak;
* θd ∈ [0, π/2], linear: bin j starts at j (π/2)/n_θd;
* φd ∈ [0, π), linear, after the reciprocity fold (φd < 0 → φd + π):
  bin k starts at k π/n_φd.

The angle a bin stands for is its start (the convention of the public tools
that fill MERL tables from analytic models), and the index of an angle is
floor(position in bins + :data:`BIN_EPS`): the small offset makes
index → angle → index the identity for every bin even after the rounding of a
round trip through direction vectors, which would otherwise drop a bin's own
start angle into its neighbour about a third of the time. It moves every bin
edge by 1e-9 of a bin width, far below any angular resolution. φd wraps (its
domain is periodic: φd = π is φd = 0), θh and θd are clamped.

Statistics. Per bin and channel a table keeps the sample count, the sum of
weights W, the sum of squared weights W2, the weighted mean, the weighted sum
of squared deviations M2, and the propagated variance numerator
V = Σ wᵢ² σᵢ² of samples that carry their own variance σᵢ². Batches are
accumulated and tables merged with the exact pairwise update of Chan, Golub &
LeVeque ("Algorithms for Computing the Sample Variance", 1983; weighted form
of D. H. D. West, CACM 22(9), 1979), so a table built from parts equals one
built at once up to rounding. A bin with count 0 is unmeasured in that
channel: its mean is not a value and is never exported as one.

The standard error of a bin's mean is the propagated one, sqrt(V)/W, where
the samples carried variances (a measurement: the noise of each pixel's
HDR-merged value), and otherwise the scatter estimate
sqrt(M2 / (W - W2/W) · W2/W²) (defined when the effective sample count W²/W2
exceeds 1). The scatter itself — the BRDF's variation across the bin plus
noise — is :meth:`BRDFTable.spread`, kept apart because it is not an
uncertainty of the mean.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from gonio.physics._jit import jit
from gonio.physics.geometry import from_half_diff, to_half_diff

__all__ = ["MERL_SHAPE", "BIN_EPS", "BRDFTable", "bin_index", "bin_angles", "above_horizon", "fill_nearest"]

MERL_SHAPE = (90, 90, 180)
BIN_EPS = 1e-9
_HALF_PI = 0.5 * math.pi
_FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


def _check_shape(shape) -> tuple[int, int, int]:
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or any(n < 1 for n in shape):
        raise ValueError(f"a table resolution is three positive bin counts (n_theta_h, n_theta_d, n_phi_d), got {shape}")
    return shape


def bin_index(theta_h, theta_d, phi_d, shape=MERL_SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin indices (i, j, k) of half/difference angles (radians), see the module docstring.

    >>> [int(x) for x in bin_index(0.0, np.pi / 4, -0.1)]
    [0, 45, 174]
    """
    nh, nd, nphi = _check_shape(shape)
    # Clamped and folded before scaling, so that any finite angle gives a
    # valid index (an unclamped 1e308 would overflow the integer cast).
    th = np.clip(np.asarray(theta_h, dtype=np.float64), 0.0, _HALF_PI)
    td = np.clip(np.asarray(theta_d, dtype=np.float64), 0.0, _HALF_PI)
    # The reciprocity fold: φd < 0 → φd + π for φd in (-π, π], as MERL's
    # definition says; mod π is the same there and covers any other φd.
    pd = np.mod(np.asarray(phi_d, dtype=np.float64), math.pi)
    i = np.floor(np.sqrt(th / _HALF_PI) * nh + BIN_EPS).astype(np.intp)
    j = np.floor(td / _HALF_PI * nd + BIN_EPS).astype(np.intp)
    k = np.floor(pd / math.pi * nphi + BIN_EPS).astype(np.intp)
    return np.clip(i, 0, nh - 1), np.clip(j, 0, nd - 1), np.mod(k, nphi)


def bin_angles(shape=MERL_SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The angles the bins stand for, as three 1-D arrays (θh, θd, φd)."""
    nh, nd, nphi = _check_shape(shape)
    return (
        (np.arange(nh) / nh) ** 2 * _HALF_PI,
        np.arange(nd) * (_HALF_PI / nd),
        np.arange(nphi) * (math.pi / nphi),
    )


def above_horizon(shape=MERL_SHAPE) -> np.ndarray:
    """Boolean mask of shape ``shape`` (read-only, computed once per shape):
    bins whose angles stand for a pair with both directions above the surface
    (the only bins a measurement can fill); see :func:`_above_horizon`."""
    return _above_horizon(tuple(int(n) for n in shape))


@functools.lru_cache(maxsize=8)
def _above_horizon(shape) -> np.ndarray:
    """The mask of :func:`above_horizon`. With φh = 0,
    cos θi = cos θh cos θd - sin θh sin θd cos φd and
    cos θo = cos θh cos θd + sin θh sin θd cos φd (the z components of
    :func:`gonio.physics.geometry.from_half_diff`, computed the same way).
    """
    th, td, pd = bin_angles(shape)
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij", sparse=True)
    wi, wo = from_half_diff(TH, TD, PD)
    mask = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    mask.setflags(write=False)  # shared by every caller: nobody may change it
    return mask


def fill_nearest(table) -> tuple[np.ndarray, np.ndarray]:
    """A hole-filled layer: (values, mask) of shape shape + (3,), where each
    unmeasured bin above the horizon takes the value of its nearest measured
    bin (Euclidean in index space, per channel). The table is not changed:
    filled values are a separate, flagged layer, never measured ones."""
    from scipy import ndimage

    up = above_horizon(table.shape)
    vals = np.zeros_like(table.mean)
    mask = np.zeros(table.mean.shape, dtype=bool)
    for c in range(table.channels):
        meas = table.measured[..., c]
        if not meas.any():
            continue
        idx = ndimage.distance_transform_edt(~meas, return_distances=False, return_indices=True)
        hole = up & ~meas
        vals[..., c] = np.where(hole, table.mean[..., c][tuple(idx)], 0.0)
        mask[..., c] = hole
    return vals, mask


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


class BRDFTable:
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

    channels = 3

    def __init__(self, shape=MERL_SHAPE, metadata: dict | None = None):
        self.shape = _check_shape(shape)
        full = self.shape + (self.channels,)
        self.count = np.zeros(full, dtype=np.int64)
        self.sum_w = np.zeros(full)
        self.sum_w2 = np.zeros(full)
        self.mean = np.zeros(full)
        self.m2 = np.zeros(full)
        self.var_num = np.zeros(full)
        self.metadata = dict(metadata or {})
        # Set by the MERL reader: the stored values the table was read from,
        # written back verbatim while the table still holds exactly their values
        # (see gonio.physics.table.formats and docs/decisions/0004).
        self._merl_stored: np.ndarray | None = None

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

    def copy(self) -> BRDFTable:
        t = BRDFTable(self.shape, self.metadata)
        for f in _FIELDS:
            getattr(t, f)[...] = getattr(self, f)
        t._merl_stored = self._merl_stored  # never written to; the writer checks it still applies
        return t

    # --------------------------------------------------------- accumulation
    def add(self, index, values, weights=None, variances=None) -> None:
        """Accumulate samples into their bins (streaming, exact merge).

        Parameters
        ----------
        index : (i, j, k) integer arrays of shape (n,), e.g. from :func:`bin_index`
        values : (n, 3) BRDF samples in 1/sr
        weights : (n,) or (n, 3) non-negative weights (1 by default); a
            weight of 0 leaves the sample out (e.g. a saturated channel)
        variances : (n,) or (n, 3) variance of each sample, if known
        """
        i, j, k = (np.asarray(a, dtype=np.intp).reshape(-1) for a in index)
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
        nh, nd, nphi = self.shape
        if n and (i.min() < 0 or i.max() >= nh or j.min() < 0 or j.max() >= nd or k.min() < 0 or k.max() >= nphi):
            raise ValueError(f"bin indices out of range for a table of shape {self.shape}")
        keep = w > 0
        flat = ((i * nd + j) * nphi + k)[:, None] * self.channels + np.arange(self.channels)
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

    def merge(self, other: BRDFTable) -> BRDFTable:
        """A new table holding the samples of both (exact merge); shapes must match."""
        if other.shape != self.shape:
            raise ValueError(f"cannot merge tables of shapes {self.shape} and {other.shape}")
        out = BRDFTable(self.shape, self.metadata)
        merged = _merge(self._stats(), other._stats())
        out._set_stats(slice(None), merged)
        return out

    # ------------------------------------------------------- analytic fill
    @classmethod
    def from_material(cls, material, shape=MERL_SHAPE, metadata: dict | None = None, chunk: int = 1 << 18):
        """A table filled with ``material.eval`` at every bin's angles (φh = 0).

        Each bin whose direction pair is above the surface gets one exact
        sample (standard error 0). A bin whose pair lies on or below the
        horizon stands for no physical configuration: it stays unmeasured
        (negative in a MERL file), so that lookups and interpolation never
        mistake it for a measured 0.
        """
        t = cls(shape, {"source": "analytic", "uncertainty": "exact", **(metadata or {})})
        th, td, pd = bin_angles(t.shape)
        nd, nphi = t.shape[1], t.shape[2]
        flat_mean = t.mean.reshape(-1, cls.channels)
        per_h = nd * nphi
        rows = max(1, chunk // per_h)
        for a in range(0, t.shape[0], rows):
            TH, TD, PD = np.meshgrid(th[a : a + rows], td, pd, indexing="ij")
            wi, wo = from_half_diff(TH, TD, PD)
            flat_mean[a * per_h : (a + TH.shape[0]) * per_h] = material.eval(wi, wo).reshape(-1, cls.channels)
        up = above_horizon(t.shape)[..., None]
        t.count[...] = up
        t.sum_w[...] = up
        t.sum_w2[...] = up
        t.mean[...] = np.where(up, t.mean, 0.0)
        return t

    # --------------------------------------------------------------- lookup
    def lookup(self, wi, wo, method: str = "nearest") -> tuple[np.ndarray, np.ndarray]:
        """Table values at direction pairs.

        Parameters
        ----------
        wi, wo : (..., 3) unit vectors, local frame
        method : "nearest" (the bin the pair falls in) or "trilinear"
            (between the angles the bins stand for; φd periodic; only measured
            neighbours count, their weights renormalised)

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
            u = np.clip(np.sqrt(np.clip(th, 0, _HALF_PI) / _HALF_PI) * nh, 0, nh - 1)
            v = np.clip(td / _HALF_PI * nd, 0, nd - 1)
            x = np.mod(np.mod(pd, math.pi) / math.pi * nphi, nphi)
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
