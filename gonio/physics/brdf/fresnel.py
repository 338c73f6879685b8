"""Fresnel reflectance of unpolarised light.

* :func:`fresnel_dielectric` — exact, for a real relative index of refraction
  eta = n_t / n_i, with total internal reflection (pbrt-v4 ``FrDielectric``,
  §9.3; Born & Wolf, *Principles of Optics*, §1.5).
* :func:`fresnel_conductor` — exact, for a complex index eta + i k (pbrt-v4
  ``FrComplex``, §9.3.6): the dielectric formula with a complex index.
* :func:`fresnel_schlick` — Schlick's approximation F0 + (1 - F0)(1 - cos θ)^5
  (C. Schlick, "An Inexpensive BRDF Model for Physically-based Rendering",
  Computer Graphics Forum 13(3), 1994).

The difference that matters for measurement: with eta = 1 (no interface) the
exact formulas give F = 0 at every angle, while Schlick's gives (1 - cos θ)^5,
which rises to 1 at grazing incidence — Schlick's approximation is a fit of the
*shape* of F for F0 well above 0 and does not vanish when the indices match.
For any real interface (eta ≠ 1) the exact reflectance goes to 1 at grazing
incidence.

All functions take ``cos_theta_i`` of shape (...) and indices that broadcast
against it (for example a (..., 1) cosine against a (3,) RGB index gives
(..., 3)); they return reflectance in [0, 1].
"""

from __future__ import annotations

import numpy as np

from gonio.physics._numerics import as_float, float_dtype, safe_sqrt

__all__ = [
    "fresnel_dielectric",
    "fresnel_conductor",
    "fresnel_schlick",
    "schlick_f0",
    "hemispherical_average",
]


def fresnel_dielectric(cos_theta_i, eta) -> np.ndarray:
    """Exact Fresnel reflectance of a dielectric interface.

    Parameters
    ----------
    cos_theta_i : array_like
        Cosine of the angle of incidence, measured from the side light arrives
        on. A negative value means light arrives from inside the medium: the
        interface is then seen with the inverse index 1/eta (pbrt-v4).
    eta : array_like
        Relative index n_t / n_i (> 0).

    Examples
    --------
    >>> round(float(fresnel_dielectric(1.0, 1.5)), 12)   # ((1.5-1)/(1.5+1))²
    0.04
    >>> float(fresnel_dielectric(0.5, 1.0))
    0.0
    """
    ci = np.asarray(cos_theta_i)
    eta = np.asarray(eta)
    dt = float_dtype(ci, eta)
    ci = np.clip(as_float(ci, dt), -1.0, 1.0)
    eta = as_float(eta, dt)
    ci, eta = np.broadcast_arrays(ci, eta)
    # Light from inside: flip the interface (pbrt-v4 FrDielectric).
    inside = ci < 0
    eta = np.where(inside, 1.0 / eta, eta)
    ci = np.abs(ci)
    sin2_i = np.maximum(1.0 - ci * ci, 0.0)
    sin2_t = sin2_i / (eta * eta)
    # Total internal reflection (sin²θt ≥ 1): cos θt is clamped to 0, and then
    # r∥ = r⊥ = 1 exactly, F = 1: the TIR limit needs no branch of its own.
    ct = safe_sqrt(1.0 - sin2_t)
    num_par = eta * ci - ct
    den_par = eta * ci + ct
    num_perp = ci - eta * ct
    den_perp = ci + eta * ct
    # Guard: both denominators vanish only when ci = ct = 0, which happens
    # only for eta = 1 at exactly grazing incidence; there is no interface
    # then and the limit is F = 0, not the TIR value 1.
    no_interface = (den_par == 0) | (den_perp == 0)
    safe_par = np.where(no_interface, 1.0, den_par)
    safe_perp = np.where(no_interface, 1.0, den_perp)
    r_par = num_par / safe_par
    r_perp = num_perp / safe_perp
    f = 0.5 * (r_par * r_par + r_perp * r_perp)
    f = np.where(no_interface | (eta == 1.0), 0.0, f)
    return np.clip(f, 0.0, 1.0)


