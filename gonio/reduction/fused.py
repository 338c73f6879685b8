"""One compiled pass per pose: HDR merge, radiometry, angles and bins of the sample's pixels.

The reducer's numpy path (:func:`gonio.reduction.reducer.pose_samples`, the
reference the tests compare with) runs a dozen passes over whole-sensor arrays
per pose: linearise each frame, merge the bracket, form (wi, wo) per pixel,
take the half vector and three inverse trigonometric functions, index the bin.
This module does the same arithmetic, in the same order, per pixel in one
loop over the pixels that see the sample only, in parallel (numba ``prange``
over blocks of pixels), and writes each pixel's (bin, f, variance). The table
accumulation that follows keeps the numpy path's order of samples
(:meth:`gonio.physics.table.BRDFTable.add_unit`), so a table is the numpy
path's to rounding (the tests hold it to 1e-12 relative, bins identical).

What each step is, with its source:

* HDR merge (:mod:`gonio.reduction.hdr`, shared/reference/raw-and-hdr.md):
  per exposure e of the bracket, shortest first, the rate (DN − black)/(t g),
  where the frame is usable (:func:`gonio.reduction.hdr.usable`: its raw reads as
  white elsewhere); the first estimate is the longest unsaturated exposure's rate, the weights
  are 1/var at that estimate, var(DN) = max(DN, 0)/k + (σr/k)², k = electrons
  per DN at the frame's gain; rate = Σ w r / Σ w, variance 1/Σ w.
* Radiometry (:mod:`gonio.reduction.reducer`): f = rate r² / (K_c cos θi),
  its variance var (r² / (K_c cos θi))².
* Angles: :func:`gonio.physics.geometry.half_vector` and
  :func:`~gonio.physics.geometry.to_half_diff` (Rusinkiewicz 1998), with
  their guards (the projection of h for θd > 45°, the degenerate pair); bins:
  :func:`gonio.physics.table.bin_index` (MERL's BRDFRead.cpp operations, in
  its order).

Geometry comes in one of two forms: the sphere's pose-independent camera side
(surface point, local frame, wo per pixel) with the light's position, from
which the kernel forms wi and r per pose; or, for any other rig, (wi, wo, r)
per pixel from the rig's ``pixel_geometry``.
"""

from __future__ import annotations

import math

import numpy as np

from gonio.physics._jit import AVAILABLE
from gonio.reduction import hdr

__all__ = ["AVAILABLE", "bracket_params", "light_geometry", "pixels", "samples_from_directions", "samples_from_light"]

if AVAILABLE:
    import numba as _nb

    _OPTS = dict(error_model="numpy", boundscheck=False, cache=True)
    _inline = _nb.njit(inline="always", **_OPTS)
    _par = _nb.njit(parallel=True, nogil=True, **_OPTS)  # nogil: the next pose decodes meanwhile
    _prange = _nb.prange
else:  # pragma: no cover - the reducer takes its numpy path
    def _inline(f):
        return f

    _par = _inline
    _prange = range

_HALF_PI = 0.5 * math.pi
_INV_HALF_PI = 1.0 / _HALF_PI
_INV_PI = 1.0 / math.pi
_TWO_PI = 2.0 * math.pi
_EPS = float(np.finfo(np.float64).eps)
#: pixels per parallel block: large enough to amortise scheduling, small enough to balance two cores
_BLOCK = 1024


def bracket_params(frames, noise):
    """The bracket's per-exposure constants, shortest exposure × gain first (the merge's order):
    (raws (e, h·w) uint16, scale = 1/(t g), t g, k = electrons per DN, (σr/k)², white (e,), black (e, 4) by
    CFA site (row parity · 2 + column parity))."""
    order = sorted(range(len(frames)), key=lambda i: frames[i].exposure_s * frames[i].gain)
    fr = [frames[i] for i in order]
    raws = np.stack([np.asarray(f.raw, dtype=np.uint16).reshape(-1) for f in fr])
    for e, f in enumerate(fr):  # a frame unusable at a pixel (hdr.usable: a neighbour near white) reads white there
        near = hdr.near_white_neighbours(f, noise)
        if near is not None:
            window, mask = near
            raws[e].reshape(np.shape(f.raw))[window][mask] = f.white_level
    scale = np.array([1.0 / (f.exposure_s * f.gain) for f in fr])
    tg = np.array([f.exposure_s * f.gain for f in fr])
    k = np.array([noise.electrons_per_dn / f.gain for f in fr])
    rn2 = (noise.read_noise_e / k) ** 2
    white = np.array([float(f.white_level) for f in fr])
    black = np.array([np.broadcast_to(np.asarray(f.black_level, dtype=np.float64), (2, 2)).reshape(4) for f in fr])
    return raws, scale, tg, k, rn2, white, black


