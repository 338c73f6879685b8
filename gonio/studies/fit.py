"""Fitting analytic microfacet models to measured tables (issue 18; decision 0032).

A *family* is a model without its numbers: the distribution (GGX or Beckmann), the Fresnel term (an exact
conductor with η and k per channel, an exact dielectric with one real η, or Schlick's F0 per channel), an
optional Lambertian diffuse albedo per channel, one or two specular lobes (the second, α₂ and its weight w,
mixed in as (1 − w) f_s(α) + w f_s(α₂), Ngan et al. 2005's two-lobe fits), and the masking (height-correlated
or separable Smith). Families are named ``NDF-FRESNEL[+diffuse]``: ``ggx-conductor``,
``beckmann-dielectric+diffuse``, ``ggx-schlick+diffuse``.

What is fitted: the bins the table measured (a filled layer never counts) whose centre pair of directions is
above the surface, the model taken at each bin's centre — exactly what ``gonio table analytic`` puts in a
bin (decision 0021), so a table made from a model is fitted back to it. The residual vector, per metric:

* ``cosine`` — Ngan et al. 2005: (f_model − f) cos θi, weighted by the square root of the bin's share of the
  (ωi, ωo) measure (the RMS of :mod:`gonio.studies.compare`), leaving out the pairs with θi or θo beyond the
  grazing cut-off (80° by default), where a measurement is least reliable;
* ``log`` — Löw et al. 2012: ln(1 + f_model cos θi) − ln(1 + f cos θi), the same weights;
* ``chi2`` — (f_model − f) / SE with each bin's own standard error (gonio's tables carry one; a MERL
  ``.binary`` does not, and is refused).

``channels = "luminance"`` fits Y = 0.2126 R + 0.7152 G + 0.0722 B (Rec. 709) with grey parameters.

The optimiser is :func:`scipy.optimize.least_squares` (trust-region reflective, bounded, finite-difference
Jacobian). Every start of a coarse grid (α × the Fresnel term's typical values × a diffuse level) is run on a
subsample of at most 20,000 bins, the best is refined on all of them; for two lobes the one-lobe optimum
seeds the second lobe at α/4 and 4α. The same input gives the same fit.

Two lobes: the mixture is the same for (α, α₂, w) and (α₂, α, 1 − w); the fit reports the second lobe as the
sharper one (α₂ ≤ α).

χ² on a table whose variances follow its means (the reducer's: each pixel's shot-noise variance is the noise
model's at its own measured signal, metadata ``variance_model``): weighting each bin by the variance of its
own noisy value favours the bins whose noise went down, so the fit comes out low by about the bins' relative
variance (Neyman's χ²; measured on the 256² sphere rig: 5e-4 low in every channel, 5 standard errors of the
diffuse albedo). So the fit is iterated with each bin's variance taken at the fitted model's value instead, var
× f_model / f, fixed within a least-squares solve (iteratively reweighted least squares, which solves the
quasi-likelihood equations Σ (f − f_model) ∂f_model / V(f_model) = 0 whose expectation is zero at the truth;
McCullagh and Nelder, *Generalized Linear Models*, 2nd ed., §9.2). A round moves the parameters by the bins'
relative variance squared, so the rounds stop when one moves every parameter by under 0.3 standard errors.
A table without that metadata (a CSV of someone else's errors) is fitted with its errors as they are.

Uncertainties: the covariance (JᵀJ)⁻¹ at the optimum (Gauss–Newton), for ``chi2`` as it is (the residuals
are in units of the table's errors; χ²/dof says whether those and the model are honest), for the others
scaled by the residual variance RSS / (m − n). Parameters at a bound get no standard error (the quadratic
model does not hold there).

The calibration's share: a radiometric calibration's error in K scales a whole channel of the table, the same
for every bin, so it is in no bin's error and no amount of data averages it away. Its effect on each parameter
is the Gauss–Newton step a scale δ of the channel's data causes, Δx = −(JᵀJ)⁻¹ Jᵀ ∂r/∂δ (per channel, kept in
the result); :meth:`FitResult.calibration_se` takes the calibration's relative errors to standard errors. In
the full demo it is the larger share for the diffuse albedo (2.4e-6 against the fit's 4.4e-7 in green).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares
from threadpoolctl import threadpool_limits

from gonio.base.errors import InputError
from gonio.physics._jit import serial
from gonio.physics.brdf.microfacet import distribution
from gonio.physics.brdf.models import Fresnel, Microfacet
from gonio.physics.geometry import from_half_diff
from gonio.physics.table import VARIANCE_KEY, VARIANCE_SHOT, BRDFTable, above_horizon, bin_angles, bin_measure
from gonio.physics.table.anisobins import above_horizon4, bin_angles4, bin_measure4

__all__ = ["FAMILIES", "Family", "FitResult", "fit_table", "fit_data", "parse_model", "parse_bounds", "METRICS",
           "model_of", "material_doc", "material_text", "compare_families", "LUMA", "family_of", "truth_of", "small_step"]

#: Rec. 709 / sRGB luminance weights of R, G, B
LUMA = np.array([0.2126, 0.7152, 0.0722])
METRICS = ("cosine", "log", "chi2")
NDFS = ("ggx", "beckmann")
FRESNELS = ("conductor", "dielectric", "schlick")
#: Ngan et al. 2005's grazing cut-off for the cosine-weighted fit, degrees
CUTOFF_DEG = 80.0
#: the subsamples the starts are tried on, and the best refined on before all the bins are
COARSE_BINS = 4_000
MEDIUM_BINS = 60_000
#: below this many bins a fit's evaluations run on one thread
SERIAL_BINS = 20_000
#: the starts of the coarse grid whose cost at the start is lowest are the ones optimised (decision 0040): a
#: start's cost is one evaluation, its optimisation ~180; on the test rigs' tables and the bundled materials
#: the best of the screened starts is the best of them all (benchmarks/bench_fit.py --screen)
SCREENED_STARTS = 6
#: the most reweighting rounds of a χ² fit whose variances follow the means (module docstring): two suffice
#: on both test rigs, the second moving no parameter by 0.01 of its standard error
REWEIGHT_ROUNDS = 4
#: a bin's variance is moved to the model's value only where its mean is this many standard errors above 0 (a
#: ratio of a value near zero to its model is noise), and by a ratio within [1/RATIO_CLIP, RATIO_CLIP]: the
#: correction is first order in the model's misfit, which is a few per cent where the fit is any good
RATIO_MIN_Z = 3.0
RATIO_CLIP = 2.0
_CH = "rgb"


@dataclass(frozen=True)
class Family:
    """A model family: see the module docstring."""

    ndf: str
    fresnel: str
    diffuse: bool = False
    lobes: int = 1
    masking: str = "height-correlated"
    #: αx, αy and the tangent angle in place of one α (issue 31): ``aniso-NDF-FRESNEL[+diffuse]``
    anisotropic: bool = False

    @property
    def name(self) -> str:
        return ("aniso-" if self.anisotropic else "") + f"{self.ndf}-{self.fresnel}" + ("+diffuse" if self.diffuse else "")

    @property
    def label(self) -> str:
        return self.name + (", 2 lobes" if self.lobes == 2 else "")


#: the families ``--compare`` fits, one lobe (as Ngan's Table 2 compares models)
FAMILIES = tuple(Family(n, f, d) for n in NDFS for f, d in (("conductor", False), ("conductor", True),
                                                             ("dielectric", True), ("schlick", True)))


def parse_model(text: str, lobes: int = 1, masking: str = "height-correlated") -> Family:
    """A family from its name, ``NDF-FRESNEL[+diffuse]``; InputError naming the known ones otherwise."""
    known = sorted({f.name for f in FAMILIES} | {f"{n}-{fr}" for n in NDFS for fr in FRESNELS}
                   | {f"{n}-{fr}+diffuse" for n in NDFS for fr in FRESNELS})
    s = str(text).strip().lower()
    aniso = s.startswith("aniso-")
    s = s[len("aniso-"):] if aniso else s
    diffuse = s.endswith("+diffuse")
    base = s[: -len("+diffuse")] if diffuse else s
    ndf, _, fres = base.partition("-")
    if ndf not in NDFS or fres not in FRESNELS:
        raise InputError("--model", f"unknown model {text!r}; known: {', '.join(known)} (and each with aniso- "
                         "before it: αx, αy and the tangent angle)")
    if aniso and lobes != 1:
        raise InputError("--lobes", "an anisotropic family has one lobe in this version")
    if lobes not in (1, 2):
        raise InputError("--lobes", f"one or two specular lobes, got {lobes!r}")
    if masking not in ("height-correlated", "separable"):
        raise InputError("--masking", f"height-correlated or separable, got {masking!r}")
    return Family(ndf, fres, diffuse, lobes, masking, aniso)


# ------------------------------------------------------------------ parameters
@dataclass(frozen=True)
class _Param:
    name: str  # e.g. "alpha", "eta", "k", "f0", "diffuse", "second_alpha", "second_weight"
    lo: float
    hi: float
    starts: tuple
    per_channel: bool = False


def _params(family: Family) -> list[_Param]:
    """The parameters of a family, their physical bounds and the coarse grid of starts. An anisotropic family's
    tangent is in degrees, bounded by ±180° (the model has period 180°; the fit reports it in (−90°, 90°] with
    αx ≥ αy, the same model)."""
    if family.anisotropic:
        out = [_Param("alpha_x", 1e-3, 1.5, (0.05, 0.3)), _Param("alpha_y", 1e-3, 1.5, (0.05, 0.3)),
               _Param("tangent", -180.0, 180.0, (-60.0, 0.0, 60.0))]
    else:
        out = [_Param("alpha", 1e-3, 1.5, (0.03, 0.1, 0.3))]
    if family.fresnel == "conductor":  # η, k: from silver-like (0.15, 3.6) to aluminium- and iron-like
        out += [_Param("eta", 0.02, 10.0, (0.2, 1.5, 2.8), True), _Param("k", 0.0, 15.0, (3.0, 6.0), True)]
    elif family.fresnel == "dielectric":
        out.append(_Param("eta", 1.0 + 1e-4, 3.0, (1.3, 1.6)))
    else:
        out.append(_Param("f0", 0.0, 1.0, (0.04, 0.5, 0.9), True))
    if family.diffuse:
        out.append(_Param("diffuse", 0.0, 1.0, (0.05, 0.4), True))
    if family.lobes == 2:
        out += [_Param("second_alpha", 1e-3, 1.5, ()), _Param("second_weight", 0.0, 1.0, ())]
    return out


def parse_bounds(items) -> dict[str, tuple[float, float]]:
    """``NAME=LO:HI`` strings (``--bound``) as {name: (lo, hi)}; InputError for a malformed one."""
    out = {}
    names = {"alpha", "eta", "k", "f0", "diffuse", "second_alpha", "second_weight", "alpha_x", "alpha_y", "tangent"}
    for it in items or ():
        name, eq, rng = str(it).partition("=")
        lo, colon, hi = rng.partition(":")
        try:
            a, b = float(lo), float(hi)
        except ValueError:
            a = b = math.nan
        if not eq or not colon or name not in names or not (math.isfinite(a) and math.isfinite(b)) or a >= b:
            raise InputError("--bound", f"expected NAME=LO:HI with NAME one of {', '.join(sorted(names))} and "
                             f"LO < HI, got {it!r}")
        out[name] = (a, b)
    return out


class _Layout:
    """The parameter vector of a family: names (per channel: eta_r, eta_g, …), bounds, starts."""

    def __init__(self, family: Family, nc: int, bounds: dict | None = None):
        self.family, self.nc = family, nc
        self.params = _params(family)
        bounds = dict(bounds or {})
        unknown = set(bounds) - {p.name for p in self.params}
        if unknown:
            raise InputError("--bound", f"{', '.join(sorted(unknown))}: not a parameter of {family.label} "
                             f"(its parameters: {', '.join(p.name for p in self.params)})")
        self.names, lo, hi, self.slices = [], [], [], {}
        self.grid = {}
        for p in self.params:
            a, b = p.lo, p.hi
            if p.name in bounds:
                a, b = max(a, bounds[p.name][0]), min(b, bounds[p.name][1])
                if a >= b:
                    raise InputError("--bound", f"{p.name} in [{bounds[p.name][0]:g}, {bounds[p.name][1]:g}] leaves "
                                     f"nothing of its physical range [{p.lo:g}, {p.hi:g}]")
            starts = tuple(s for s in p.starts if a <= s <= b)
            if p.starts and not starts:
                raise InputError("--bound", f"the bounds of {p.name}, [{a:g}, {b:g}], exclude every start of the "
                                 f"grid ({', '.join(f'{s:g}' for s in p.starts)}): widen them to hold one")
            self.grid[p.name] = starts
            n = nc if p.per_channel else 1
            i0 = len(self.names)
            self.names += [f"{p.name}_{_CH[c]}" for c in range(n)] if n > 1 else [p.name]
            self.slices[p.name] = slice(i0, i0 + n)
            lo += [a] * n
            hi += [b] * n
        self.lo, self.hi = np.array(lo), np.array(hi)

    def vector(self, values: dict) -> np.ndarray:
        x = np.empty(len(self.names))
        for name, sl in self.slices.items():
            # a grey (luminance) parameter comes back from values() as three equal channels: one of them
            x[sl] = np.ravel(np.asarray(values[name], dtype=np.float64))[: sl.stop - sl.start]
        return np.clip(x, self.lo, self.hi)

    def values(self, x) -> dict:
        out = {}
        for p in self.params:
            v = np.asarray(x[self.slices[p.name]], dtype=np.float64)
            out[p.name] = (np.repeat(v, 3) if v.size == 1 and p.per_channel else v) if p.per_channel else float(v[0])
        return out

    def starts(self) -> list[np.ndarray]:
        """The coarse grid: every combination of the parameters' starts (the second lobe's come later)."""
        keys = [p.name for p in self.params if p.starts]
        combos = [{}]
        for k in keys:
            combos = [{**c, k: s} for c in combos for s in self.grid[k]]
        out = []
        for c in combos:
            full = dict(c)
            for p in self.params:
                full.setdefault(p.name, 0.5 * (self.lo[self.slices[p.name]][0] + self.hi[self.slices[p.name]][0]))
            out.append(self.vector(full))
        return out


def model_of(family: Family, values: dict) -> Microfacet:
    """The model of a family at parameter values (per-channel ones as RGB arrays)."""
    if family.anisotropic:
        ax, ay, tangent = float(values["alpha_x"]), float(values["alpha_y"]), math.radians(float(values["tangent"]))
    else:
        ax = ay = float(values["alpha"])
        tangent = 0.0
    if family.fresnel == "conductor":
        fres = Fresnel("conductor", eta=np.asarray(values["eta"], dtype=np.float64) * np.ones(3),
                       k=np.asarray(values["k"], dtype=np.float64) * np.ones(3))
    elif family.fresnel == "dielectric":
        fres = Fresnel("dielectric", eta=np.full(3, float(values["eta"])))
    else:
        fres = Fresnel("schlick", f0=np.asarray(values["f0"], dtype=np.float64) * np.ones(3))
    diffuse = np.asarray(values.get("diffuse", 0.0), dtype=np.float64) * np.ones(3)
    second = None
    if family.lobes == 2:
        s = float(values["second_alpha"])
        second = distribution(family.ndf, s, s)
    return Microfacet(distribution(family.ndf, ax, ay), fres, diffuse=diffuse,
                      correlated=family.masking == "height-correlated", second=second,
                      second_weight=float(values.get("second_weight", 0.0)), tangent=tangent)


# ------------------------------------------------------------------ data
@dataclass
class FitData:
    """The measured bins a fit uses: bin-centre directions, values, standard errors, weights (per row:
    one bin; per column: a channel, or the luminance), and which entries were measured."""

    wi: np.ndarray
    wo: np.ndarray
    f: np.ndarray
    se: np.ndarray
    weight: np.ndarray
    cos_i: np.ndarray
    grazing: np.ndarray  # θi or θo beyond the cut-off
    valid: np.ndarray
    channels: str
    flat: np.ndarray  # the bins' flat indices in the table
    corr: np.ndarray | None = None  # (rows, 3): what a bin holds over the model at its centre (fit_with_run)
    shot: bool = False  # the table's variances follow its means (VARIANCE_KEY): χ² is reweighted

    @property
    def n(self) -> int:
        return int(self.valid.sum())

    def take(self, rows) -> FitData:
        return FitData(self.wi[rows], self.wo[rows], self.f[rows], self.se[rows], self.weight[rows],
                       self.cos_i[rows], self.grazing[rows], self.valid[rows], self.channels, self.flat[rows],
                       None if self.corr is None else self.corr[rows], self.shot)


def fit_data(table, channels: str = "rgb", cutoff_deg: float = CUTOFF_DEG, source: str = "TABLE",
             correction: np.ndarray | None = None) -> FitData:
    """The measured bins of ``table`` a fit takes (see the module docstring); InputError when there are none.
    ``correction`` (shape table.shape + (3,)): per bin and channel, what the bin holds over the model's value at
    its centre (:func:`gonio.studies.fitrun.fit_with_run`); the model's centre values are multiplied by it."""
    if channels not in ("rgb", "luminance"):
        raise InputError("--channels", f"rgb or luminance, got {channels!r}")
    shape = tuple(table.shape)
    measured = table.measured  # (..., 3): counted samples in the channel (a filled layer is not in it)
    aniso = len(shape) == 4  # an anisotropic table (θh, φh, θd, φd): its bins' directions carry φh
    up = above_horizon4(shape) if aniso else above_horizon(shape)
    idx = np.nonzero(up & measured.any(axis=-1))
    if aniso:
        th, ph, td, pd = bin_angles4(shape)
        wi, wo = from_half_diff(th[idx[0]], td[idx[2]], pd[idx[3]], ph[idx[1]])
    else:
        th, td, pd = bin_angles(shape)
        wi, wo = from_half_diff(th[idx[0]], td[idx[1]], pd[idx[2]])
    wi, wo = np.asarray(wi), np.asarray(wo)
    centre_up = (wi[:, 2] > 0) & (wo[:, 2] > 0)  # a bin cut by the horizon whose centre is below it: left out
    idx, wi, wo = tuple(a[centre_up] for a in idx), wi[centre_up], wo[centre_up]
    if idx[0].size == 0:
        raise InputError(source, "the table has no measured bins above the horizon: nothing to fit (a filled "
                         "layer is never fitted)")
    f = table.mean[idx]
    valid = measured[idx]
    se = _std_errors(table, idx, valid)
    if channels == "luminance":
        keep = valid.all(axis=1)
        f = (f[keep] @ LUMA)[:, None]
        se = np.sqrt((se[keep] ** 2) @ (LUMA**2))[:, None]
        idx, wi, wo = tuple(a[keep] for a in idx), wi[keep], wo[keep]
        valid = np.ones((idx[0].size, 1), dtype=bool)
        if idx[0].size == 0:
            raise InputError(source, "no bin is measured in all three channels: fit --channels rgb")
    cut = math.cos(math.radians(cutoff_deg))
    corr = None if correction is None else np.asarray(correction, dtype=np.float64)[idx]
    measure = bin_measure4(shape) if aniso else bin_measure(shape)
    return FitData(wi, wo, f, se, measure[idx], np.clip(wi[:, 2], 0.0, 1.0),
                   (wi[:, 2] < cut) | (wo[:, 2] < cut), valid, channels, np.ravel_multi_index(idx, shape), corr,
                   table.metadata.get(VARIANCE_KEY) == VARIANCE_SHOT)


