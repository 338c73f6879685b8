"""Isotropic BRDF tables in half/difference angles, with per-bin statistics.

The bins are those of the MERL database (Matusik et al. 2003), at any
resolution (n_θh, n_θd, n_φd), MERL's being (90, 90, 180):

* θh ∈ [0, π/2] with the square-root mapping: bin i starts at (i/n_θh)² π/2,
  so bins are dense near the specular peak;
* θd ∈ [0, π/2], linear: bin j starts at j (π/2)/n_θd;
* φd ∈ [0, π), linear, after the reciprocity fold (φd < 0 → φd + π):
  bin k starts at k π/n_φd.

What a bin holds (docs/decisions/0021-one-bin-convention.md): the average
of the BRDF over the bin, which is what a measurement gives (the mean of the
pixels that fell in it). The angle a bin stands for — in the CSV's angle
columns, in plots, as the node of trilinear lookup, where an analytic table is
evaluated by default — is its centre in index space: θh = ((i + ½)/n_θh)² π/2,
θd = (j + ½)(π/2)/n_θd, φd = (k + ½)π/n_φd; the value there is the bin average
to second order in the bin's width (the midpoint rule), and a small
Gauss–Legendre rule per bin (:meth:`BRDFTable.from_material`, ``samples``)
gives the average itself.

The bin of an angle is MERL's reader's (BRDFRead.cpp, Matusik et al. 2003),
with its operations in its order, so that a direction on a bin's edge falls
where every MERL tool puts it: θh index = floor(sqrt(θh/(π/2)·n·n)),
θd index = floor(θd/(π/2)·n), φd: φd < 0 → φd + π, then floor(φd/π·n); each
clamped to its range (φd = π therefore lands in the last bin, as MERL's
reader has it; any finite φd is first brought into [-π, π] mod 2π).
A centre is half a bin from both edges, so index → centre → index is the
identity for every bin, through direction vectors too, with no offset.

The bins a table can hold are those with some pair of directions above the
surface (:func:`above_horizon`): the one denominator of every coverage.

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

from gonio.base.errors import InputError
from gonio.physics._jit import jit, pjit, threads
from gonio.physics._jit import prange as _prange
from gonio.physics.geometry import from_half_diff, to_half_diff

__all__ = [
    "MERL_SHAPE",
    "MAX_TABLE_BINS",
    "BRDFTable",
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
    "fill_nearest",
    "negative_means",
]

MERL_SHAPE = (90, 90, 180)
_HALF_PI = 0.5 * math.pi
_FIELDS = ("count", "sum_w", "sum_w2", "mean", "m2", "var_num")


#: The most bins a table may have: 2²⁵ = 33.5 M, 23 × MERL's 1.46 M. A table holds six float64/int64 arrays
#: of three channels (144 bytes a bin: 4.8 GB at the limit) and filling one from a material takes a few times
#: that again, so a resolution past it would not fit a 24 GB machine; a typo such as 100000,100000,100000
#: (10¹⁵ bins, 144 PB) is refused here, before anything is allocated, not by a MemoryError (issue 30).
MAX_TABLE_BINS = 1 << 25


def _check_shape(shape) -> tuple[int, int, int]:
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or any(n < 1 for n in shape):
        raise ValueError(f"a table resolution is three positive bin counts (n_theta_h, n_theta_d, n_phi_d), got {shape}")
    n = math.prod(shape)
    if n > MAX_TABLE_BINS:
        raise InputError("resolution", f"{','.join(map(str, shape))} is {n:,} bins ({n * 144 / 1e9:,.3g} GB of "
                         f"statistics); a table holds at most {MAX_TABLE_BINS:,} bins (MERL's is 1,458,000)")
    return shape


def bin_index(theta_h, theta_d, phi_d, shape=MERL_SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin indices (i, j, k) of half/difference angles (radians): those MERL's
    reader gives (BRDFRead.cpp: theta_half_index, theta_diff_index,
    phi_diff_index), edges included; see the module docstring.

    >>> [int(x) for x in bin_index(0.0, np.pi / 4, -0.1)]
    [0, 45, 174]
    """
    nh, nd, nphi = _check_shape(shape)
    # Clamped and folded before scaling, so that any finite angle gives a
    # valid index (an unclamped 1e308 would overflow the integer cast).
    # Clipping leaves an angle already in range bit for bit as it is.
    th = np.clip(np.asarray(theta_h, dtype=np.float64), 0.0, _HALF_PI)
    td = np.clip(np.asarray(theta_d, dtype=np.float64), 0.0, _HALF_PI)
    pd = np.asarray(phi_d, dtype=np.float64)
    # MERL's fold is for φd in [-π, π] (what atan2 returns); any other finite
    # φd is first brought there (mod 2π), which leaves in-range values exact.
    pd = np.where(np.abs(pd) <= math.pi, pd, np.mod(pd + math.pi, 2.0 * math.pi) - math.pi)
    pd = np.where(pd < 0.0, pd + math.pi, pd)  # reciprocity: φd → φd + π
    # MERL's operations in MERL's order: θh/(π/2)·n·n, then the square root.
    # sqrt(θh/(π/2))·n is the same number in exact arithmetic but rounds
    # differently, and on an edge that decides the bin.
    i = np.floor(np.sqrt(th / _HALF_PI * nh * nh)).astype(np.intp)
    j = np.floor(td / _HALF_PI * nd).astype(np.intp)
    k = np.floor(pd / math.pi * nphi).astype(np.intp)
    return np.clip(i, 0, nh - 1), np.clip(j, 0, nd - 1), np.clip(k, 0, nphi - 1)