# ------------------------------------------------------------------ pieces, branch-free so that LLVM
# vectorises the block loops (every guard is a select, as in gonio.physics.brdf.kernels)

# atan: Cephes' rational approximation (S. L. Moshier, Cephes Math Library, atan.c: P(z)/Q(z) on
# |x| ≤ 0.66, with its π/4 + atan((x − 1)/(x + 1)) reduction and its MOREBITS correction of π/4 and π/2).
_AP = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
       -1.228866684490136173410e2, -6.485021904942025371773e1)
_AQ = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
       4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17
_TAN_PI_8 = 0.41421356237309503


@_inline
def _atan2(y, x):  # pragma: no cover - compiled
    """atan2(y, x) without a libm call (which LLVM does not vectorise): within 2 ulp of numpy's
    arctan2 (tested), signed zeros and the axes included (atan2(±0, −x) = ±π, atan2(0, 0) = 0)."""
    ax = abs(x)
    ay = abs(y)
    mx = max(ax, ay)
    mn = min(ax, ay)
    big = mn > _TAN_PI_8 * mx  # the ratio mn/mx in (tan π/8, 1]: reduce by π/4
    num = mn - mx if big else mn
    den = mn + mx if big else mx
    u = num / den if den > 0.0 else 0.0  # guard: x = y = 0 has angle 0
    z = u * u
    p = (((_AP[0] * z + _AP[1]) * z + _AP[2]) * z + _AP[3]) * z + _AP[4]
    q = ((((z + _AQ[0]) * z + _AQ[1]) * z + _AQ[2]) * z + _AQ[3]) * z + _AQ[4]
    a = u * (z * p / q) + u
    r = (0.7853981633974483 + (a + 0.5 * _MOREBITS)) if big else a
    r = ((1.5707963267948966 - r) + _MOREBITS) if ay > ax else r
    r = ((3.141592653589793 - r) + 2.0 * _MOREBITS) if math.copysign(1.0, x) < 0.0 else r
    return math.copysign(r, y)


@_inline
def _angles(wi0, wi1, wi2, wo0, wo1, wo2):  # pragma: no cover - compiled
    """(θh, θd, φd, φh) of a pair: geometry.half_vector's and to_half_diff's operations, their guards as
    selects (within a few ulps of them: tested)."""
    s0 = wi0 + wo0
    s1 = wi1 + wo1
    s2 = wi2 + wo2
    d0 = wi0 - wo0
    d1 = wi1 - wo1
    d2 = wi2 - wo2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    ss = s0 * s0 + s1 * s1 + s2 * s2
    # θd > 45°: h exactly perpendicular to wi − wo (geometry.half_vector says why)
    q = (s0 * d0 + s1 * d1 + s2 * d2) / dd if dd > ss else 0.0
    s0 = s0 - q * d0
    s1 = s1 - q * d1
    s2 = s2 - q * d2
    n2 = s0 * s0 + s1 * s1 + s2 * s2
    # wi = −wo to rounding: h is the perpendicular to wi nearest the normal, wi × (n × wi); +x at wi = ±n
    p0 = -wi2 * wi0
    p1 = -wi2 * wi1
    p2 = wi0 * wi0 + wi1 * wi1
    pp = p0 * p0 + p1 * p1 + p2 * p2
    degenerate = n2 <= 64.0 * _EPS * _EPS
    s0 = (p0 if pp > 0.0 else 1.0) if degenerate else s0
    s1 = (p1 if pp > 0.0 else 0.0) if degenerate else s1
    s2 = (p2 if pp > 0.0 else 0.0) if degenerate else s2
    n2 = s0 * s0 + s1 * s1 + s2 * s2
    inn = 1.0 / math.sqrt(n2)  # one division where numpy divides three times: the same to an ulp
    hx = s0 * inn
    hy = s1 * inn
    hz = s2 * inn
    rho = math.sqrt(hx * hx + hy * hy)
    th = _atan2(rho, hz)
    pole = not rho > 4.0 * _EPS  # at the pole φh is arbitrary: 0
    irho = 1.0 / (1.0 if pole else rho)
    cp = 1.0 if pole else hx * irho
    sp = 0.0 if pole else hy * irho
    x1 = cp * wi0 + sp * wi1
    y1 = -sp * wi0 + cp * wi1
    xd = hz * x1 - rho * wi2
    zd = rho * x1 + hz * wi2
    td = _atan2(math.sqrt(xd * xd + y1 * y1), zd)
    pd = _atan2(y1, xd)
    ph = 0.0 if pole else _atan2(hy, hx)
    return th, td, pd, ph