def _std_errors(table, idx, valid) -> np.ndarray:
    """The table's standard error of each (bin, channel) taken, NaN where none is known. The rows (bin index
    arrays ``idx``, one per axis) are in the table's C order (np.nonzero's), so valid's entries in C order are the
    mask's."""
    se = np.full(valid.shape, np.nan)
    full = np.zeros(table.mean.shape, dtype=bool)
    full[tuple(a[:, None] for a in idx) + (np.arange(3)[None, :],)] = valid
    se[valid] = table.std_error(where=full)
    return se


# ------------------------------------------------------------------ residuals and the fit
def _predict(family: Family, layout: _Layout, x, data: FitData) -> np.ndarray:
    return _predict_model(model_of(family, layout.values(x)), data)


def _predict_model(model, data: FitData) -> np.ndarray:
    f = model.eval(data.wi, data.wo)
    if data.corr is not None:
        f = f * data.corr
    return (f @ LUMA)[:, None] if data.channels == "luminance" else f


class _Residuals:
    """The residual vector of a metric over the entries it takes (see the module docstring)."""

    def __init__(self, data: FitData, metric: str, source: str = "TABLE"):
        self.data, self.metric = data, metric
        take = data.valid.copy()
        if metric == "cosine":
            take &= ~data.grazing[:, None]
        elif metric == "chi2":
            take &= np.isfinite(data.se) & (data.se > 0)
            if not take.any():
                raise InputError(source, "the table carries no standard errors (a MERL .binary, an analytic "
                                 "table, one sample per bin): use --metric cosine or log")
        if not take.any():
            raise InputError(source, f"no measured bin is left for the {metric} metric (all beyond the grazing "
                             "cut-off?)")
        self.take = take
        w = np.broadcast_to(data.weight[:, None], data.f.shape)[take]
        self.sw = np.sqrt(w / w.sum())
        self.cos = np.broadcast_to(data.cos_i[:, None], data.f.shape)[take]
        self.f = data.f[take]
        self.inv_se = 1.0 / data.se[take] if metric == "chi2" else None
        self.log_f = np.log1p(np.maximum(self.f, 0.0) * self.cos)

    @property
    def m(self) -> int:
        return int(self.take.sum())

    def scale_derivative(self) -> np.ndarray:
        """(m, channels): ∂r/∂δ_c of each residual, the data of channel c scaled by (1 + δ_c)."""
        nc = self.take.shape[1]
        chan = np.broadcast_to(np.arange(nc), self.take.shape)[self.take]
        if self.metric == "cosine":
            d = -self.sw * self.f * self.cos
        elif self.metric == "log":
            fc = np.maximum(self.f, 0.0) * self.cos
            d = -self.sw * fc / (1.0 + fc)
        else:
            d = -self.f * self.inv_se
        out = np.zeros((d.size, nc))
        out[np.arange(d.size), chan] = d
        return out

    def __call__(self, pred: np.ndarray) -> np.ndarray:
        p = pred[self.take]
        if self.metric == "cosine":
            return self.sw * (p - self.f) * self.cos
        if self.metric == "log":
            return self.sw * (np.log1p(np.maximum(p, 0.0) * self.cos) - self.log_f)
        return (p - self.f) * self.inv_se


