"""The anisotropic BRDF table: per-bin statistics over (θh, φh, θd, φd) (issue 31).

The bins are :mod:`gonio.physics.table.anisobins`'s (the isotropic ones with the half vector's azimuth φh over
its whole circle); the statistics, their exact merge (so chunks, live reduction and Dask merge as the
isotropic table's do), the standard errors and the coverage are :class:`gonio.physics.table.core.
BinnedStatistics`'s, the same code as the isotropic table's. What a bin holds is the BRDF's average over it
(decision 0021), as in the isotropic table.

How far a table is from isotropic (:meth:`AnisoTable.isotropy`): an isotropic BRDF does not depend on φh, so
at each (θh, θd, φd) and channel the bins along φh hold one value up to their standard errors; the χ² of their
spread about its inverse-variance weighted mean, over every such row, is that of a χ² variable of Σ (n − 1)
degrees of freedom for an isotropic sample.

Files: NPZ (:func:`gonio.physics.table.formats.write_npz`, :func:`~gonio.physics.table.formats.read_aniso_npz`)
and CSV (:mod:`gonio.physics.table.csvfiles`); the isotropic readers refuse both by name, and
:func:`~gonio.physics.table.formats.read_any_table` reads either kind. The default resolution and why:
:data:`gonio.physics.table.anisobins.ANISO_SHAPE`, decision 0042.
"""

from __future__ import annotations

import math

import numpy as np

from scipy import special

from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.physics.table.anisobins import (above_horizon4, bin_angles4, bin_edges4, bin_index4, bin_measure4,
                                           check_shape4)
from gonio.physics.table.core import BinnedStatistics

__all__ = ["AnisoTable"]

_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi


class AnisoTable(BinnedStatistics):
    """An anisotropic half/difference BRDF table with per-bin statistics, RGB.

    Parameters
    ----------
    shape : (n_θh, n_φh, n_θd, n_φd)
    metadata : a JSON-serialisable dict recorded with the table

    Attributes
    ----------
    count, sum_w, sum_w2, mean, m2, var_num : arrays of shape shape + (3,)
        As the isotropic table's (:mod:`gonio.physics.table.core`).
    """

    _check = staticmethod(check_shape4)

    def coverage_weighted(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Per channel, the share of the bins ``mask`` selects (default: those above the horizon) that are
        measured, weighted by the bins' measure (:func:`.anisobins.bin_measure4`), shape (3,)."""
        w = np.where(above_horizon4(self.shape) if mask is None else mask, bin_measure4(self.shape), 0.0)
        total = float(w.sum())
        if total <= 0:  # guard: an empty mask has no share to take
            return np.zeros(self.channels)
        return np.tensordot(w, self.measured, axes=w.ndim) / total

    def isotropy(self) -> dict:
        """How far the table is from isotropic: its variation along φh, beside its standard errors.

        Over the rows (θh, θd, φd, channel) with at least two measured φh bins whose standard error is > 0:
        ``chi2_per_dof``, Σ (m − m̄)²/σ² over the rows' bins divided by Σ (n − 1), m̄ the row's inverse-variance
        weighted mean (1 for an isotropic sample whose errors are honest, ≫ 1 where the material is
        anisotropic), and ``p_value``, the chance of a χ² at least that large from an isotropic sample. Both are
        None where no row can be tested (an analytic table has no errors). ``relative_rms``: the size of the
        variation, sqrt(Σ w (m − m̄ᵤ)² / Σ w m̄ᵤ²) over the rows with two or more measured bins, w the bins'
        measure and m̄ᵤ the row's mean weighted by it (0 for an isotropic analytic table, up to rounding).
        ``rows`` and ``dof``: the rows tested and their degrees of freedom."""
        meas = self.measured
        m = np.where(meas, self.mean, 0.0)
        w = np.where(meas, bin_measure4(self.shape)[..., None], 0.0)
        n_meas = meas.sum(axis=1)
        row = n_meas >= 2
        wsum = w.sum(axis=1)
        mu = np.where(row, (w * m).sum(axis=1) / np.where(row, wsum, 1.0), 0.0)
        dev2 = np.where(meas, (m - mu[:, None]) ** 2, 0.0)
        num = float(np.sum(np.where(row[:, None], w * dev2, 0.0)))
        den = float(np.sum(np.where(row, wsum * mu * mu, 0.0)))
        rel = math.sqrt(num / den) if den > 0 else 0.0  # guard: no row of two bins, or every mean 0
        se = self.std_error()
        ok = meas & (se > 0)
        inv = np.where(ok, 1.0 / np.where(ok, se, 1.0) ** 2, 0.0)
        n = ok.sum(axis=1)
        tested = n >= 2
        W = inv.sum(axis=1)
        mbar = np.where(tested, (inv * m).sum(axis=1) / np.where(tested, W, 1.0), 0.0)
        chi2 = float(np.sum(np.where(tested[:, None], inv * (m - mbar[:, None]) ** 2, 0.0)))
        dof = int(np.sum(np.where(tested, n - 1, 0)))
        out = {"rows": int(tested.sum()), "dof": dof, "chi2_per_dof": None, "p_value": None, "relative_rms": rel}
        if dof:
            out["chi2_per_dof"] = chi2 / dof
            out["p_value"] = float(special.gammaincc(0.5 * dof, 0.5 * chi2))  # the χ² survival function
        return out

    # ------------------------------------------------------- analytic fill
    @classmethod
    def from_material(cls, material, shape, metadata: dict | None = None, chunk: int = 1 << 18, samples: int = 1):
        """A table of ``material.eval`` at every bin's centre (the midpoint rule: the bin average to second order
        in its width), one exact sample a bin (standard error 0), over the bins above the horizon. A bin cut by
        the horizon whose centre lies below it takes the value of its pair highest above the surface (lowest θh
        and θd, φd nearest 90°, its centre's φh), as the isotropic table's fallback does.

        ``samples`` = n > 1: each bin the BRDF's average over it (decision 0021), n⁴ Gauss–Legendre points in
        (u = sqrt(θh/(π/2))·n_θh, φh, θd, φd) weighted by the pair measure, over the points above the surface
        (:func:`gonio.physics.table.bins._bin_quadrature`, the isotropic table's rule with φh's axis); a bin
        with no point above takes its highest pair as above."""
        samples = int(samples)
        if samples < 1:
            raise ValueError(f"samples is the number of quadrature points per bin and axis, >= 1; got {samples}")
        if samples > 1:
            return cls._averaged(material, shape, metadata, samples, chunk)
        t = cls(shape, metadata)
        nh, nph, nd, npd = t.shape
        th, ph, td, pd = bin_angles4(t.shape)
        eh, _, ed, ep = bin_edges4(t.shape)
        up = above_horizon4(t.shape)
        rows = max(1, chunk // (nph * nd * npd))
        for a in range(0, nh, rows):
            sl = slice(a, min(nh, a + rows))
            T, P, D, F = np.meshgrid(th[sl], ph, td, pd, indexing="ij")
            wi, wo = from_half_diff(T, D, F, P)
            below = ~((wi[..., 2] > 0) & (wo[..., 2] > 0)) & up[sl]
            if below.any():  # the cut bins: their highest pair
                ii, ll, jj, kk = np.nonzero(below)
                hi_wi, hi_wo = from_half_diff(eh[ii + a], ed[jj], np.clip(_HALF_PI, ep[kk], ep[kk + 1]), ph[ll])
                wi[ii, ll, jj, kk], wo[ii, ll, jj, kk] = hi_wi, hi_wo
            t.mean[sl] = np.where(up[sl][..., None], material.eval(wi, wo), 0.0)
        t.metadata = {"source": "analytic", "uncertainty": "none", "bin_value": "bin centre", **(metadata or {})}
        upc = up[..., None]
        t.count[...] = upc
        t.sum_w[...] = upc
        t.sum_w2[...] = upc
        return t

    @classmethod
    def _averaged(cls, material, shape, metadata, samples, chunk):
        from gonio.physics.table.bins import _bin_quadrature

        centre = cls.from_material(material, shape)  # the highest-pair fallback of bins with no point above
        t = cls(shape, metadata)
        up = above_horizon4(t.shape)
        ii, ll, jj, kk = np.nonzero(up)
        step = max(1, chunk // samples**4)
        iso = (t.shape[0], t.shape[2], t.shape[3])
        for a in range(0, ii.size, step):
            sl = slice(a, a + step)
            vals, has = _bin_quadrature(material, iso, ii[sl], jj[sl], kk[sl], samples, l=ll[sl], n_phi_h=t.shape[1])
            idx = (ii[sl], ll[sl], jj[sl], kk[sl])
            t.mean[idx] = np.where(has[:, None], vals, centre.mean[idx])
        t.metadata = {"source": "analytic", "uncertainty": "none",
                      "bin_value": f"bin average ({samples}^4 Gauss-Legendre points)", **(metadata or {})}
        upc = up[..., None]
        t.count[...] = upc
        t.sum_w[...] = upc
        t.sum_w2[...] = upc
        return t

    # --------------------------------------------------------------- lookup
    def lookup(self, wi, wo, method: str = "nearest") -> tuple[np.ndarray, np.ndarray]:
        """Table values at direction pairs, as the isotropic table's lookup: ``method`` "nearest" (the bin the
        pair falls in) or "linear" (quadrilinear between the bins' centres; φh and φd periodic; only measured
        neighbours count, their weights renormalised). Returns (values (..., 3) in 1/sr, 0 below the surface
        and where nothing is known; valid (..., 3), False where no measured bin supplies a value)."""
        wi, wo = np.broadcast_arrays(np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64))
        lead = wi.shape[:-1]
        above = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        th, ph, td, pd = to_half_diff(wi, wo)
        measured = self.measured
        if method == "nearest":
            idx = bin_index4(th, ph, td, pd, self.shape)
            vals, valid = self.mean[idx], measured[idx]
        elif method == "linear":
            nh, nph, nd, npd = self.shape
            # index-space positions where bin n's centre is at n; θh and θd hold their end bins' values beyond
            # the outer centres, φh and φd wrap (φd after the reciprocity fold, as the bins have it)
            u = np.clip(np.sqrt(np.clip(th, 0, _HALF_PI) / _HALF_PI) * nh - 0.5, 0, nh - 1)
            p = np.mod(np.mod(ph, _TWO_PI) / _TWO_PI * nph - 0.5, nph)
            v = np.clip(np.clip(td, 0, _HALF_PI) / _HALF_PI * nd - 0.5, 0, nd - 1)
            x = np.mod(np.mod(pd, math.pi) / math.pi * npd - 0.5, npd)
            i0 = np.minimum(np.floor(u).astype(np.intp), max(nh - 2, 0))
            j0 = np.minimum(np.floor(v).astype(np.intp), max(nd - 2, 0))
            l0, k0 = np.floor(p).astype(np.intp) % nph, np.floor(x).astype(np.intp) % npd
            fu, fp, fv, fx = u - i0, p - np.floor(p), v - j0, x - np.floor(x)
            acc = np.zeros(lead + (self.channels,))
            wsum = np.zeros(lead + (self.channels,))
            for di, wu in ((0, 1 - fu), (1, fu)):
                ii = np.minimum(i0 + di, nh - 1)
                for dl, wp in ((0, 1 - fp), (1, fp)):
                    ll = (l0 + dl) % nph
                    for dj, wv in ((0, 1 - fv), (1, fv)):
                        jj = np.minimum(j0 + dj, nd - 1)
                        for dk, wx in ((0, 1 - fx), (1, fx)):
                            kk = (k0 + dk) % npd
                            wgt = (wu * wp * wv * wx)[..., None] * measured[ii, ll, jj, kk]
                            acc += wgt * self.mean[ii, ll, jj, kk]
                            wsum += wgt
            valid = wsum > 1e-12  # guard: all sixteen neighbours unmeasured (or of zero weight): no value
            vals = np.where(valid, acc / np.where(valid, wsum, 1.0), 0.0)
        else:
            raise ValueError(f"unknown lookup method {method!r}; expected 'nearest' or 'linear'")
        vals = np.where(valid & above[..., None], vals, 0.0)
        return vals, valid | ~above[..., None]