@_inline
def _bin(wi0, wi1, wi2, wo0, wo1, wo2, nh, nph, nd, nphi):  # pragma: no cover - compiled
    """The flat bin (i nd + j) nphi + k of a pair above the surface: its angles (:func:`_angles`), then
    bin_index's operations (MERL's order); with nph > 0 an anisotropic table's ((i nph + l) nd + j) nphi + k,
    l the φh bin as anisobins.bin_index4 takes it (φh mod 2π, a division, then the floor)."""
    th, td, pd, ph = _angles(wi0, wi1, wi2, wo0, wo1, wo2)
    th = min(max(th, 0.0), _HALF_PI)
    td = min(max(td, 0.0), _HALF_PI)
    pd = pd + math.pi if pd < 0.0 else pd  # reciprocity fold, φd → φd + π (atan2 is in [−π, π])
    # bin_index's scalings, the division by π/2 or π a multiplication (an ulp apart, as the angles are)
    i = min(max(math.floor(math.sqrt(th * _INV_HALF_PI * nh * nh)), 0.0), nh - 1.0)
    j = min(max(math.floor(td * _INV_HALF_PI * nd), 0.0), nd - 1.0)
    kk = min(max(math.floor(pd * _INV_PI * nphi), 0.0), nphi - 1.0)
    ph = ph + _TWO_PI if ph < 0.0 else ph  # np.mod(φh, 2π) of atan2's [−π, π]
    l = min(max(math.floor(ph / _TWO_PI * nph), 0.0), nph - 1.0) if nph > 0 else 0.0
    return ((i * max(nph, 1) + l) * nd + j) * nphi + kk


@_inline
def _merge_block(raws, pix, site, lo, m, scale, tg, k, rn2, white, black, est, have, wsum, acc):
    """hdr.merge_bracket's operations for pixels lo … lo + m − 1, one exposure at a time over the block
    (so the inner loops vectorise): the longest unsaturated exposure's rate as the estimate, then the
    inverse-variance weighted mean at it."""  # pragma: no cover - compiled
    for q in range(m):
        est[q] = 0.0
        have[q] = 0.0
        wsum[q] = 0.0
        acc[q] = 0.0
    for e in range(raws.shape[0]):
        for q in range(m):
            v = np.float64(raws[e, pix[lo + q]])
            ok = v < white[e]
            rate = (v - black[e, site[lo + q]]) * scale[e]
            est[q] = rate if ok else est[q]
            have[q] = 1.0 if ok else have[q]
    for e in range(raws.shape[0]):
        t = tg[e]
        tt = t * t
        ik = 1.0 / k[e]
        for q in range(m):
            v = np.float64(raws[e, pix[lo + q]])
            ok = v < white[e]
            rate = (v - black[e, site[lo + q]]) * scale[e]
            pe = max(est[q], 0.0)
            # w = 1/var, var = (max(pe t, 0)/k + (σr/k)²)/(t g)²: one division (numpy's three, to an ulp)
            w = tt / (max(pe * t, 0.0) * ik + rn2[e]) if ok else 0.0
            wsum[q] += w
            acc[q] += w * rate