@dataclass
class FitResult:
    family: Family
    metric: str
    channels: str
    names: list
    x: np.ndarray
    se: np.ndarray  # NaN for a parameter at a bound
    corr: np.ndarray
    values: dict
    cost: float  # the metric's RMS (cosine, log) or χ² (chi2)
    dof: int
    metrics: dict  # every metric at the optimum: cosine_rms, log_rms, chi2_dof (None without errors)
    n_bins: int
    starts: int
    nfev: int
    wall_s: float
    at_bound: list = field(default_factory=list)
    #: (parameters, channels): each parameter's change per unit relative scale of a channel's data
    scale_sensitivity: np.ndarray | None = None

    @property
    def model(self) -> Microfacet:
        return model_of(self.family, self.values)

    def calibration_se(self, rel_se) -> np.ndarray:
        """Each parameter's standard error from a radiometric calibration whose K has relative standard errors
        ``rel_se`` (R, G, B; module docstring), NaN at a bound. A luminance fit takes the channels' errors
        weighted by the luminance weights (exact for a grey table)."""
        rel = np.asarray(rel_se, dtype=np.float64).reshape(3)
        S = self.scale_sensitivity
        if S.shape[1] == 1:
            rel = np.array([math.sqrt(float(np.sum((LUMA * rel) ** 2)))])
        se = np.sqrt(np.sum((S * rel[None, :]) ** 2, axis=1))
        return np.where([n in self.at_bound for n in self.names], math.nan, se)