def fresnel_conductor(cos_theta_i, eta, k) -> np.ndarray:
    """Exact Fresnel reflectance of a conductor with complex index eta + i k.

    The dielectric formula with a complex index (pbrt-v4 ``FrComplex``,
    §9.3.6), evaluated in real arithmetic (pbrt-v3 ``FrConductor``; the
    derivation is in Born & Wolf §13.2): with a + ib = sqrt(η̃² - sin²θ),

        Rs = (a² + b² - 2a cosθ + cos²θ) / (a² + b² + 2a cosθ + cos²θ),
        Rp = Rs (cos²θ (a² + b²) - 2a cosθ sin²θ + sin⁴θ)
                / (cos²θ (a² + b²) + 2a cosθ sin²θ + sin⁴θ),
        F = (Rs + Rp) / 2.

    ``cos_theta_i`` is clamped to [0, 1] (light cannot arrive from inside a metal).
    Real arithmetic is about five times faster than numpy's complex sqrt and
    divisions, and exact to rounding (the tests compare it with the complex form).

    Examples
    --------
    >>> n, k = 0.18, 3.42                       # gold, red
    >>> f0 = ((n - 1)**2 + k**2) / ((n + 1)**2 + k**2)
    >>> bool(abs(float(fresnel_conductor(1.0, n, k)) - f0) < 1e-12)
    True
    """
    ci = np.asarray(cos_theta_i)
    eta = np.asarray(eta)
    k = np.asarray(k)
    dt = float_dtype(ci, eta, k)
    c = np.clip(as_float(ci, dt), 0.0, 1.0)
    eta = as_float(eta, dt)
    k = as_float(k, dt)
    cos2 = c * c
    sin2 = 1.0 - cos2
    eta2 = eta * eta
    k2 = k * k
    t0 = eta2 - k2 - sin2  # Re(η̃² - sin²θ)
    ek = eta * k  # Im(η̃² - sin²θ) / 2
    a2b2 = np.sqrt(t0 * t0 + 4.0 * ek * ek)  # |η̃² - sin²θ| = a² + b²
    # a² = (|z| + Re z)/2 cancels catastrophically for Re z ≪ 0 (a strong
    # absorber, k ≫ n); there use the equal form 2 (n k)² / (|z| - Re z).
    neg = t0 < 0
    den = np.where(neg, a2b2 - t0, 1.0)
    den = np.where(den > 0, den, 1.0)
    a2 = np.where(neg, 2.0 * ek * ek / den, 0.5 * (a2b2 + t0))
    a = safe_sqrt(a2)
    t1 = a2b2 + cos2
    t2 = 2.0 * c * a
    s_den = t1 + t2
    # Guard: s_den = 0 only for η̃ = 1 at grazing incidence (no interface):
    # the limit is F = 0.
    no_interface = s_den <= 0
    rs = (t1 - t2) / np.where(no_interface, 1.0, s_den)
    t3 = cos2 * a2b2 + sin2 * sin2
    t4 = t2 * sin2
    rp = rs * (t3 - t4) / (t3 + t4)  # t3 + t4 ≥ sin⁴θ + cos²θ·|z| > 0
    f = np.where(no_interface, 0.0, 0.5 * (rs + rp))
    return np.clip(f, 0.0, 1.0)


def schlick_f0(eta, k=0.0) -> np.ndarray:
    """Normal-incidence reflectance ((n-1)² + k²)/((n+1)² + k²) (exact at θ = 0)."""
    eta = np.asarray(eta)
    k = np.asarray(k)
    dt = float_dtype(eta, k)
    eta = as_float(eta, dt)
    k = as_float(k, dt)
    return ((eta - 1.0) ** 2 + k * k) / ((eta + 1.0) ** 2 + k * k)


def fresnel_schlick(cos_theta_i, f0) -> np.ndarray:
    """Schlick's approximation F0 + (1 - F0)(1 - cos θ)^5.

    ``cos_theta_i`` is clamped to [0, 1]. Note that it does not vanish for
    F0 = 0 (matched indices), unlike the exact formulas.

    >>> round(float(fresnel_schlick(0.0, 0.04)), 12)
    1.0
    >>> round(float(fresnel_schlick(0.5, 0.0)), 12)   # eta = 1 and still not 0
    0.03125
    """
    ci = np.asarray(cos_theta_i)
    f0 = np.asarray(f0)
    dt = float_dtype(ci, f0)
    ci = np.clip(as_float(ci, dt), 0.0, 1.0)
    f0 = as_float(f0, dt)
    m = 1.0 - ci
    m2 = m * m
    return f0 + (1.0 - f0) * (m2 * m2 * m)


def hemispherical_average(fresnel, n: int = 64) -> np.ndarray:
    """F_avg = 2 ∫₀¹ F(μ) μ dμ, the cosine-weighted hemispherical average.

    ``fresnel`` is a function of μ = cos θ of shape (n, 1) returning (n, channels).
    Gauss–Legendre with ``n`` nodes (F is smooth in μ). Kulla & Conty 2017 use
    it to colour the multiple-scattering lobe.
    """
    x, w = np.polynomial.legendre.leggauss(n)
    mu = 0.5 * (x + 1.0)
    vals = np.asarray(fresnel(mu[:, None]))
    return 2.0 * np.sum((0.5 * w * mu)[:, None] * vals, axis=0)
