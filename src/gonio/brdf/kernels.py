"""A compiled kernel for the GGX microfacet term (numba), fused over pairs.

The numpy path (:meth:`gonio.brdf.models.Microfacet.specular_numpy`) builds a
dozen (n, 3) temporaries per evaluation and stands at about 3.6 million pairs
per second on two cores; this kernel evaluates D, F and the Smith visibility of
one pair at a time, in registers, in parallel over pairs (``prange``), at
about 55 million (decision 0014). It computes exactly what the numpy path
computes — the same formulas and the same guards (Walter 2007; Heitz 2014;
pbrt-v3's real-arithmetic conductor Fresnel; the projected-Λ form of V) — in
float64 whatever the input dtype, and writes the input dtype; the tests hold
the two paths to 1e-12 (float64) and to float32 rounding.

Set ``GONIO_NO_JIT=1`` to use the numpy path everywhere (for comparisons);
without numba installed the numpy path is used.
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["AVAILABLE", "ggx_specular"]

try:  # numba is a dependency; the guard keeps gonio importable where it cannot be installed
    import numba as _nb
except ImportError:  # pragma: no cover
    _nb = None

AVAILABLE = _nb is not None and os.environ.get("GONIO_NO_JIT", "") not in ("1", "true", "yes")

CONDUCTOR, DIELECTRIC, SCHLICK = 0, 1, 2
_TINY = float(np.finfo(np.float64).tiny)


def _kernel(wi, wo, ax, ay, kind, eta, k, f0, correlated, huge, eps2, out):  # pragma: no cover - compiled
    n = wi.shape[0]
    inv_pi_axay = 1.0 / (math.pi * ax * ay)
    for p in _prange(n):
        xi, yi, zi = float(wi[p, 0]), float(wi[p, 1]), float(wi[p, 2])
        xo, yo, zo = float(wo[p, 0]), float(wo[p, 1]), float(wo[p, 2])
        if not (zi > 0.0 and zo > 0.0):
            out[p, 0] = 0.0
            out[p, 1] = 0.0
            out[p, 2] = 0.0
            continue
        # half vector: for two directions above the surface |wi + wo| > 0;
        # the length mismatch of the inputs is projected out above 45° (0002)
        sx, sy, sz = xi + xo, yi + yo, zi + zo
        dx, dy, dz = xi - xo, yi - yo, zi - zo
        dd = dx * dx + dy * dy + dz * dz
        ss = sx * sx + sy * sy + sz * sz
        if dd > ss:
            c0 = (sx * dx + sy * dy + sz * dz) / dd
            sx -= c0 * dx
            sy -= c0 * dy
            sz -= c0 * dz
        n2 = sx * sx + sy * sy + sz * sz
        if n2 <= eps2:
            # wi ≈ -wo (both on the horizon): the perpendicular to wi nearest
            # the normal, wi × (n × wi), as geometry.half_vector takes it
            sx, sy, sz = -zi * xi, -zi * yi, xi * xi + yi * yi
            n2 = sx * sx + sy * sy + sz * sz
            if not n2 > 0.0:
                sx, sy, sz, n2 = 1.0, 0.0, 0.0, 1.0
        hn = 1.0 / math.sqrt(n2)
        hx, hy, hz = sx * hn, sy * hn, sz * hn
        # D (Walter 2007 eq. 33), as 1/(π αx αy) · (1/s)²
        s = (hx / ax) ** 2 + (hy / ay) ** 2 + hz * hz
        D = 0.0
        if hz > 0.0 and s > 0.0:
            inv = 1.0 / s
            D = inv_pi_axay * inv * inv
        # visibility from projected Lambdas (Heitz 2014 eqs. 86, 99)
        Ai = (ax * xi) ** 2 + (ay * yi) ** 2
        Ao = (ax * xo) ** 2 + (ay * yo) ** 2
        di = 2.0 * (math.sqrt(zi * zi + Ai) + zi)
        do = 2.0 * (math.sqrt(zo * zo + Ao) + zo)
        pli = Ai / di if di > 0.0 else 0.0
        plo = Ao / do if do > 0.0 else 0.0
        if correlated:
            den = zi * zo + zo * pli + zi * plo
        else:
            den = (zi + pli) * (zo + plo)
        V = 0.25 / max(den, _TINY)
        c = min(max(xi * hx + yi * hy + zi * hz, 0.0), 1.0)
        cos2 = c * c
        sin2 = 1.0 - cos2
        for ch in range(3):
            F = 0.0
            if kind == 0:  # conductor, pbrt-v3 FrConductor with the stable a² for k ≫ n
                e = eta[ch]
                kk = k[ch]
                t0 = e * e - kk * kk - sin2
                ek = e * kk
                a2b2 = math.sqrt(t0 * t0 + 4.0 * ek * ek)
                if t0 < 0.0:
                    dn = a2b2 - t0
                    a2 = 2.0 * ek * ek / dn if dn > 0.0 else 0.0
                else:
                    a2 = 0.5 * (a2b2 + t0)
                a = math.sqrt(max(a2, 0.0))
                t1 = a2b2 + cos2
                t2 = 2.0 * c * a
                if t1 + t2 > 0.0:
                    rs = (t1 - t2) / (t1 + t2)
                    t3 = cos2 * a2b2 + sin2 * sin2
                    t4 = t2 * sin2
                    rp = rs * (t3 - t4) / (t3 + t4)
                    F = 0.5 * (rs + rp)
            elif kind == 1:  # dielectric (pbrt-v4 FrDielectric); c > 0: light arrives from outside
                e = eta[ch]
                if e != 1.0:
                    sin2_t = sin2 / (e * e)
                    ct = math.sqrt(max(1.0 - sin2_t, 0.0))  # TIR: ct = 0 gives F = 1
                    dpar = e * c + ct
                    dperp = c + e * ct
                    if dpar != 0.0 and dperp != 0.0:
                        rpar = (e * c - ct) / dpar
                        rperp = (c - e * ct) / dperp
                        F = 0.5 * (rpar * rpar + rperp * rperp)
            else:  # Schlick
                m = 1.0 - c
                m2 = m * m
                F = f0[ch] + (1.0 - f0[ch]) * (m2 * m2 * m)
            F = min(max(F, 0.0), 1.0)
            out[p, ch] = min((D * F) * V, huge)


if _nb is not None:
    _prange = _nb.prange
    _compiled = _nb.njit(parallel=True, cache=True)(_kernel)
else:  # pragma: no cover
    _compiled = None


def ggx_specular(wi, wo, alpha_x, alpha_y, kind, eta, k, f0, correlated, dtype) -> np.ndarray:
    """D F G2 / (4 cos θi cos θo) of a GGX lobe for (..., 3) direction arrays,
    shape (..., 3) in ``dtype``. ``kind``: "conductor", "dielectric" or "schlick"."""
    wi, wo = np.broadcast_arrays(np.asarray(wi), np.asarray(wo))
    lead = wi.shape[:-1]
    a = np.ascontiguousarray(wi.reshape(-1, 3))
    b = np.ascontiguousarray(wo.reshape(-1, 3))
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
        b = b.astype(np.float64)
    if b.dtype != a.dtype:
        b = b.astype(a.dtype)
    out = np.empty((a.shape[0], 3), dtype=dtype)
    code = {"conductor": CONDUCTOR, "dielectric": DIELECTRIC, "schlick": SCHLICK}[kind]
    z = np.zeros(3)
    _compiled(a, b, float(alpha_x), float(alpha_y), code,
              np.asarray(eta if eta is not None else z, dtype=np.float64),
              np.asarray(k if k is not None else z, dtype=np.float64),
              np.asarray(f0 if f0 is not None else z, dtype=np.float64), bool(correlated),
              float(np.finfo(dtype).max), 64.0 * float(np.finfo(a.dtype).eps) ** 2, out)
    return out.reshape(lead + (3,))