@_inline
def _finish(q, lo, wi0, wi1, wi2, wo0, wo1, wo2, r2, site, Ks, chan, have, wsum, acc, nh, nph, nd, nphi,
            flat, f, var):  # pragma: no cover - compiled
    """Pixel lo + q's sample: f = rate r² / (K_c cos θi), its variance, its flat entry (−1: no sample)."""
    ok = (wi2 > 0.0) & (wo2 > 0.0) & (have[q] > 0.0) & (wsum[q] > 0.0)
    iws = 1.0 / (wsum[q] if ok else 1.0)
    st = site[lo + q]
    ig = r2 / ((Ks[st] * wi2) if ok else 1.0)  # 1 / (K_c · cos θi / r²)
    f[lo + q] = (acc[q] * iws) * ig if ok else 0.0
    var[lo + q] = iws * (ig * ig) if ok else 0.0
    b = _bin(wi0, wi1, wi2, wo0, wo1, wo2, nh, nph, nd, nphi)
    flat[lo + q] = np.int64(b * 3.0 + chan[st]) if ok else -1


# The two kernels repeat their block scaffold (buffers, bounds, merge): the same lines as an inline function
# returning the buffers ran 60 % slower (measured), numba no longer keeping them local to the block.
@_par
def _light_kernel(raws, pix, site, scale, tg, k, rn2, white, black, G, lp, Ks, chan, nh, nph, nd, nphi,
                  flat, f, var):  # pragma: no cover - compiled
    """G (15, n): surface point, local frame (tx, ty, n: world vectors) and wo (local) per pixel."""
    n = pix.shape[0]
    nblock = (n + _BLOCK - 1) // _BLOCK
    for b in _prange(nblock):
        est = np.empty(_BLOCK)
        have = np.empty(_BLOCK)
        wsum = np.empty(_BLOCK)
        acc = np.empty(_BLOCK)
        lo = b * _BLOCK
        m = min(n, lo + _BLOCK) - lo
        _merge_block(raws, pix, site, lo, m, scale, tg, k, rn2, white, black, est, have, wsum, acc)
        for q in range(m):
            i = lo + q
            l0 = lp[0] - G[0, i]
            l1 = lp[1] - G[1, i]
            l2 = lp[2] - G[2, i]
            r = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
            ir = 1.0 / r
            l0 = l0 * ir
            l1 = l1 * ir
            l2 = l2 * ir
            wi0 = l0 * G[3, i] + l1 * G[4, i] + l2 * G[5, i]
            wi1 = l0 * G[6, i] + l1 * G[7, i] + l2 * G[8, i]
            wi2 = l0 * G[9, i] + l1 * G[10, i] + l2 * G[11, i]
            _finish(q, lo, wi0, wi1, wi2, G[12, i], G[13, i], G[14, i], r * r, site, Ks, chan, have, wsum, acc,
                    nh, nph, nd, nphi, flat, f, var)


@_par
def _direction_kernel(raws, pix, site, scale, tg, k, rn2, white, black, G, Ks, chan, nh, nph, nd, nphi,
                      flat, f, var):  # pragma: no cover - compiled
    """G (7, n): wi, wo (local) and the light's distance per pixel."""
    n = pix.shape[0]
    nblock = (n + _BLOCK - 1) // _BLOCK
    for b in _prange(nblock):
        est = np.empty(_BLOCK)
        have = np.empty(_BLOCK)
        wsum = np.empty(_BLOCK)
        acc = np.empty(_BLOCK)
        lo = b * _BLOCK
        m = min(n, lo + _BLOCK) - lo
        _merge_block(raws, pix, site, lo, m, scale, tg, k, rn2, white, black, est, have, wsum, acc)
        for q in range(m):
            i = lo + q
            _finish(q, lo, G[0, i], G[1, i], G[2, i], G[3, i], G[4, i], G[5, i], G[6, i] * G[6, i], site, Ks,
                    chan, have, wsum, acc, nh, nph, nd, nphi, flat, f, var)


