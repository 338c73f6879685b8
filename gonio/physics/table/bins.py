"""The bins of gonio's isotropic tables in half/difference angles: their edges, centres, the horizon, the
measure and the values an analytic material gives them (the table itself: :mod:`gonio.physics.table.core`).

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
"""

from __future__ import annotations

import functools
import math

import numpy as np

from gonio.base.errors import InputError
from gonio.physics.geometry import from_half_diff

__all__ = ["MAX_TABLE_BINS", "MERL_SHAPE", "above_horizon", "bin_angles", "bin_edges", "bin_index", "bin_measure",
           "bin_values", "reachable_bins"]

MERL_SHAPE = (90, 90, 180)
_HALF_PI = 0.5 * math.pi


#: The most bins a table may have: 2²⁵ = 33.5 M, 23 × MERL's 1.46 M. A table holds six float64/int64 arrays
#: of three channels (144 bytes a bin: 4.8 GB at the limit) and filling one from a material takes a few times
#: that again, so a resolution past it would not fit a 24 GB machine; a typo such as 100000,100000,100000
#: (10¹⁵ bins, 144 PB) is refused here, before anything is allocated, not by a MemoryError (issue 30).
MAX_TABLE_BINS = 1 << 25


#: The largest magnitude a table's value (a mean, a standard error, a weight or one of its sums) may have.
#: The brightest real BRDF peaks are about 1e6 1/sr; the limit keeps every later product of two of them (a
#: variance, Σw², a median's midpoint) a finite float64, where a stored 1e308 overflowed `table info`.
MAX_TABLE_VALUE = 1e100
#: and the smallest non-zero weight: a standard error divides by the weight squared
MIN_TABLE_WEIGHT = 1e-100


def check_magnitude(name, a, what: str, field: str | None = None) -> None:
    """Refuse values beyond :data:`MAX_TABLE_VALUE` read from a table file (one InputError naming ``what``)."""
    if a.size and float(np.max(np.abs(a))) > MAX_TABLE_VALUE:
        raise InputError(name, f"{what} beyond ±{MAX_TABLE_VALUE:g}: not a BRDF table's values (real peaks are "
                         "about 1e6 1/sr)", field=field)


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


def _bin_quadrature(material, shape, i, j, k, n, l=None, n_phi_h: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The n³-point average of ``material`` over bins (i, j, k) (broadcasting
    index arrays) by the pair measure, over the points with both directions
    above the surface: (values (..., 3), whether any point was above). With
    ``l`` (φh bin indices of an anisotropic table of ``n_phi_h`` bins over 2π;
    gonio.physics.table.anisobins) the n⁴-point average over (θh, φh, θd, φd) bins
    (i, l, j, k); the measure does not depend on φh."""
    nh, nd, nphi = shape
    x, w = np.polynomial.legendre.leggauss(n)
    nodes, weights = 0.5 * (x + 1.0), 0.5 * w  # on [0, 1]
    i, j, k = (np.asarray(a) for a in (i, j, k))
    lead = np.broadcast_shapes(i.shape, j.shape, k.shape, np.shape(0 if l is None else l))
    phis = [(0.0, 1.0)] if l is None else [((np.asarray(l) + td) * (2.0 * math.pi / n_phi_h), wd)
                                            for td, wd in zip(nodes, weights)]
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
                for ph, wd in phis:
                    wi, wo = from_half_diff(th, td, (k + tc) * (math.pi / nphi), ph)
                    ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
                    wgt = np.where(ok, jac * (wc * wd), 0.0)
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
