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
of the sin θi sin θo weights of a sum over (θi, θo) grids.

The reference values of a material are what a bin holds by gonio's one bin
convention (docs/decisions/0021-one-bin-convention.md): the BRDF's average
over the bin, by default its midpoint-rule value at the bin's centre — the
very values of ``gonio table analytic``, computed by the same function
(:meth:`BRDFTable.from_material`), so that comparing with a material and with
an analytic table of it gives the same numbers. ``samples`` > 1 averages
samples³ Gauss–Legendre points per bin.

Only measured bins are compared: a filled layer (estimates for the holes) is
neither compared nor counted in the coverage, whose one denominator is the bins
a table can hold, those with a pair of directions above the horizon
(:func:`gonio.physics.table.above_horizon`).
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np

from gonio.physics.table import BRDFTable, above_horizon, bin_angles, bin_measure, bin_values, coverage_counts
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.anisobins import above_horizon4, bin_measure4

__all__ = ["COVERAGE_DENOMINATOR", "cos_theta_i", "bin_centres", "bin_weights", "compare", "coverage_line", "material_table",
           "metrics_json", "negative_mean_lines", "report_lines"]

HALF_PI = 0.5 * math.pi
#: the words of the one coverage denominator, printed next to every coverage
COVERAGE_DENOMINATOR = "bins with a direction pair above the horizon (the bins a table can hold)"


def bin_centres(shape):
    """Centre angles (θh, θd, φd) of every bin — the angles the bins stand
    for, :func:`gonio.physics.table.bin_angles` — broadcastable to ``shape``."""
    th, td, pd = bin_angles(shape)
    return th[:, None, None], td[None, :, None], pd[None, None, :]


def bin_weights(shape) -> np.ndarray:
    """Each bin's share of the (wi, wo) measure, shape ``shape`` (read-only, cached):
    :func:`gonio.physics.table.bin_measure`, or an anisotropic table's (four bin counts)
    :func:`gonio.physics.table.anisobins.bin_measure4`."""
    if len(tuple(shape)) == 4:
        return bin_measure4(tuple(shape))
    return bin_measure(tuple(shape))


class _CosThetaI:
    """cos θi in the place of a BRDF (the same in three channels), so that a
    bin's cos θi is taken exactly where its value is (:func:`bin_values`)."""

    @staticmethod
    def eval(wi, wo):
        return np.repeat(np.clip(wi[..., 2:3], 0.0, 1.0), 3, axis=-1)


def cos_theta_i(shape) -> np.ndarray:
    """cos θi of every bin where the comparison takes it (see :func:`_cos_i`), shape shape + (1,), read-only."""
    return _cos_i(tuple(shape))


@functools.lru_cache(maxsize=8)
def _cos_i(shape) -> np.ndarray:
    """cos θi of every bin where its value is taken — the centre, or for a bin
    cut by the horizon with its centre below it, over its part above —
    shape shape + (1,), in [0, 1] (read-only, cached)."""
    values = (AnisoTable.from_material(_CosThetaI(), shape).mean if len(shape) == 4
              else bin_values(_CosThetaI(), tuple(shape)))
    c = np.ascontiguousarray(values[..., :1])
    c.setflags(write=False)
    return c


def material_table(material, shape, samples: int = 1) -> np.ndarray:
    """What each bin of a table of ``shape`` holds for the material, shape
    shape + (3,): :func:`gonio.physics.table.bin_values`, the very values of
    ``gonio table analytic`` (see the module docstring); 0 in the bins whose
    centre is below the horizon (never compared). An anisotropic table's (four bin counts):
    :meth:`gonio.physics.table.aniso.AnisoTable.from_material`'s values, the same rule over φh too."""
    if len(tuple(shape)) == 4:
        return AnisoTable.from_material(material, tuple(shape), samples=samples).mean
    return bin_values(material, tuple(shape), samples=samples)