# ---------------------------------------------------------------------------------------- public
def pixels(ys, xs, width):
    """The (flat pixel index, CFA site) arrays of pixels (ys, xs) of an image ``width`` wide."""
    ys = np.asarray(ys, dtype=np.int64)
    xs = np.asarray(xs, dtype=np.int64)
    return ys * int(width) + xs, (ys & 1) * 2 + (xs & 1)


def light_geometry(p, tx, ty, nrm, wo, pix):
    """The (15, n) geometry :func:`samples_from_light` takes: the (h, w, 3) arrays ``p``, ``tx``, ``ty``,
    ``nrm``, ``wo`` at the flat pixel indices ``pix``."""
    pix = np.asarray(pix, dtype=np.intp)
    G = np.empty((15, len(pix)))
    for a, arr in enumerate((p, tx, ty, nrm, wo)):
        flat = np.asarray(arr, dtype=np.float64).reshape(-1, 3)
        for c in range(3):  # a component at a time: take on a strided view, no (n, 3) temporary
            flat[:, c].take(pix, out=G[3 * a + c])
    return G


def samples_from_light(bracket, pix, site, cfa, G, light_position, K, shape):
    """Samples of the pixels ``pix`` (flat indices into the frames; ``site``: their CFA sites, see
    :func:`pixels`) of a bracket (:func:`bracket_params`), the geometry per pixel the surface point, its
    local frame and wo (:func:`light_geometry`), the light at ``light_position`` (world). Returns
    (flat, f, var) per pixel: flat is (bin index in the flattened shape) · 3 + channel, −1 where the
    pixel gives no sample (a direction at or below the horizon, saturated in every exposure)."""
    flat, f, var = _outputs(len(pix))
    _light_kernel(*_common(bracket, pix, site), np.ascontiguousarray(G, dtype=np.float64),
                  np.asarray(light_position, dtype=np.float64).reshape(3), *_channels(cfa, K),
                  *_dims(shape), flat, f, var)
    return flat, f, var


def samples_from_directions(bracket, pix, site, cfa, wi, wo, light_distance, K, shape):
    """As :func:`samples_from_light`, with (wi, wo) (n, 3) in the local frame and the light's distance
    (n,) given per pixel (any rig's ``pixel_geometry`` at the pixels). ``shape``: the table's, isotropic
    (three bin counts) or anisotropic (four, :mod:`gonio.physics.table.anisobins`; the local frame's x is the
    tangent φh is measured from)."""
    flat, f, var = _outputs(len(pix))
    G = np.empty((7, len(pix)))
    G[0:3] = np.asarray(wi, dtype=np.float64).reshape(-1, 3).T
    G[3:6] = np.asarray(wo, dtype=np.float64).reshape(-1, 3).T
    G[6] = np.asarray(light_distance, dtype=np.float64).reshape(-1)
    _direction_kernel(*_common(bracket, pix, site), G, *_channels(cfa, K), *_dims(shape), flat, f, var)
    return flat, f, var


def _dims(shape):
    """The kernels' (n_θh, n_φh, n_θd, n_φd) of a table's shape: an isotropic table's n_φh is 0 (no φh axis)."""
    shape = tuple(int(n) for n in shape)
    if len(shape) == 4:
        return shape
    nh, nd, nphi = shape
    return nh, 0, nd, nphi


def _outputs(n):
    return np.empty(n, dtype=np.int64), np.empty(n), np.empty(n)


def _common(bracket, pix, site):
    raws, scale, tg, k, rn2, white, black = bracket
    return (raws, np.ascontiguousarray(pix, dtype=np.int64), np.ascontiguousarray(site, dtype=np.int64),
            scale, tg, k, rn2, white, black)


def _channels(cfa, K):
    """Per CFA site: K of its channel, and the channel."""
    chan = np.asarray(cfa, dtype=np.int64).reshape(4)
    return np.asarray(K, dtype=np.float64)[chan], chan