def _lsq(fun, x0, lo, hi, tight: bool, max_nfev: int):
    # tight: the refinements (a table made from the model comes back to 1e-6 relative); else the coarse pass
    tol = 1e-14 if tight else 1e-6
    return least_squares(fun, x0, bounds=(lo, hi), method="trf", x_scale="jac", ftol=tol, xtol=tol, gtol=tol,
                         max_nfev=max_nfev)


def _every(data: FitData, most: int) -> FitData:
    """Every s-th bin, at most ``most`` of them: a deterministic subsample."""
    step = max(1, int(math.ceil(data.f.shape[0] / most)))
    return data if step == 1 else data.take(slice(None, None, step))


def fit_table(table: BRDFTable, family: Family, metric: str = "log", channels: str = "rgb",
              bounds: dict | None = None, cutoff_deg: float = CUTOFF_DEG, source: str = "TABLE",
              data: FitData | None = None, correction: np.ndarray | None = None, x0=None,
              variance_at=None, reweight: bool = True) -> FitResult:
    """Fit ``family`` to the measured bins of ``table`` by ``metric`` (see the module docstring).
    ``variance_at``: for χ² on a table whose variances follow its means, the model (a Microfacet) whose values
    the variances are taken at, refined from ``x0`` in one solve (fit_with_run's rounds); None: the fit's own
    reweighting rounds, unless ``reweight`` is False (a first fit whose caller reweights)."""
    if metric not in METRICS:
        raise InputError("--metric", f"unknown metric {metric!r}; expected one of: {', '.join(METRICS)}")
    if family.anisotropic and len(tuple(table.shape)) != 4:
        raise InputError("--model", f"{family.name} needs an anisotropic table, whose bins carry the half vector's "
                         "azimuth φh: reduce a run planned with gonio plan --anisotropic")
    # one BLAS thread: the optimiser's small SVDs leave OpenBLAS's threads spinning, which starves the
    # model's parallel kernel — on two cores the fit ran 10 times slower (decision 0032)
    with threadpool_limits(1, user_api="blas"):
        if data is None:
            data = fit_data(table, channels, cutoff_deg, source, correction)
        if metric != "chi2" or not data.shot or (variance_at is None and not reweight):
            return _fit(table, family, metric, channels, bounds, cutoff_deg, source, data, x0)
        if variance_at is not None:
            r = _fit(table, family, metric, channels, bounds, cutoff_deg, source, _at_model(data, variance_at), x0)
            r.metrics = {**r.metrics, "reweighted": 1}
            return r
        r = _fit(table, family, metric, channels, bounds, cutoff_deg, source, data, x0)
        rounds = 0
        for rounds in range(1, REWEIGHT_ROUNDS + 1):
            new = _fit(table, family, metric, channels, bounds, cutoff_deg, source, _at_model(data, r.model), r.x)
            new.wall_s += r.wall_s
            new.nfev += r.nfev
            new.starts = r.starts
            done = small_step(new, r.x)
            r = new
            if done:
                break
        r.metrics = {**r.metrics, "reweighted": rounds}
        return r


