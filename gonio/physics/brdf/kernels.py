"""Compiled kernels for the microfacet term (numba), fused over pairs.

The numpy path (:meth:`gonio.physics.brdf.models.Microfacet.specular_numpy`) builds a
dozen (n, 3) temporaries per evaluation and stands at about 3.6 million pairs
per second on two cores. These kernels evaluate the half vector, D, the Smith
visibility and the Fresnel term of a pair in registers, with the same formulas
and guards as the numpy path (Walter 2007; Heitz 2014; pbrt-v3's
real-arithmetic conductor Fresnel; the projected-Λ form of V), in parallel
over chunks of pairs (``prange``). Decision 0014 records the measurements.

What makes them fast (0014):

* Each chunk copies its (n, 3) inputs, block by block, into structure-of-arrays
  buffers and evaluates a branch-free loop over the block: every guard is a
  select, so LLVM vectorises the loop (4 float64 or 8 float32 lanes). The
  interleaved (n, 3) loop itself is not vectorised by LLVM.
* Fewer divisions and square roots, which are what the vector units are slow
  at: reciprocals of the widths taken once; the conductor's s and p terms
  combined into one quotient, F = (t1 - t2) t3 / ((t1 + t2)(t3 + t4)), which
  is pbrt-v3's ½(Rs + Rs (t3 - t4)/(t3 + t4)) rewritten exactly.
* float32 arithmetic for float32 input when both widths are at least
  :data:`F32_ALPHA_MIN`, where the tests prove it keeps float32's error budget
  (1e-4 relative to float64 away from grazing, tests/gonio/test_hard_cases.py);
  below it — D's peak is then so narrow that float32 rounding of the half
  vector moves D by more than the budget — the kernel computes in float64 and
  rounds once.

The non-finite rule (:mod:`gonio.physics._numerics`) is applied in the loops,
branch-free (0028): a pair with a NaN or infinite component is NaN in every
channel, with no isfinite pass over the arrays before the kernel.

The Beckmann kernel computes in float64 (its exp and erfc are libm calls that
LLVM does not vectorise); its Λ uses ν·erfc(ν) where the numpy path has
exp(-ν²)·ν·erfcx(ν), the same quantity (numba has no erfcx).

Set ``GONIO_NO_JIT=1`` to use the numpy path everywhere (for comparisons);
without numba installed the numpy path is used.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AVAILABLE", "F32_ALPHA_MIN", "microfacet_specular"]

from gonio.physics import _jit

_nb = _jit._nb
AVAILABLE = _jit.AVAILABLE

CONDUCTOR, DIELECTRIC, SCHLICK = 0, 1, 2
GGX_NDF, BECKMANN_NDF = 0, 1
#: narrowest width computed in float32 arithmetic for float32 input (0014)
F32_ALPHA_MIN = 1e-3
#: pairs per structure-of-arrays block: 9 buffers of this length stay in L1
_BLOCK = 256
_SQRT_PI = math.sqrt(math.pi)

if _nb is not None:
    _OPTS = dict(error_model="numpy", boundscheck=False, fastmath={"contract"}, cache=True)
    _jit = _nb.njit(**_OPTS)
    _inline = _nb.njit(inline="always", **_OPTS)
    _prange = _nb.prange
else:  # pragma: no cover
    def _jit(f):
        return f

    _inline = _jit
    _prange = range


# --- per-pair pieces (inlined into the block loops) ------------------------------------
# Constants arrive as typed arguments (ONE, HALF, ...), so that float32 input
# stays float32: a Python float literal would promote the loop to float64.


@_inline
def _half_vector(xi, yi, zi, xo, yo, zo, eps2, ZERO, ONE):  # pragma: no cover - compiled
    # for two directions above the surface |wi + wo| > 0; the length mismatch
    # of the inputs is projected out above 45° (0002), as geometry.half_vector
    sx = xi + xo
    sy = yi + yo
    sz = zi + zo
    dx = xi - xo
    dy = yi - yo
    dz = zi - zo
    dd = dx * dx + dy * dy + dz * dz
    ss = sx * sx + sy * sy + sz * sz
    proj = dd > ss
    c0 = (sx * dx + sy * dy + sz * dz) / (dd if proj else ONE)
    c0 = c0 if proj else ZERO
    sx = sx - c0 * dx
    sy = sy - c0 * dy
    sz = sz - c0 * dz
    n2 = sx * sx + sy * sy + sz * sz
    # wi ≈ -wo (both on the horizon): the perpendicular to wi nearest the
    # normal, wi × (n × wi), as geometry.half_vector takes it
    deg = n2 <= eps2
    sx = -zi * xi if deg else sx
    sy = -zi * yi if deg else sy
    sz = xi * xi + yi * yi if deg else sz
    n2 = sx * sx + sy * sy + sz * sz
    ok = n2 > ZERO
    sx = sx if ok else ONE
    sy = sy if ok else ZERO
    sz = sz if ok else ZERO
    n2 = n2 if ok else ONE
    hn = ONE / math.sqrt(n2)
    return sx * hn, sy * hn, sz * hn


@_inline
def _ggx_dv(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny, ZERO, ONE, TWO, QUARTER):  # pragma: no cover
    """D · V of a GGX lobe; 0 unless both directions are above the surface.

    D = peak · (1/s)², s = (hx/αx)² + (hy/αy)² + hz², peak = 1/(π αx αy)
    (Walter 2007 eq. 33): for |h| = 1 and α ≤ 1, s ≥ 1, so neither factor
    overflows, where π αx αy s² could. V = 1/(4 den) from projected Lambdas
    (Heitz 2014 eqs. 86, 99) with z Λ = A/(2 (sqrt(z² + A) + z)), which has no
    cancellation when A ≪ z²: height-correlated den = zi zo + zo Λi zi + zi Λo zo,
    separable den = (zi + zi Λi)(zo + zo Λo). The denominator vanishes only with
    both directions on the horizon; it is floored at the dtype's smallest
    normal number. (Folding D's and V's divisions into one was measured slower:
    the loop is not bound by the dividers, 0014.)
    """
    tx = hx * iax
    ty = hy * iay
    s = tx * tx + ty * ty + hz * hz
    inv = ONE / (s if s > ZERO else ONE)
    D = peak * inv * inv
    D = D if (hz > ZERO) and (s > ZERO) else ZERO
    ai = (ax * xi) * (ax * xi) + (ay * yi) * (ay * yi)
    ao = (ax * xo) * (ax * xo) + (ay * yo) * (ay * yo)
    di = TWO * (math.sqrt(zi * zi + ai) + zi)
    do = TWO * (math.sqrt(zo * zo + ao) + zo)
    pli = ai / (di if di > ZERO else ONE)
    pli = pli if di > ZERO else ZERO
    plo = ao / (do if do > ZERO else ONE)
    plo = plo if do > ZERO else ZERO
    den_c = zi * zo + zo * pli + zi * plo
    den_s = (zi + pli) * (zo + plo)
    den = den_c if corr else den_s
    V = QUARTER / (den if den > tiny else tiny)
    D = D if (zi > ZERO) and (zo > ZERO) else ZERO
    return D * V


@_inline
def _out(dv, F, huge, ZERO):  # pragma: no cover - compiled
    # D V F, finite: D V overflows only at the mirror configuration at grazing
    # incidence, where the true value diverges like 1/cos θ; there the largest
    # finite value stands in unless F = 0 (and inf · 0 would be NaN)
    r = (dv if dv < huge else huge) * F
    r = r if r < huge else huge
    return huge if (dv >= huge) and (F > ZERO) else r


@_inline
def _beckmann_zlambda(z, A):  # pragma: no cover - compiled
    # z Λ = sqrt(A)/2 · (exp(-ν²)/sqrt(π) - ν erfc(ν)), ν = z / sqrt(A) (Heitz
    # eq. 87 times z); Λ = 0 for A = 0 (w = n); ν clipped at 30 as in the numpy
    # path, past which both terms underflow to 0
    if not A > 0.0:
        return 0.0
    sa = math.sqrt(A)
    nu = min(z / sa, 30.0)
    return max(0.5 * sa * (math.exp(-nu * nu) / _SQRT_PI - nu * math.erfc(nu)), 0.0)


@_inline
def _beckmann_d_v(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny):  # pragma: no cover
    # D = exp(-q/z² - 4 ln z) / (π αx αy) (Walter 2007 eq. 25), in the log
    # domain; q/z/z, not q/z²: z² underflows for z < 1e-154
    D = 0.0
    if hz > 0.0:
        tx = hx * iax
        ty = hy * iay
        e = ((tx * tx + ty * ty) / hz) / hz
        D = math.exp(-e - 4.0 * math.log(hz)) * peak
    ai = (ax * xi) * (ax * xi) + (ay * yi) * (ay * yi)
    ao = (ax * xo) * (ax * xo) + (ay * yo) * (ay * yo)
    pli = _beckmann_zlambda(zi, ai)
    plo = _beckmann_zlambda(zo, ao)
    den = zi * zo + zo * pli + zi * plo if corr else (zi + pli) * (zo + plo)
    V = 0.25 / max(den, tiny)
    return D, V


@_inline
def _conductor(c, cos2, sin2, ee_kk, ek2, ZERO, ONE, TWO, HALF):  # pragma: no cover - compiled
    # pbrt-v3 FrConductor in real arithmetic, with the stable a² for k ≫ n:
    # a² = (|η²|… + t0)/2 = 2 e²k² / (a2b2 - t0) when t0 < 0
    t0 = ee_kk - sin2
    a2b2 = math.sqrt(t0 * t0 + TWO * TWO * ek2)
    dn = a2b2 - t0
    a2n = TWO * ek2 / (dn if dn > ZERO else ONE)
    a2n = a2n if dn > ZERO else ZERO
    a2 = a2n if t0 < ZERO else HALF * (a2b2 + t0)
    a = math.sqrt(a2 if a2 > ZERO else ZERO)
    t1 = a2b2 + cos2
    t2 = TWO * c * a
    t3 = cos2 * a2b2 + sin2 * sin2
    t4 = t2 * sin2
    # ½ (Rs + Rp), Rs = (t1 - t2)/(t1 + t2), Rp = Rs (t3 - t4)/(t3 + t4),
    # is (t1 - t2) t3 / ((t1 + t2)(t3 + t4)): one quotient instead of two
    q = (t1 + t2) * (t3 + t4)
    ok = q > ZERO
    F = (t1 - t2) * t3 / (q if ok else ONE)
    F = F if ok else ZERO
    F = F if F > ZERO else ZERO
    return F if F < ONE else ONE


@_inline
def _dielectric(c, sin2, e, ZERO, ONE, HALF):  # pragma: no cover - compiled
    # pbrt-v4 FrDielectric; c ≥ 0: light arrives from outside; total internal
    # reflection gives ct = 0 and F = 1; e = 1 (index matched) is exactly 0
    sin2_t = sin2 / (e * e)
    u = ONE - sin2_t
    ct = math.sqrt(u if u > ZERO else ZERO)
    dpar = e * c + ct
    dperp = c + e * ct
    ok = (dpar != ZERO) and (dperp != ZERO) and (e != ONE)
    rpar = (e * c - ct) / (dpar if ok else ONE)
    rperp = (c - e * ct) / (dperp if ok else ONE)
    F = HALF * (rpar * rpar + rperp * rperp)
    F = F if ok else ZERO
    return F if F < ONE else ONE


@_inline
def _schlick(c, f0, ONE):  # pragma: no cover - compiled
    m = ONE - c
    m2 = m * m
    return f0 + (ONE - f0) * (m2 * m2 * m)


@_inline
def _nonfinite(xi, yi, zi, xo, yo, zo):  # pragma: no cover - compiled
    # the non-finite rule in arithmetic: x - x is 0 for finite x and NaN for
    # NaN and ±inf, so the sum is 0 for a finite pair and NaN otherwise, and
    # adding it to a (finite, non-negative) value is exact or gives NaN. No
    # branch, no compare: the loop stays vectorised (a compare-and-select form
    # was measured 2-3x slower). Only valid without fastmath's nnan/ninf flags.
    return ((xi - xi) + (yi - yi) + (zi - zi)) + ((xo - xo) + (yo - yo) + (zo - zo))


@_inline
def _plus(r, q, up, huge, ZERO):  # pragma: no cover - compiled
    # the Lambertian term ρ/π where both directions are above the surface; the
    # sum may pass the largest finite value only where r already stands in for ∞
    r = r + (q if up else ZERO)
    return r if r < huge else huge


# --- block loops -----------------------------------------------------------------------


# parameters, in the arithmetic dtype (float64 values rounded once in Python,
# so that no float64 scalar promotes a float32 loop)
_P_AX, _P_AY, _P_IAX, _P_IAY, _P_PEAK, _P_HUGE, _P_EPS2, _P_TINY = range(8)
_P_ETA, _P_K, _P_F0, _P_EE, _P_EK2, _P_DIF = 8, 11, 14, 17, 20, 23
_P_NAN = 26
_P_LEN = 27


@_jit
def _block(X, O, m, P, ndf, kind, corr):  # pragma: no cover - compiled
    """Evaluate pairs 0..m-1 of the (6, B) buffer X into the (3, B) buffer O in
    the dtype of the parameter vector P. One loop per (distribution, Fresnel),
    so that each is branch-free."""
    ONE = P[_P_AX] / P[_P_AX]
    ZERO = ONE - ONE
    TWO = ONE + ONE
    HALF = ONE / TWO
    QUARTER = HALF * HALF
    ax, ay, iax, iay, peak = P[_P_AX], P[_P_AY], P[_P_IAX], P[_P_IAY], P[_P_PEAK]
    huge, eps2, tiny, nan = P[_P_HUGE], P[_P_EPS2], P[_P_TINY], P[_P_NAN]
    e0, e1, e2 = P[_P_ETA], P[_P_ETA + 1], P[_P_ETA + 2]
    ee0, ee1, ee2 = P[_P_EE], P[_P_EE + 1], P[_P_EE + 2]
    ek0, ek1, ek2 = P[_P_EK2], P[_P_EK2 + 1], P[_P_EK2 + 2]
    g0, g1, g2 = P[_P_F0], P[_P_F0 + 1], P[_P_F0 + 2]
    q0, q1, q2 = P[_P_DIF], P[_P_DIF + 1], P[_P_DIF + 2]  # diffuse albedo / π
    if ndf == GGX_NDF:
        if kind == CONDUCTOR:
            for p in range(m):
                xi, yi, zi, xo, yo, zo = X[0, p], X[1, p], X[2, p], X[3, p], X[4, p], X[5, p]
                hx, hy, hz = _half_vector(xi, yi, zi, xo, yo, zo, eps2, ZERO, ONE)
                dv = _ggx_dv(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny,
                             ZERO, ONE, TWO, QUARTER)
                c = xi * hx + yi * hy + zi * hz
                c = c if c > ZERO else ZERO
                c = c if c < ONE else ONE
                cos2 = c * c
                sin2 = ONE - cos2
                r0 = _out(dv, _conductor(c, cos2, sin2, ee0, ek0, ZERO, ONE, TWO, HALF), huge, ZERO)
                r1 = _out(dv, _conductor(c, cos2, sin2, ee1, ek1, ZERO, ONE, TWO, HALF), huge, ZERO)
                r2 = _out(dv, _conductor(c, cos2, sin2, ee2, ek2, ZERO, ONE, TWO, HALF), huge, ZERO)
                up = (zi > ZERO) and (zo > ZERO)
                bad = _nonfinite(xi, yi, zi, xo, yo, zo)
                O[0, p] = _plus(r0, q0, up, huge, ZERO) + bad
                O[1, p] = _plus(r1, q1, up, huge, ZERO) + bad
                O[2, p] = _plus(r2, q2, up, huge, ZERO) + bad
        elif kind == DIELECTRIC:
            for p in range(m):
                xi, yi, zi, xo, yo, zo = X[0, p], X[1, p], X[2, p], X[3, p], X[4, p], X[5, p]
                hx, hy, hz = _half_vector(xi, yi, zi, xo, yo, zo, eps2, ZERO, ONE)
                dv = _ggx_dv(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny,
                             ZERO, ONE, TWO, QUARTER)
                c = xi * hx + yi * hy + zi * hz
                c = c if c > ZERO else ZERO
                c = c if c < ONE else ONE
                sin2 = ONE - c * c
                r0 = _out(dv, _dielectric(c, sin2, e0, ZERO, ONE, HALF), huge, ZERO)
                r1 = _out(dv, _dielectric(c, sin2, e1, ZERO, ONE, HALF), huge, ZERO)
                r2 = _out(dv, _dielectric(c, sin2, e2, ZERO, ONE, HALF), huge, ZERO)
                up = (zi > ZERO) and (zo > ZERO)
                bad = _nonfinite(xi, yi, zi, xo, yo, zo)
                O[0, p] = _plus(r0, q0, up, huge, ZERO) + bad
                O[1, p] = _plus(r1, q1, up, huge, ZERO) + bad
                O[2, p] = _plus(r2, q2, up, huge, ZERO) + bad
        else:
            for p in range(m):
                xi, yi, zi, xo, yo, zo = X[0, p], X[1, p], X[2, p], X[3, p], X[4, p], X[5, p]
                hx, hy, hz = _half_vector(xi, yi, zi, xo, yo, zo, eps2, ZERO, ONE)
                dv = _ggx_dv(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny,
                             ZERO, ONE, TWO, QUARTER)
                c = xi * hx + yi * hy + zi * hz
                c = c if c > ZERO else ZERO
                c = c if c < ONE else ONE
                r0 = _out(dv, _schlick(c, g0, ONE), huge, ZERO)
                r1 = _out(dv, _schlick(c, g1, ONE), huge, ZERO)
                r2 = _out(dv, _schlick(c, g2, ONE), huge, ZERO)
                up = (zi > ZERO) and (zo > ZERO)
                bad = _nonfinite(xi, yi, zi, xo, yo, zo)
                O[0, p] = _plus(r0, q0, up, huge, ZERO) + bad
                O[1, p] = _plus(r1, q1, up, huge, ZERO) + bad
                O[2, p] = _plus(r2, q2, up, huge, ZERO) + bad
    else:
        for p in range(m):
            xi, yi, zi, xo, yo, zo = X[0, p], X[1, p], X[2, p], X[3, p], X[4, p], X[5, p]
            if not _nonfinite(xi, yi, zi, xo, yo, zo) == 0.0:
                O[0, p] = nan
                O[1, p] = nan
                O[2, p] = nan
                continue
            if not ((zi > 0.0) and (zo > 0.0)):
                O[0, p] = 0.0
                O[1, p] = 0.0
                O[2, p] = 0.0
                continue
            dif = (q0, q1, q2)
            hx, hy, hz = _half_vector(xi, yi, zi, xo, yo, zo, eps2, ZERO, ONE)
            D, V = _beckmann_d_v(xi, yi, zi, xo, yo, zo, hx, hy, hz, ax, ay, iax, iay, peak, corr, tiny)
            c = min(max(xi * hx + yi * hy + zi * hz, 0.0), 1.0)
            cos2 = c * c
            sin2 = 1.0 - cos2
            for ch in range(3):
                if kind == CONDUCTOR:
                    F = _conductor(c, cos2, sin2, P[_P_EE + ch], P[_P_EK2 + ch], 0.0, 1.0, 2.0, 0.5)
                elif kind == DIELECTRIC:
                    F = _dielectric(c, sin2, P[_P_ETA + ch], 0.0, 1.0, 0.5)
                else:
                    F = min(max(_schlick(c, P[_P_F0 + ch], 1.0), 0.0), 1.0)
                O[ch, p] = min(min((D * F) * V, huge) + dif[ch], huge)


@(_nb.njit(parallel=True, **_OPTS) if _nb is not None else _jit)
def _run(wi, wo, out, P, ndf, kind, corr):  # pragma: no cover
    """Evaluate the (n, 3) pairs in chunks, in parallel: each chunk copies a
    block into structure-of-arrays buffers of P's dtype (the arithmetic
    dtype), evaluates it and writes the block back."""
    n = wi.shape[0]
    B = _BLOCK
    nchunk = max(1, min(64, (n + 4 * B - 1) // (4 * B)))
    step = ((n + nchunk - 1) // nchunk + B - 1) // B * B
    for ci in _prange(nchunk):
        X = np.empty((6, B), P.dtype)
        O = np.empty((3, B), P.dtype)
        lo = ci * step
        hi = min(n, lo + step)
        for b0 in range(lo, hi, B):
            m = min(B, hi - b0)
            for j in range(m):
                q = b0 + j
                X[0, j] = wi[q, 0]
                X[1, j] = wi[q, 1]
                X[2, j] = wi[q, 2]
                X[3, j] = wo[q, 0]
                X[4, j] = wo[q, 1]
                X[5, j] = wo[q, 2]
            _block(X, O, m, P, ndf, kind, corr)
            for j in range(m):
                q = b0 + j
                out[q, 0] = O[0, j]
                out[q, 1] = O[1, j]
                out[q, 2] = O[2, j]


def microfacet_specular(wi, wo, ndf, alpha_x, alpha_y, kind, eta, k, f0, correlated, dtype,
                        diffuse=None) -> np.ndarray:
    """D F G2 / (4 cos θi cos θo) of a GGX or Beckmann lobe (``ndf`` "ggx" or
    "beckmann") for (..., 3) direction arrays, shape (..., 3) in ``dtype``,
    plus ``diffuse``/π (an RGB albedo) where both directions are above the
    surface. ``kind``: "conductor", "dielectric" or "schlick".

    The non-finite rule (:mod:`gonio.physics._numerics`) is applied in the
    loop: a pair with a NaN or infinite component gives NaN in every channel,
    so a caller needs no isfinite pass of its own (0028)."""
    wi, wo = np.broadcast_arrays(np.asarray(wi), np.asarray(wo))
    lead = wi.shape[:-1]
    # the directions in the computation dtype (no copy when they already are)
    a = wi.reshape(-1, 3).astype(dtype, copy=False)
    b = wo.reshape(-1, 3).astype(dtype, copy=False)
    # a broadcast operand (stride 0) is copied out; a C-contiguous one is used in place
    a = np.ascontiguousarray(a)
    b = np.ascontiguousarray(b)
    ndf_code = {"ggx": GGX_NDF, "beckmann": BECKMANN_NDF}[ndf]
    f32 = (np.dtype(dtype) == np.float32 and ndf_code == GGX_NDF
           and min(alpha_x, alpha_y) >= F32_ALPHA_MIN)
    work = np.dtype(np.float32 if f32 else np.float64)
    out = np.empty((a.shape[0], 3), dtype=dtype)
    code = {"conductor": CONDUCTOR, "dielectric": DIELECTRIC, "schlick": SCHLICK}[kind]
    z = np.zeros(3)
    eta = np.asarray(eta if eta is not None else z, dtype=np.float64)
    k = np.asarray(k if k is not None else z, dtype=np.float64)
    P = np.empty(_P_LEN)
    P[[_P_AX, _P_AY, _P_IAX, _P_IAY]] = alpha_x, alpha_y, 1.0 / alpha_x, 1.0 / alpha_y
    P[_P_PEAK] = 1.0 / (math.pi * alpha_x * alpha_y)
    P[_P_HUGE] = float(np.finfo(dtype).max)
    P[_P_EPS2] = 64.0 * float(np.finfo(a.dtype).eps) ** 2
    P[_P_TINY] = float(np.finfo(work).tiny)
    P[_P_NAN] = np.nan
    P[_P_ETA:_P_ETA + 3] = eta
    P[_P_K:_P_K + 3] = k
    P[_P_F0:_P_F0 + 3] = np.asarray(f0 if f0 is not None else z, dtype=np.float64)
    P[_P_EE:_P_EE + 3] = eta * eta - k * k
    P[_P_EK2:_P_EK2 + 3] = (eta * k) ** 2
    P[_P_DIF:_P_DIF + 3] = (np.zeros(3) if diffuse is None else np.asarray(diffuse, dtype=np.float64)) / math.pi
    _run(a, b, out, P.astype(work), ndf_code, code, bool(correlated))
    return out.reshape(lead + (3,))
