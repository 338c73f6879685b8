"""Microfacet normal distributions and Smith masking–shadowing.

Two distributions, isotropic and anisotropic (widths ``alpha_x``, ``alpha_y``
along the local x and y axes; ``alpha`` is the microfacet width, the RMS slope
for Beckmann, never a "roughness" with a hidden mapping):

* :class:`GGX` — Trowbridge–Reitz (Walter, Marschner, Li, Torrance,
  "Microfacet Models for Refraction through Rough Surfaces", EGSR 2007, eq. 33;
  anisotropic form from Heitz 2014, eq. 85):
  D(m) = 1 / (π αx αy (mx²/αx² + my²/αy² + mz²)²).
* :class:`Beckmann` — (Walter 2007, eq. 25; Heitz 2014, eq. 84):
  D(m) = exp(-(mx²/αx² + my²/αy²)/mz²) / (π αx αy mz⁴).

Smith masking (E. Heitz, "Understanding the Masking-Shadowing Function in
Microfacet-Based BRDFs", JCGT 3(2), 2014), with a² = (αx² wx² + αy² wy²)/wz²
the squared slope variance seen from w (Heitz eq. 80):

* GGX: Λ = (-1 + sqrt(1 + a²)) / 2 (Heitz eq. 86),
* Beckmann: Λ = (erf(ν) - 1)/2 + exp(-ν²)/(2 ν sqrt(π)), ν = 1/a (Heitz eq. 87),
* G1(w, m) = χ⁺(w·m) / (1 + Λ(w)) (Heitz eq. 43),
* G2 separable = G1(wi, m) G1(wo, m) (Heitz eq. 98),
* G2 height-correlated = χ⁺(wi·m) χ⁺(wo·m) / (1 + Λ(wi) + Λ(wo)) (Heitz eq. 99).

Numerics. Everything near the horizon is computed through the *projected*
Lambda, cos θ · Λ(w), which stays finite as cos θ → 0 (it tends to
sqrt(αx² wx² + αy² wy²)/2 for GGX and to the same over sqrt(π) for Beckmann),
so G2 / (4 cos θi cos θo) — the form the BRDF needs — is evaluated without a
division by a vanishing cosine (see :meth:`MicrofacetDistribution.visibility`).
Widths are floored at :data:`ALPHA_MIN` (see there).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from scipy import special

from gonio.physics._numerics import as_float, float_dtype, tiny
from gonio.physics.geometry import dot

__all__ = ["ALPHA_MIN", "MicrofacetDistribution", "GGX", "Beckmann", "distribution"]

#: Smallest microfacet width the distributions evaluate with; smaller widths
#: are raised to it. At 1e-6 the peak D = 1/(π α²) ≈ 3e11 and every
#: intermediate (slopes over α, squared) stays inside float32's range, where a
#: narrower lobe would overflow it; 1e-6 rad is also far below the angular
#: resolution of any goniometer (MERL's finest θh bin is 2e-4 rad wide).
#: pbrt-v4 floors at 1e-4 for the same reason (TrowbridgeReitzDistribution).
ALPHA_MIN = 1e-6

_SQRT_PI = math.sqrt(math.pi)


def _components(w, dtype):
    w = as_float(w, dtype)
    if w.shape[-1:] != (3,):
        raise ValueError(f"expected directions of shape (..., 3), got shape {w.shape}")
    return w[..., 0], w[..., 1], w[..., 2]


@dataclass(frozen=True)
class MicrofacetDistribution(ABC):
    """A microfacet normal distribution with its Smith masking function.

    Parameters
    ----------
    alpha_x, alpha_y : float
        Microfacet widths along the local x and y axes (> 0). Isotropic when equal.
    """

    alpha_x: float
    alpha_y: float

    def __post_init__(self):
        for name in ("alpha_x", "alpha_y"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, v)

    @property
    def isotropic(self) -> bool:
        return self.alpha_x == self.alpha_y

    def _alphas(self, dtype):
        ax = max(self.alpha_x, ALPHA_MIN)
        ay = max(self.alpha_y, ALPHA_MIN)
        return dtype.type(ax), dtype.type(ay)

    def _slope_var(self, w, dtype):
        """(z, A) with A = αx² wx² + αy² wy², the projected slope variance times wz²."""
        x, y, z = _components(w, dtype)
        ax, ay = self._alphas(dtype)
        return z, (ax * x) ** 2 + (ay * y) ** 2

    def _stretched(self, m):
        """(mz, (mx/αx)² + (my/αy)², 1/(π αx αy)) in m's computation dtype."""
        m = np.asarray(m)
        dt = float_dtype(m)
        x, y, z = _components(m, dt)
        ax, ay = self._alphas(dt)
        return z, (x / ax) ** 2 + (y / ay) ** 2, dt.type(1.0 / (np.pi * float(ax) * float(ay)))

    @abstractmethod
    def D(self, m) -> np.ndarray:
        """Distribution of normals D(m) in 1/sr, 0 for m in the lower hemisphere."""

    @abstractmethod
    def _projected_lambda(self, z, A) -> np.ndarray:
        """|wz| Λ(w) from wz and A (see :meth:`_slope_var`), finite at wz = 0."""

    @abstractmethod
    def _slope_radius2(self, s) -> np.ndarray:
        """Squared stretched-slope radius r² at which the radial CDF of D(m) cos θm is s.

        With m ∝ (αx r cos ψ, αy r sin ψ, 1) the measure D(m) cos θm dm is
        ds dψ / (2π) on [0, 1) × [0, 2π): the map behind NDF importance
        sampling (Walter 2007, eqs. 28 and 35), used here for quadrature.
        """

    def projected_lambda(self, w) -> np.ndarray:
        """cos θ · Λ(w) for directions w; finite (and not 0) at the horizon."""
        dt = float_dtype(np.asarray(w))
        z, A = self._slope_var(np.asarray(w), dt)
        return self._projected_lambda(np.abs(z), A)

    def smith_lambda(self, w) -> np.ndarray:
        """Smith's Λ(w) (Heitz 2014 §5). Diverges at the horizon: there the
        cosine is floored at the dtype's smallest normal number, which gives a
        large finite value instead of inf."""
        dt = float_dtype(np.asarray(w))
        z, A = self._slope_var(np.asarray(w), dt)
        az = np.abs(z)
        return self._projected_lambda(az, A) / np.maximum(az, tiny(dt))

    def G1(self, w, m=None) -> np.ndarray:
        """Smith masking G1(w, m) = χ⁺(w·m) χ⁺(w·n) / (1 + Λ(w)) (Heitz 2014 eq. 43).

        With ``m`` omitted the χ⁺(w·m) factor is left out (the macrosurface form).
        """
        w = np.asarray(w)
        dt = float_dtype(w) if m is None else float_dtype(w, np.asarray(m))
        z, A = self._slope_var(w, dt)
        up = z > 0
        zs = np.where(up, z, 0.0)
        pl = self._projected_lambda(zs, A)
        den = zs + pl
        # Guard: den = 0 only for the zero vector or w on the horizon with
        # A = 0 (impossible for a unit vector); G1 = 0 there.
        g = np.where(up & (den > 0), zs / np.where(den > 0, den, 1.0), 0.0)
        if m is not None:
            g = np.where(dot(as_float(w, dt), as_float(m, dt)) > 0, g, 0.0)
        return g

    def _lambdas(self, wi, wo, dt):
        zi, Ai = self._slope_var(wi, dt)
        zo, Ao = self._slope_var(wo, dt)
        up = (zi > 0) & (zo > 0)
        zi = np.where(up, zi, 0.0)
        zo = np.where(up, zo, 0.0)
        return up, zi, zo, self._projected_lambda(zi, Ai), self._projected_lambda(zo, Ao)

    def G2(self, wi, wo, m=None, correlated: bool = True) -> np.ndarray:
        """Smith masking–shadowing G2(wi, wo, m) (Heitz 2014 eqs. 98, 99).

        ``correlated=True`` is the height-correlated form, ``False`` the
        separable one. With ``m`` omitted the χ⁺(w·m) factors are left out.
        """
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo) if m is None else float_dtype(wi, wo, np.asarray(m))
        up, zi, zo, pli, plo = self._lambdas(wi, wo, dt)
        if correlated:
            # zi zo / (zi zo + zo·(zi Λi) + zi·(zo Λo)) = 1 / (1 + Λi + Λo)
            num = zi * zo
            den = num + zo * pli + zi * plo
        else:
            # [zi / (zi + zi Λi)] · [zo / (zo + zo Λo)] = G1(wi) G1(wo)
            num = zi * zo
            den = (zi + pli) * (zo + plo)
        ok = up & (den > 0)
        g = np.where(ok, num / np.where(ok, den, 1.0), 0.0)
        if m is not None:
            m = as_float(m, dt)
            g = np.where((dot(as_float(wi, dt), m) > 0) & (dot(as_float(wo, dt), m) > 0), g, 0.0)
        return np.clip(g, 0.0, 1.0)

    def visibility(self, wi, wo, correlated: bool = True) -> np.ndarray:
        """V = G2(wi, wo) / (4 cos θi cos θo), evaluated without dividing by the cosines.

        Height-correlated: V = 1 / (4 (zi zo + zo·(zi Λi) + zi·(zo Λo))).
        Separable: V = 1 / (4 (zi + zi Λi)(zo + zo Λo)).
        For GGX the first is the familiar 0.5 / (zo sqrt(zi² + Ai) + zi sqrt(zo² + Ao))
        (Heitz 2014; Lagarde & de Rousiers, "Moving Frostbite to PBR", 2014).
        0 unless both directions are above the surface. The m-dependent χ⁺
        factors are 1 for the half vector of a reflection, so they are omitted.

        Guard: the denominator vanishes only when both directions approach the
        horizon; it is floored at the dtype's smallest normal number, so V is
        finite (the mirror configuration at grazing truly diverges like 1/cos θ).
        """
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        up, zi, zo, pli, plo = self._lambdas(wi, wo, dt)
        if correlated:
            den = zi * zo + zo * pli + zi * plo
        else:
            den = (zi + pli) * (zo + plo)
        return np.where(up, 0.25 / np.maximum(den, tiny(dt)), 0.0)

    def quadrature(self, n_s: int = 96, n_psi: int = 96):
        """Nodes and weights for ∫ g(m) D(m) cos θm dm over the upper hemisphere.

        Returns (m, w) with m of shape (n_s * n_psi, 3) and weights summing to 1,
        so that Σ w g(m) ≈ ∫ g(m) D(m) cos θm dm. Gauss–Legendre in the radial
        CDF variable s of :meth:`_slope_radius2`, the periodic trapezoid rule in ψ.
        The nodes follow the lobe at any alpha: they live in stretched-slope space.
        """
        x, ws = np.polynomial.legendre.leggauss(n_s)
        s = 0.5 * (x + 1.0)
        ws = 0.5 * ws
        psi = (np.arange(n_psi) + 0.5) * (2.0 * np.pi / n_psi)
        r = np.sqrt(self._slope_radius2(s))
        ax, ay = self._alphas(np.dtype(np.float64))
        px = ax * r[:, None] * np.cos(psi)[None, :]
        py = ay * r[:, None] * np.sin(psi)[None, :]
        inv = 1.0 / np.sqrt(1.0 + px * px + py * py)
        m = np.stack((px * inv, py * inv, np.broadcast_to(inv, px.shape)), axis=-1).reshape(-1, 3)
        w = np.broadcast_to(ws[:, None] / n_psi, px.shape).reshape(-1)
        return m, w