def small_step(r: FitResult, previous) -> bool:
    """Whether ``r`` moved every parameter from ``previous`` by under 0.3 of its standard error (a parameter
    without one, at a bound: by under 1e-6 relative)."""
    scale = np.where(np.isfinite(r.se) & (r.se > 0), r.se, np.maximum(np.abs(r.x), 1e-12) * 1e-6)
    return bool(np.all(np.abs(r.x - np.asarray(previous)) <= 0.3 * scale))


def _at_model(data: FitData, model) -> FitData:
    """``data`` with each bin's standard error moved to ``model``'s value (module docstring): se · √(f_model /
    f), where f is RATIO_MIN_Z standard errors above zero, the ratio clipped to [1/RATIO_CLIP, RATIO_CLIP]."""
    pred = _predict_model(model, data)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = pred / data.f
        ok = np.isfinite(data.se) & (data.f > RATIO_MIN_Z * data.se) & np.isfinite(ratio)
    ratio = np.where(ok, np.clip(np.where(ok, ratio, 1.0), 1.0 / RATIO_CLIP, RATIO_CLIP), 1.0)
    return replace(data, se=data.se * np.sqrt(ratio))


def _fit(table, family, metric, channels, bounds, cutoff_deg, source, data, x0=None) -> FitResult:
    t0 = time.perf_counter()
    data = data if data is not None else fit_data(table, channels, cutoff_deg, source)
    nc = data.f.shape[1]
    full = _Residuals(data, metric, source)
    sub, mid = _every(data, COARSE_BINS), _every(data, MEDIUM_BINS)
    coarse, medium = _Residuals(sub, metric, source), _Residuals(mid, metric, source)
    if family.lobes == 1 and any(k.startswith("second_") for k in (bounds or {})):
        raise InputError("--bound", "second_alpha and second_weight are the second lobe's: give --lobes 2")
    one = replace(family, lobes=1)
    lay1 = _Layout(one, nc, {k: v for k, v in (bounds or {}).items() if not k.startswith("second_")})
    nfev = 0

    def run(fam, lay, res, dat, x0, tight, most):
        nonlocal nfev
        # a small subsample's evaluations on one thread: waking numba's pool for each costs more than the loop
        with serial() if dat.f.shape[0] < SERIAL_BINS else contextlib.nullcontext():
            r = _lsq(lambda x: res(_predict(fam, lay, x, dat)), x0, lay.lo, lay.hi, tight, most)
        nfev += r.nfev
        return r

    def refine(fam, lay, x0):
        """The best start on the medium subsample, then on every bin (a few iterations from there)."""
        r = run(fam, lay, medium, mid, x0, True, 200) if mid is not data else None
        return run(fam, lay, full, data, x0 if r is None else r.x, True, 200 if r is None else 40)

    def best_of(fam, lay, starts):
        if SCREENED_STARTS and len(starts) > SCREENED_STARTS:
            with serial() if sub.f.shape[0] < SERIAL_BINS else contextlib.nullcontext():
                # a start whose model is not finite on the subsample is the last to be kept
                at = [float(np.sum(coarse(_predict(fam, lay, x0, sub)) ** 2)) for x0 in starts]
            at = [c if math.isfinite(c) else math.inf for c in at]
            keep = sorted(sorted(range(len(starts)), key=lambda i: (at[i], i))[:SCREENED_STARTS])
            starts = [starts[i] for i in keep]
        return min((run(fam, lay, coarse, sub, x0, False, 30) for x0 in starts), key=lambda r: (r.cost, tuple(r.x)))

    if x0 is not None:  # a refit near a known optimum (fit_with_run's rounds): the refinement alone
        lay = lay1 if family.lobes == 1 else _Layout(family, nc, bounds)
        fam = one if family.lobes == 1 else family
        r = refine(fam, lay, np.clip(np.asarray(x0, dtype=np.float64), lay.lo, lay.hi))
        n_starts = 1
    elif family.lobes == 1:
        starts = lay1.starts()
        n_starts = len(starts)
        lay, fam = lay1, one
        r = refine(fam, lay, best_of(one, lay1, starts).x)
    else:
        starts = lay1.starts()
        fam = family
        lay = _Layout(family, nc, bounds)
        v1 = lay1.values(refine(one, lay1, best_of(one, lay1, starts).x).x)
        seeds = []
        for a2 in (0.25 * v1["alpha"], 4.0 * v1["alpha"]):
            for w in (0.25, 0.5):
                seeds.append(lay.vector({**v1, "second_alpha": a2, "second_weight": w}))
        n_starts = len(starts) + len(seeds)
        r = refine(fam, lay, best_of(fam, lay, seeds).x)
    x, J = r.x.copy(), np.array(r.jac, dtype=np.float64)
    if fam.lobes == 2:
        # a mixture is the same for (α, α₂, w) and (α₂, α, 1 − w): the second lobe is the sharper one, where the
        # bounds allow the swap (the columns of J follow the parameters, w's with its sign flipped)
        a, a2, w = lay.slices["alpha"].start, lay.slices["second_alpha"].start, lay.slices["second_weight"].start
        if (x[a2] > x[a] and lay.lo[a] == lay.lo[a2] and lay.hi[a] == lay.hi[a2]
                and lay.lo[w] <= 1.0 - x[w] <= lay.hi[w]):
            x[[a, a2]] = x[[a2, a]]
            x[w] = 1.0 - x[w]
            J[:, [a, a2]] = J[:, [a2, a]]
            J[:, w] = -J[:, w]
    if fam.anisotropic:
        _one_way(x, J, lay)
    m, n = full.m, x.size
    dof = max(1, m - n)
    rss = float(np.sum(r.fun**2))
    try:
        cov = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:  # pragma: no cover - pinv of a finite matrix converges
        cov = np.full((n, n), np.nan)
    if metric != "chi2":
        cov = cov * rss / dof
    sens = -np.linalg.pinv(J.T @ J) @ (J.T @ full.scale_derivative())  # Gauss–Newton steps per channel scale
    span = lay.hi - lay.lo
    at_bound = [lay.names[q] for q in range(n) if min(x[q] - lay.lo[q], lay.hi[q] - x[q]) <= 1e-9 * max(span[q], 1)]
    var = np.diag(cov).copy()
    se = np.sqrt(np.maximum(var, 0.0))
    for q, nm in enumerate(lay.names):
        if nm in at_bound:
            se[q] = math.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.maximum(var, 0.0))
        corr = cov / np.outer(d, d)
    corr = np.where(np.isfinite(corr), np.clip(corr, -1.0, 1.0), 0.0)
    for q, nm in enumerate(lay.names):  # a parameter at a bound has no quadratic model there: no correlations
        if nm in at_bound:
            corr[q, :] = corr[:, q] = 0.0
            corr[q, q] = 1.0
    values = lay.values(x)
    pred = _predict(fam, lay, x, data)
    metrics = {}
    for mt in METRICS:
        try:
            res = full if mt == metric else _Residuals(data, mt, source)
        except InputError:
            metrics[f"{mt}_rms" if mt != "chi2" else "chi2_dof"] = None
            continue
        v = res(pred)
        if mt == "chi2":
            metrics["chi2_dof"] = float(np.sum(v**2) / max(1, res.m - n))
        else:
            metrics[f"{mt}_rms"] = float(math.sqrt(np.sum(v**2)))
    cost = rss if metric == "chi2" else math.sqrt(rss)
    return FitResult(fam, metric, data.channels, list(lay.names), x, se, corr, values, cost, dof, metrics,
                     int(data.f.shape[0]), n_starts, int(nfev), time.perf_counter() - t0, at_bound, sens)


