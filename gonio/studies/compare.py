"""Comparing a measured table with a material or another table.

Metrics over the bins measured in both (shared/reference/raw-and-hdr.md):

* coverage — measured bins among the bins whose pair is above the horizon;
* cosine-weighted RMS (Ngan et al. 2005): the residual (f_a − f_b) cos θi;
* log error (Löw et al. 2012): ln(1 + f_a cos θi) − ln(1 + f_b cos θi);
* relative-error percentiles |f_a − f_b| / f_b (where f_b > 0);
* z-scores (f_a − f_b) / SE_a against the table's own standard errors.

The RMS sums are weighted by each bin's share of the (wi, wo) measure: in
Rusinkiewicz's coordinates dωi dωo = 4 sin θh sin θd cos θd dθh dθd dφd dφh
(isotropic: φh integrates out), times the bin's widths — the binned analogue
of the sin θi sin θo weights of a sum over (θi, θo) grids. The reference values
of a material are taken at the bin centres, where the bin's mean is closest to
a point value; at the specular peak the bins are wide enough in BRDF value
for that to show in the error (the tests compare with the average over the
pixels themselves).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from gonio.physics.geometry import from_half_diff
from gonio.physics.table import BRDFTable, above_horizon

__all__ = ["bin_centres", "bin_weights", "material_table", "compare"]

HALF_PI = 0.5 * math.pi


def bin_centres(shape):
    """Centre angles (θh, θd, φd) of every bin, each of shape ``shape``."""
    nh, nd, nphi = shape
    i, j, k = np.meshgrid(np.arange(nh), np.arange(nd), np.arange(nphi), indexing="ij", sparse=True)
    return ((i + 0.5) / nh) ** 2 * HALF_PI, (j + 0.5) * HALF_PI / nd, (k + 0.5) * math.pi / nphi


@functools.lru_cache(maxsize=8)
def bin_weights(shape) -> np.ndarray:
    """Each bin's share of the (wi, wo) measure, shape ``shape`` (read-only, cached)."""
    nh, nd, nphi = shape
    th, td, _ = bin_centres(shape)
    i = np.arange(nh)
    dth = (((i + 1) / nh) ** 2 - (i / nh) ** 2)[:, None, None] * HALF_PI
    w = np.sin(th) * np.sin(td) * np.cos(td) * dth * (HALF_PI / nd) * (math.pi / nphi)
    return np.broadcast_to(w, shape)  # a read-only view


@functools.lru_cache(maxsize=8)
def _cos_i(shape) -> np.ndarray:
    """cos θi at every bin centre, clipped to [0, 1], shape shape + (1,) (read-only, cached)."""
    th, td, pd = np.broadcast_arrays(*bin_centres(shape))
    wi, _ = from_half_diff(th, td, pd)
    c = np.clip(wi[..., 2], 0.0, 1.0)[..., None]
    c.setflags(write=False)
    return c


def material_table(material, shape) -> np.ndarray:
    """The material's values at the bin centres, shape shape + (3,)."""
    th, td, pd = np.broadcast_arrays(*bin_centres(shape))
    wi, wo = from_half_diff(th, td, pd)
    return material.eval(wi, wo)


def compare(table: BRDFTable, reference: np.ndarray, reference_measured: np.ndarray | None = None) -> dict:
    """Metrics of ``table`` against reference values (shape shape + (3,))."""
    shape = tuple(table.shape)
    cos_i = _cos_i(shape)
    up = above_horizon(shape)
    both = table.measured & up[..., None]
    if reference_measured is not None:
        both &= reference_measured
    w = np.broadcast_to(bin_weights(shape)[..., None], both.shape)
    fa, fb = table.mean, reference
    out = {"coverage": table.coverage(up),
           "coverage_per_channel": [float(x) for x in (table.measured & up[..., None]).reshape(-1, 3).sum(0)
                                    / max(1, int(up.sum()))],
           "bins_compared": int(np.any(both, axis=-1).sum())}
    if not both.any():
        return out | {"cosine_rms": math.nan, "log_rms": math.nan, "relative_error_percentiles": {}, "z": {}}
    ww = w[both]
    res = ((fa - fb) * cos_i)[both]
    out["cosine_rms"] = float(math.sqrt(np.sum(ww * res**2) / np.sum(ww)))
    lres = (np.log1p(np.maximum(fa, 0) * cos_i) - np.log1p(np.maximum(fb, 0) * cos_i))[both]
    out["log_rms"] = float(math.sqrt(np.sum(ww * lres**2) / np.sum(ww)))
    pos = both & (fb > 1e-12)
    rel = np.abs(fa - fb)[pos] / fb[pos]
    out["relative_error_percentiles"] = {f"p{q}": float(np.percentile(rel, q)) for q in (50, 90, 99)} if rel.size else {}
    se = table.std_error()
    zmask = both & (se > 0)
    z = ((fa - fb) / np.where(zmask, se, 1.0))[zmask]
    out["z"] = ({"mean": float(np.mean(z)), "std": float(np.std(z)), "fraction_over_3": float(np.mean(np.abs(z) > 3)),
                 "n": int(z.size)} if z.size else {})
    return out


def report_lines(m: dict) -> list[str]:
    lines = [f"coverage: {100 * m['coverage']:.2f} % of the bins above the horizon measured in all channels "
             f"(R {100 * m['coverage_per_channel'][0]:.2f} %, G {100 * m['coverage_per_channel'][1]:.2f} %, "
             f"B {100 * m['coverage_per_channel'][2]:.2f} %); {m['bins_compared']:,} bins compared"]
    if m.get("bins_compared"):
        lines.append(f"cosine-weighted RMS (Ngan 2005): {m['cosine_rms']:.4g} 1/sr; log error (Löw 2012): {m['log_rms']:.4g}")
        if m["relative_error_percentiles"]:
            p = m["relative_error_percentiles"]
            lines.append(f"relative error: median {100 * p['p50']:.2f} %, 90th {100 * p['p90']:.2f} %, "
                         f"99th {100 * p['p99']:.2f} %")
        if m["z"]:
            z = m["z"]
            lines.append(f"z-scores against the table's standard errors: mean {z['mean']:+.3f}, std {z['std']:.3f}, "
                         f"|z| > 3 in {100 * z['fraction_over_3']:.2f} % of {z['n']:,}")
    return lines