@dataclass(frozen=True)
class GGX(MicrofacetDistribution):
    """Trowbridge–Reitz (GGX) distribution (Walter 2007; Heitz 2014 eqs. 85, 86).

    >>> d = GGX(0.5, 0.5)
    >>> round(float(d.D([0.0, 0.0, 1.0])) * np.pi * 0.25, 12)   # 1/(π α²) at m = n
    1.0
    """

    def D(self, m) -> np.ndarray:
        z, q, peak = self._stretched(m)
        s = q + z * z
        # peak = 1/(π αx αy) and (1/s)² apart: for αx, αy ≤ 1 and |m| = 1,
        # s ≥ 1, so neither factor overflows, where π αx αy s² could.
        inv = np.where(s > 0, 1.0 / np.where(s > 0, s, 1.0), 0.0)
        return np.where(z > 0, peak * inv * inv, 0.0)

    def _projected_lambda(self, z, A):
        # z Λ = (sqrt(z² + A) - z)/2 = A / (2 (sqrt(z² + A) + z)): the second
        # form has no cancellation when A ≪ z².
        den = 2.0 * (np.sqrt(z * z + A) + z)
        return np.where(den > 0, A / np.where(den > 0, den, 1.0), 0.0)

    def _slope_radius2(self, s):
        # GGX radial CDF: s = r² / (1 + r²) (Walter 2007 eq. 35).
        return s / (1.0 - s)