def _one_way(x, J, lay) -> None:
    """An anisotropic fit's (αx, αy, τ) in place, reported one way: (αx, αy, τ) is the model (αy, αx, τ + 90°), and
    τ the model τ + 180°, so αx ≥ αy (where their bounds are alike) and τ in (−90°, 90°]. The columns of J follow
    the swap; a shift of τ leaves its column as it is."""
    a, b, t = lay.slices["alpha_x"].start, lay.slices["alpha_y"].start, lay.slices["tangent"].start
    if x[a] < x[b] and lay.lo[a] == lay.lo[b] and lay.hi[a] == lay.hi[b]:
        x[[a, b]] = x[[b, a]]
        J[:, [a, b]] = J[:, [b, a]]
        x[t] += 90.0
    x[t] = 90.0 - (90.0 - x[t]) % 180.0


def compare_families(table: BRDFTable, metric: str = "log", channels: str = "rgb", lobes: int = 1,
                     families=FAMILIES, cutoff_deg: float = CUTOFF_DEG, source: str = "TABLE") -> list[FitResult]:
    """Every family fitted (the same data), sorted by the chosen metric, best first."""
    data = fit_data(table, channels, cutoff_deg, source)
    out = []
    for f in families:
        fam = Family(f.ndf, f.fresnel, f.diffuse, lobes, f.masking)
        out.append(fit_table(table, fam, metric, channels, None, cutoff_deg, source, data=data))
    key = {"cosine": "cosine_rms", "log": "log_rms", "chi2": "chi2_dof"}[metric]
    return sorted(out, key=lambda r: (r.metrics[key], r.family.label))