def compare(table: BRDFTable | AnisoTable, reference: np.ndarray, reference_measured: np.ndarray | None = None) -> dict:
    """Metrics of ``table`` against reference values (shape shape + (3,)); either kind of table, the reference
    binned as it is (an anisotropic table's in 4D)."""
    shape = tuple(table.shape)
    cos_i = _cos_i(shape)
    up = above_horizon4(shape) if len(shape) == 4 else above_horizon(shape)
    both = table.measured & up[..., None]
    if reference_measured is not None:
        both &= reference_measured
    w = np.broadcast_to(bin_weights(shape)[..., None], both.shape)
    fa, fb = table.mean, reference
    cov = coverage_counts(table)
    n_up = max(1, cov["bins"])
    out = {"coverage": cov["fraction"],
           "coverage_per_channel": [c / n_up for c in cov["per_channel"]],
           "coverage_counts": cov,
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
    se = table.std_error(where=both)  # the compared bins only, 1-D in the order of [both]
    d = (fa - fb)[both]
    z = d[se > 0] / se[se > 0]
    out["z"] = ({"mean": float(np.mean(z)), "std": float(np.std(z)), "fraction_over_3": float(np.mean(np.abs(z) > 3)),
                 "n": int(z.size)} if z.size else {})
    return out


def coverage_line(cov: dict) -> str:
    """The one coverage sentence of ``table info``, ``reduce`` and ``compare``,
    from :func:`gonio.physics.table.coverage_counts`."""
    n = max(1, cov["bins"])
    per = ", ".join(f"{c} {100 * x / n:.2f} %" for c, x in zip("RGB", cov["per_channel"]))
    text = (f"coverage: {100 * cov['fraction']:.2f} % of the {cov['bins']:,} {COVERAGE_DENOMINATOR} measured in all "
            f"channels ({per})")
    extra = []
    if cov.get("outside"):
        extra.append(f"{cov['outside']:,} more measured bins lie wholly below the horizon (not counted)")
    if cov.get("filled"):
        extra.append(f"{cov['filled']:,} filled bins are estimates, not measurements (not counted)")
    text += "; " + "; ".join(extra) if extra else ""
    r = cov.get("reachable")
    if r:
        per = ", ".join(f"{c} {100 * x / max(1, r['bins']):.2f} %" for c, x in zip("RGB", r["per_channel"]))
        wper = ", ".join(f"{c} {100 * x:.2f} %" for c, x in zip("RGB", r["weighted_per_channel"]))
        lo, hi = r["theta_d_deg"]
        text += (f"\nof the {r['bins']:,} bins this rig reaches (above the horizon, θd {lo:.1f}–{hi:.1f}°: its light–"
                 f"camera separation and arm travel): {100 * r['all_channels'] / max(1, r['bins']):.2f} % measured "
                 f"in all channels ({per}); weighted by the (ωi, ωo) measure "
                 f"{100 * r['weighted_all_channels']:.2f} % ({wper})")
        if r.get("finer_than_a_pixel"):
            text += (f"\n{r['finer_than_a_pixel']:,} reachable bins are narrower in θh than the "
                     f"{r['theta_h_step_deg']:.3f}° θh moves from one pixel to the next here (MERL's θh bins near the "
                     f"specular peak): a pixel straddles several, and {r['finer_than_a_pixel_measured']:,} of them got "
                     "a pixel at all — a finer camera, or a closer one, resolves them")
    return text


def _deg_range(r, digits=1) -> str:
    return f"{r[0]:.{digits}f}–{r[1]:.{digits}f}°"


def negative_mean_lines(neg: list[dict], channels="RGB") -> list[str]:
    """Where the negative measured means are and what explains them, from
    :func:`gonio.physics.table.negative_means`; no lines when there are none.

    For a BRDF ≥ 0 noise alone puts a bin's mean more than 2 standard errors
    below 0 with a chance of at most 2.3 %, more than 3 with at most 0.13 %
    (normal errors): negative means within 2 are noise about a dark bin, a few
    at 2–3 are expected among many dark bins, and those beyond 3 are not noise
    alone."""
    lines = []
    for c, d in zip(channels, neg):
        if not d.get("n"):
            continue
        lo = d["lowest"]
        s0, s1 = d["samples"]
        text = (f"negative means, {c}: {d['n']:,} of {d['measured']:,} measured bins, at θh "
                f"{_deg_range(d['theta_h_deg'])}, θd {_deg_range(d['theta_d_deg'])}, φd "
                f"{_deg_range(d['phi_d_deg'], 0)}, "
                + (f"{s0} sample{'s' if s0 != 1 else ''} per bin" if s0 == s1 else f"{s0}–{s1} samples per bin"))
        why = []
        if d["within"]:
            why.append(f"{d['within']:,} within 2 standard errors of 0 (noise about a BRDF near 0: low signal)")
        if d["between"]:
            why.append(f"{d['between']:,} between 2 and 3 standard errors below 0 (noise puts at most 2.3 % of dark "
                       "bins there)")
        if d["beyond"]:
            why.append(f"{d['beyond']:,} more than 3 standard errors below 0 (z down to {d['min_z']:.2f}: more than "
                       "noise explains; check the dark frames and black level of the poses that fill them)")
        if d["no_error"]:
            why.append(f"{d['no_error']:,} without a standard error to judge by")
        th, td, pd = lo["angles_deg"]
        text += ("; " + ", ".join(why) + f"; lowest {lo['mean']:.4g} ± {lo['std_error']:.2g} 1/sr at θh {th:.1f}°, "
                 f"θd {td:.1f}°, φd {pd:.1f}° (bin {', '.join(map(str, lo['bin']))})")
        lines.append(text)
    if lines:
        lines.append("a MERL .binary holds negative means as 0 (it reserves negative values for unmeasured bins)")
    return lines


def _finite_or_none(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite_or_none(x) for x in v]
    return v


def metrics_json(m: dict) -> str:
    """The metrics as strict JSON (RFC 8259 has no NaN or Infinity; Python's
    json writes them unless told not to): a metric that is not a finite number
    — none to compute, e.g. no bin compared — is written as null."""
    return json.dumps(_finite_or_none(m), indent=1, allow_nan=False) + "\n"


def report_lines(m: dict, coverage: bool = True) -> list[str]:
    """The metrics' lines: the coverage's (see :func:`coverage_line`), unless not ``coverage``, then the errors'."""
    lines = coverage_line(m["coverage_counts"]).split("\n") if coverage else []
    if coverage:
        lines[0] += f"; {m['bins_compared']:,} bins compared"
    if m.get("reference"):
        lines.append(f"reference: {m['reference']}")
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