def bin_edges(shape=MERL_SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bins' edges (θh, θd, φd), radians, as three 1-D arrays of n + 1
    values: bin i of θh spans [edges[i], edges[i + 1])."""
    nh, nd, nphi = _check_shape(shape)
    return (
        (np.arange(nh + 1) / nh) ** 2 * _HALF_PI,
        np.arange(nd + 1) * (_HALF_PI / nd),
        np.arange(nphi + 1) * (math.pi / nphi),
    )


def bin_angles(shape=MERL_SHAPE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The angles the bins stand for — their centres in index space — as three
    1-D arrays (θh, θd, φd), radians: ((i + ½)/n)² π/2, (j + ½)(π/2)/n,
    (k + ½)π/n. See the module docstring."""
    nh, nd, nphi = _check_shape(shape)
    return (
        ((np.arange(nh) + 0.5) / nh) ** 2 * _HALF_PI,
        (np.arange(nd) + 0.5) * (_HALF_PI / nd),
        (np.arange(nphi) + 0.5) * (math.pi / nphi),
    )


def above_horizon(shape=MERL_SHAPE) -> np.ndarray:
    """Boolean mask of shape ``shape`` (read-only, computed once per shape):
    the bins a table can hold — those holding some pair of directions both
    above the surface. A measurement's pixels can reach each of them, an
    analytic table fills each of them, and they are the one denominator of
    every coverage gonio prints. See :func:`_above_horizon`."""
    return _above_horizon(tuple(int(n) for n in shape))


@functools.lru_cache(maxsize=8)
def _above_horizon(shape) -> np.ndarray:
    """The mask of :func:`above_horizon`. With φh = 0 (isotropy),
    cos θi = cos θh cos θd - sin θh sin θd cos φd and
    cos θo = cos θh cos θd + sin θh sin θd cos φd (the z components of
    :func:`gonio.physics.geometry.from_half_diff`), so the lower of the two is
    cos θh cos θd - sin θh sin θd |cos φd|. On [0, π/2] it falls as θh or θd
    grows, so its largest value in a bin is at the bin's lowest θh and θd and
    at the φd of the bin nearest 90°: the bin holds a pair above the surface
    exactly when that value is > 0.
    """
    eh, ed, ep = bin_edges(shape)
    lo, hi = ep[:-1], ep[1:]
    c = np.where((lo <= _HALF_PI) & (hi >= _HALF_PI), 0.0, np.minimum(np.abs(np.cos(lo)), np.abs(np.cos(hi))))
    th, td = eh[:-1][:, None, None], ed[:-1][None, :, None]
    mask = np.cos(th) * np.cos(td) - np.sin(th) * np.sin(td) * c[None, None, :] > 0
    mask.setflags(write=False)  # shared by every caller: nobody may change it
    return mask


def _highest_pair(shape, i, j, k) -> tuple[np.ndarray, np.ndarray]:
    """The pair (wi, wo) of bins (i, j, k) that is highest above the surface
    (see :func:`_above_horizon`): at the bin's lowest θh and θd and its φd
    nearest 90°. A point of the bin's closure, used where no quadrature point
    of a bin cut by the horizon lies above it."""
    eh, ed, ep = bin_edges(shape)
    return from_half_diff(eh[i], ed[j], np.clip(_HALF_PI, ep[k], ep[k + 1]))


def _bin_quadrature(material, shape, i, j, k, n) -> tuple[np.ndarray, np.ndarray]:
    """The n³-point average of ``material`` over bins (i, j, k) (broadcasting
    index arrays) by the pair measure, over the points with both directions
    above the surface: (values (..., 3), whether any point was above)."""
    nh, nd, nphi = shape
    x, w = np.polynomial.legendre.leggauss(n)
    nodes, weights = 0.5 * (x + 1.0), 0.5 * w  # on [0, 1]
    i, j, k = (np.asarray(a) for a in (i, j, k))
    lead = np.broadcast_shapes(i.shape, j.shape, k.shape)
    acc = np.zeros(lead + (3,))
    wsum = np.zeros(lead)
    for ta, wa in zip(nodes, weights):
        u = i + ta
        th = (u / nh) ** 2 * _HALF_PI
        jac_h = wa * np.sin(th) * u  # ∝ sin θh dθh/du
        for tb, wb in zip(nodes, weights):
            td = (j + tb) * (_HALF_PI / nd)
            jac = jac_h * (wb * np.sin(td) * np.cos(td))
            for tc, wc in zip(nodes, weights):
                wi, wo = from_half_diff(th, td, (k + tc) * (math.pi / nphi))
                ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
                wgt = np.where(ok, jac * wc, 0.0)
                acc += wgt[..., None] * np.where(ok[..., None], material.eval(wi, wo), 0.0)
                wsum += wgt
    has = wsum > 0
    return acc / np.where(has, wsum, 1.0)[..., None], has


#: quadrature points per axis in the bins cut by the horizon whose centre is
#: below it, where ``samples`` = 1 has no centre value to take (2: 8 points)
_CUT_SAMPLES = 2


def bin_values(material, shape=MERL_SHAPE, samples: int = 1, chunk: int = 1 << 18) -> np.ndarray:
    """What each bin holds for an analytic material (φh = 0; isotropic),
    shape shape + (3,), 1/sr; 0 in the bins no pair above the surface reaches
    (not :func:`above_horizon`).

    A bin's value is the BRDF's average over the bin (what a measurement
    gives; docs/decisions/0021). ``samples`` = 1 (the default) takes the value
    at the bin's centre, the midpoint rule: the average to second order in the
    bin's width, one evaluation per bin. ``samples`` = n > 1 averages n³
    points per bin, the n-point Gauss–Legendre rule in each of the three index
    coordinates (u = sqrt(θh/(π/2))·n_θh, θd, φd), weighted by the pair measure
    dωi dωo = 4 sin θh sin θd cos θd dθh dθd dφd dφh (Rusinkiewicz 1998;
    dθh = (π/2)·2u/n_θh² du): exact for a BRDF that is a polynomial of degree
    2n - 1 in them across the bin. Points with a direction on or below the
    surface are left out of the average, as a measurement has no pixels there.
    A bin cut by the horizon whose centre lies below it (about 1.6 % of
    MERL's) is averaged over its part above with max(n, 2)³ points, and where
    none of them is above, takes the value of its pair highest above the
    surface.
    """
    nh, nd, nphi = _check_shape(shape)
    shape = (nh, nd, nphi)
    samples = int(samples)
    if samples < 1:
        raise ValueError(f"samples is the number of quadrature points per bin and axis, >= 1; got {samples}")
    up = above_horizon(shape)
    out = np.zeros(shape + (3,))
    redo = np.zeros(shape, dtype=bool)  # bins of `up` without a value yet
    rows = max(1, chunk // (nd * nphi))
    J = np.arange(nd)[None, :, None]
    K = np.arange(nphi)[None, None, :]
    for a in range(0, nh, rows):
        I = np.arange(a, min(nh, a + rows))[:, None, None]
        if samples == 1:
            wi, wo = from_half_diff(((I + 0.5) / nh) ** 2 * _HALF_PI, (J + 0.5) * (_HALF_PI / nd),
                                    (K + 0.5) * (math.pi / nphi))
            out[a : a + I.shape[0]] = material.eval(wi, wo)
            has = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        else:
            out[a : a + I.shape[0]], has = _bin_quadrature(material, shape, I, J, K, samples)
        redo[a : a + I.shape[0]] = ~has
    redo &= up
    if redo.any():
        ii, jj, kk = np.nonzero(redo)
        if samples == 1:
            vals, has = _bin_quadrature(material, shape, ii, jj, kk, _CUT_SAMPLES)
            out[ii, jj, kk] = vals
            ii, jj, kk = ii[~has], jj[~has], kk[~has]
        if ii.size:
            out[ii, jj, kk] = material.eval(*_highest_pair(shape, ii, jj, kk))
    return np.where(up[..., None], out, 0.0)


@functools.lru_cache(maxsize=8)
def _bin_measure(shape) -> np.ndarray:
    nh, nd, nphi = shape
    th, td, _ = bin_angles(shape)
    i = np.arange(nh)
    dth = (((i + 1) / nh) ** 2 - (i / nh) ** 2) * _HALF_PI
    w = (np.sin(th) * dth)[:, None, None] * (np.sin(td) * np.cos(td))[None, :, None] * (_HALF_PI / nd) * (math.pi / nphi)
    w = np.ascontiguousarray(np.broadcast_to(w, shape))
    w.setflags(write=False)
    return w


def bin_measure(shape=MERL_SHAPE) -> np.ndarray:
    """Each bin's share of the (ωi, ωo) measure, shape ``shape`` (read-only, cached):
    dωi dωo = 4 cos θd dωh dωd = 4 sin θh cos θd sin θd dθh dφh dθd dφd
    (Rusinkiewicz 1998, "A new change of variables for efficient BRDF
    representation", §3), taken at the bin's centre and times its extent
    (θh's from MERL's squared edges); the constant 4 · 2π of φh is left out."""
    return _bin_measure(_check_shape(shape))


#: a table's metadata key for the θd range its rig reaches, [low, high] degrees
REACHABLE_KEY = "reachable_theta_d_deg"
#: and for how far θh moves from one pixel to the next on it, degrees
THETA_H_STEP_KEY = "theta_h_step_deg"
#: a table's metadata key for how its samples' variances were formed; VARIANCE_SHOT: each sample's variance is
#: the noise model's at its own measured signal (photon shot noise), so a bin's variance follows its mean
VARIANCE_KEY = "variance_model"
VARIANCE_SHOT = "shot-noise at the measured signal"


def reachable_bins(shape, theta_d_deg) -> np.ndarray:
    """The bins a rig can reach, shape ``shape``: above the horizon
    (:func:`above_horizon`) and with a θd interval that meets the rig's range
    ``theta_d_deg`` = (low, high), degrees. θd is half the angle between the
    light and the camera seen from the sample, which a rig's arm travel and
    its light–camera separation bound (:meth:`gonio.rigs.kinematics.RigModel.theta_d_range`)."""
    lo, hi = (math.radians(float(x)) for x in theta_d_deg)
    _, ed, _ = bin_edges(shape)
    meets = (ed[1:] > lo) & (ed[:-1] < hi)  # the open bin meets the closed range: a bin touching it at a point does not
    return above_horizon(shape) & meets[None, :, None]


def _reachable_range(metadata):
    """The metadata's θd range when it is one ([low, high], 0 ≤ low ≤ high ≤ 90, finite), else None: the key is
    a report's aid, so a table whose metadata lacks it, or mangles it, is read as before (no reachable block)."""
    r = metadata.get(REACHABLE_KEY) if isinstance(metadata, dict) else None
    if (isinstance(r, list) and len(r) == 2 and all(isinstance(x, int | float) and not isinstance(x, bool)
                                                    and math.isfinite(x) for x in r) and 0 <= r[0] <= r[1] <= 90):
        return float(r[0]), float(r[1])
    return None


def coverage_counts(table) -> dict:
    """What a table holds of the bins it is expected to hold (:func:`above_horizon`):
    ``bins`` (their number), ``all_channels`` (of them, measured in every
    channel), ``per_channel`` (three counts), ``outside`` (measured bins that
    no pair above the surface reaches — a table filled by hand or by rounding
    at the horizon; not counted), ``filled`` (bins of a filled layer, not
    measured: not counted) and ``fraction`` (all_channels / bins, 0 for an
    empty mask)."""
    up = above_horizon(table.shape)
    meas = table.measured
    full = np.all(meas, axis=-1)
    n = int(np.count_nonzero(up))
    all_ch = int(np.count_nonzero(full & up))
    filled = 0
    if table.filled is not None:
        filled = int(np.count_nonzero(np.any(table.filled.mask & ~meas, axis=-1)))
    out = {
        "bins": n,
        "all_channels": all_ch,
        "per_channel": [int(np.count_nonzero(meas[..., c] & up)) for c in range(meas.shape[-1])],
        "outside": int(np.count_nonzero(np.any(meas, axis=-1) & ~up)),
        "filled": filled,
        "fraction": all_ch / n if n else 0.0,
    }
    rng = _reachable_range(table.metadata)
    if rng is not None and np.any(reachable_bins(table.shape, rng)):  # a range that meets no bin: no block
        step = table.metadata.get(THETA_H_STEP_KEY)
        ok = isinstance(step, int | float) and not isinstance(step, bool) and math.isfinite(step) and step > 0
        out["reachable"] = reachable_coverage(table, rng, float(step) if ok else None)
    return out


def reachable_coverage(table, theta_d_deg, theta_h_step_deg: float | None = None) -> dict:
    """Coverage of the bins a rig reaches (:func:`reachable_bins`): ``theta_d_deg``,
    ``bins``, ``per_channel`` and ``all_channels`` (counts of them measured),
    and the same as fractions of the measure (:func:`bin_measure`):
    ``weighted_per_channel``, ``weighted_all_channels`` — a bin near the
    specular peak (small θh) weighs little, one at grazing θd little too.

    With ``theta_h_step_deg`` (how far θh moves from one pixel to the next,
    :meth:`theta_h_step_deg` of the rig models in :mod:`gonio.rigs.kinematics`) also
    ``theta_h_step_deg`` and ``finer_than_a_pixel``: the reachable bins
    narrower in θh than that step (MERL's θh bins near 0 are a few hundredths
    of a degree) — a pixel straddles several of them, so most get no pixel of
    their own at this resolution — and ``finer_than_a_pixel_measured``: how
    many of those some pixel fell in anyway."""
    reach = reachable_bins(table.shape, theta_d_deg)
    meas = table.measured
    w = bin_measure(table.shape)
    total = float(np.sum(w[reach]))
    frac = (lambda m: float(np.sum(w[m & reach]) / total)) if total > 0 else (lambda m: 0.0)
    full = np.all(meas, axis=-1)
    out = {"theta_d_deg": [float(x) for x in theta_d_deg], "bins": int(np.count_nonzero(reach)),
           "per_channel": [int(np.count_nonzero(meas[..., c] & reach)) for c in range(meas.shape[-1])],
           "all_channels": int(np.count_nonzero(full & reach)),
           "weighted_per_channel": [frac(meas[..., c]) for c in range(meas.shape[-1])],
           "weighted_all_channels": frac(full)}
    if theta_h_step_deg is not None:
        eh, _, _ = bin_edges(table.shape)
        fine = (np.diff(eh) < math.radians(theta_h_step_deg))[:, None, None] & reach
        out |= {"theta_h_step_deg": float(theta_h_step_deg), "finer_than_a_pixel": int(np.count_nonzero(fine)),
                "finer_than_a_pixel_measured": int(np.count_nonzero(fine & np.any(meas, axis=-1)))}
    return out


def negative_means(table) -> list[dict]:
    """Where a table's measured means are below 0, per channel (a list of three
    dicts), and how far below 0 in standard errors.

    A BRDF is never negative, but the mean of noisy samples of a BRDF near 0
    can be. Each dict: ``n`` (bins with a negative mean), ``measured``
    (measured bins of the channel); where n > 0 also: of the negative ones,
    ``within`` (z = mean / standard error ≥ -2: noise about a dark bin),
    ``between`` (-3 ≤ z < -2), ``beyond`` (z < -3: not noise alone),
    ``no_error`` (no standard error to judge by), ``min_z``, ``samples``
    ([min, max] per bin), the index ranges ``i``, ``j``, ``k`` ([min, max]),
    the angle ranges ``theta_h_deg``, ``theta_d_deg``, ``phi_d_deg`` ([low edge
    of the first bin, high edge of the last], degrees), and ``lowest`` (the
    most negative bin: ``bin``, ``angles_deg`` of its centre, ``mean``,
    ``std_error``).
    """
    eh, ed, ep = (np.degrees(e) for e in bin_edges(table.shape))
    ch, cd, cp = (np.degrees(a) for a in bin_angles(table.shape))
    out = []
    for c in range(table.channels):
        m = table.measured[..., c]
        neg = m & (table.mean[..., c] < 0)
        d = {"n": int(np.count_nonzero(neg)), "measured": int(np.count_nonzero(m))}
        if d["n"]:
            i, j, kk = np.nonzero(neg)
            v = table.mean[..., c][neg]
            se = table.std_error(where=(i, j, kk, np.full(i.shape, c)))
            has = se > 0
            z = np.where(has, v / np.where(has, se, 1.0), 0.0)
            a = int(np.argmin(v))
            cnt = table.count[..., c][neg]
            d.update(
                within=int(np.count_nonzero(has & (z >= -2.0))),
                between=int(np.count_nonzero(has & (z < -2.0) & (z >= -3.0))),
                beyond=int(np.count_nonzero(has & (z < -3.0))),
                no_error=int(np.count_nonzero(~has)),
                min_z=float(np.min(z[has])) if has.any() else None,
                samples=[int(cnt.min()), int(cnt.max())],
                i=[int(i.min()), int(i.max())], j=[int(j.min()), int(j.max())], k=[int(kk.min()), int(kk.max())],
                theta_h_deg=[float(eh[i.min()]), float(eh[i.max() + 1])],
                theta_d_deg=[float(ed[j.min()]), float(ed[j.max() + 1])],
                phi_d_deg=[float(ep[kk.min()]), float(ep[kk.max() + 1])],
                lowest={"bin": [int(i[a]), int(j[a]), int(kk[a])],
                        "angles_deg": [float(ch[i[a]]), float(cd[j[a]]), float(cp[kk[a]])],
                        "mean": float(v[a]), "std_error": float(se[a])},
            )
        out.append(d)
    return out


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
class FilledLayer:
    """Estimates for unmeasured bins (e.g. :func:`fill_nearest`), kept apart
    from the statistics: a filled bin is never measured, never counted in a
    coverage and never compared. ``values`` and ``mask`` have the table's
    shape + (3,); ``method`` names how the values were made."""

    values: np.ndarray
    mask: np.ndarray
    method: str = "nearest"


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

    def copy(self) -> BRDFTable:
        t = BRDFTable(self.shape, self.metadata)
        for f in _FIELDS:
            getattr(t, f)[...] = getattr(self, f)
        t._merl_stored = self._merl_stored  # never written to; the writer checks it still applies
        t.filled = self.filled  # frozen, its arrays never written to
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

    def merge(self, other: BRDFTable) -> BRDFTable:
        """A new table holding the samples of both (exact merge); shapes must match."""
        if other.shape != self.shape:
            raise ValueError(f"cannot merge tables of shapes {self.shape} and {other.shape}")
        out = BRDFTable(self.shape, self.metadata)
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