# ------------------------------------------------------------------ the material file
def material_doc(result: FitResult, name: str) -> dict:
    """The fitted model as gonio's material document (``[material]``), loadable by load_material."""
    v, fam = result.values, result.family
    rgb = [round(float(x), 10) for x in np.asarray(v.get("diffuse", np.zeros(3))) * np.ones(3)]
    t = {"name": name, "description": f"fitted by gonio fit: {fam.label}, {result.metric} metric",
         "model": "microfacet", "ndf": fam.ndf}
    if fam.anisotropic:
        t.update(alpha_x=float(v["alpha_x"]), alpha_y=float(v["alpha_y"]), tangent_deg=float(v["tangent"]))
    else:
        t["alpha"] = float(v["alpha"])
    t["fresnel"] = fam.fresnel
    if fam.fresnel == "conductor":
        t["eta"] = [float(x) for x in np.asarray(v["eta"]) * np.ones(3)]
        t["k"] = [float(x) for x in np.asarray(v["k"]) * np.ones(3)]
    elif fam.fresnel == "dielectric":
        t["eta"] = float(v["eta"])
    else:
        t["f0"] = [float(x) for x in np.asarray(v["f0"]) * np.ones(3)]
    t["diffuse"] = rgb
    t["masking"] = fam.masking
    if fam.lobes == 2:
        t["second_alpha"] = float(v["second_alpha"])
        t["second_weight"] = float(v["second_weight"])
    return {"material": t}