@dataclass(frozen=True)
class Beckmann(MicrofacetDistribution):
    """Beckmann distribution (Walter 2007 eq. 25; Heitz 2014 eqs. 84, 87).

    >>> d = Beckmann(0.3, 0.3)
    >>> round(float(d.D([0.0, 0.0, 1.0])) * np.pi * 0.09, 12)   # 1/(π α²) at m = n
    1.0
    """

    def D(self, m) -> np.ndarray:
        z, q, peak = self._stretched(m)
        up = z > 0
        zs = np.where(up, z, 1.0)
        # In the log domain: exp(-q/z² - 4 ln z) / (π αx αy). Guard: q/z² may
        # overflow to +inf only where D underflows to 0 anyway, and exp(-inf)
        # is 0 (no NaN: ln z is finite for z > 0).
        with np.errstate(over="ignore"):
            e = (q / zs) / zs  # not q / zs²: zs² underflows to 0 for zs < 1e-154
            d = np.exp(-e - 4.0 * np.log(zs)) * peak
        return np.where(up, d, 0.0)

    def _projected_lambda(self, z, A):
        # z Λ = sqrt(A)/2 · exp(-ν²) (1/sqrt(π) - ν erfcx(ν)), ν = z / sqrt(A),
        # Heitz eq. 87 times z with erfc = erfcx · exp(-ν²); finite at z = 0.
        # Guard: for A = 0 (w = n) Λ = 0; ν is clipped at 30, past which
        # exp(-ν²) underflows to 0 in float64 and ν² would only overflow.
        has = A > 0
        sa = np.sqrt(np.where(has, A, 1.0))
        nu = np.minimum(z / sa, 30.0)
        val = 0.5 * sa * np.exp(-nu * nu) * (1.0 / _SQRT_PI - nu * special.erfcx(nu))
        return np.where(has, np.maximum(val, 0.0), 0.0).astype(z.dtype, copy=False)

    def _slope_radius2(self, s):
        # Beckmann radial CDF: s = 1 - exp(-r²) (Walter 2007 eq. 28).
        return -np.log1p(-s)


def distribution(name: str, alpha_x: float, alpha_y: float | None = None) -> MicrofacetDistribution:
    """The distribution called ``name`` ("ggx" or "beckmann")."""
    kinds = {"ggx": GGX, "beckmann": Beckmann}
    try:
        cls = kinds[name]
    except KeyError:
        raise ValueError(f"unknown distribution {name!r}; expected one of {sorted(kinds)}") from None
    return cls(alpha_x, alpha_x if alpha_y is None else alpha_y)