def family_of(doc: dict) -> Family | None:
    """The family of a material document (``{"material": {...}}``), None for a Lambertian one."""
    t = doc["material"]
    if t.get("model") != "microfacet":
        return None
    d = t.get("diffuse", 0.0)
    has_diffuse = bool(np.any(np.asarray(d, dtype=np.float64) > 0))
    aniso = ("alpha_x" in t and t.get("alpha_x") != t.get("alpha_y")) or bool(t.get("tangent_deg", 0.0))
    return Family(t.get("ndf", "ggx"), t["fresnel"], has_diffuse, 2 if "second_alpha" in t else 1,
                  t.get("masking", "height-correlated"), aniso)


def truth_of(doc: dict, names) -> dict:
    """A material document's parameters under a fit's names (eta_r, …); None where it has none (an
    anisotropic α, Schlick's F0 given as η)."""
    t = doc["material"]
    out = {}
    for name in names:
        base, _, ch = name.rpartition("_") if name[-2:] in ("_r", "_g", "_b") else (name, "", "")
        # an anisotropic fit's tangent is the file's tangent_deg (0 where it has none: the material's x)
        v = t.get(base) if base != "tangent" else t.get("tangent_deg", 0.0 if "alpha_x" in t else None)
        if v is None:
            out[name] = None
            continue
        a = np.broadcast_to(np.asarray(v, dtype=np.float64), (3,))
        out[name] = float(a["rgb".index(ch)]) if ch else float(a[0])
    return out


def material_text(result: FitResult, name: str, comments=()) -> str:
    """The material file of a fit: ``comments`` as a ``#`` block, then the [material] table."""
    from gonio.base.tomlfile import dumps_toml

    head = "".join(f"# {ln}\n" if ln else "#\n" for ln in comments)
    return head + ("\n" if head else "") + dumps_toml(material_doc(result, name))
