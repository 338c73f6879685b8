"""Multiple-scattering energy compensation (Kulla & Conty 2017).

A single-scattering microfacet BRDF loses the energy of light that bounces more
than once between microfacets: a GGX surface with α = 1 and F = 1 reflects only
about 0.6 of normally incident light. Kulla & Conty ("Revisiting Physically
Based Shading at Imageworks", SIGGRAPH 2017 course, §4) add the lobe

    f_ms(wi, wo) = F_ms · (1 - E(wi)) (1 - E(wo)) / (π (1 - E_avg)),
    F_ms = F_avg² E_avg / (1 - F_avg (1 - E_avg)),

where E(w) is the directional albedo of the single-scattering lobe with F = 1,
E_avg = (1/π) ∫ E(w) cos θ dw its cosine-weighted average and F_avg the
hemispherical average of the Fresnel term. With F = 1 the sum's albedo is
exactly 1 at every incidence, whatever E is; f_ms is reciprocal by construction.

E is tabulated once per material (only when a material turns the compensation
on): for each tabulated direction the single-scattering albedo is integrated
over microfacet normals with the distribution's own quadrature
(:meth:`MicrofacetDistribution.quadrature`), which follows the lobe at any
alpha. For an anisotropic distribution E depends on the azimuth as well, and is
tabulated over (cos θ, φ) in [0, 1] × [0, π/2] (E is even in x and in y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gonio.physics._numerics import as_float, finite_directions, float_dtype, nan_where
from gonio.physics.brdf.microfacet import MicrofacetDistribution

__all__ = ["single_scatter_albedo", "AlbedoTable", "KullaConty"]


def single_scatter_albedo(
    dist: MicrofacetDistribution, wo, correlated: bool = True, n_s: int = 96, n_psi: int = 96
) -> np.ndarray:
    """Directional albedo E(wo) = ∫ D G2 / (4 cos θi cos θo) cos θi dwi with F = 1.

    With wi the reflection of wo about m, dwi = 4 (wo·m) dm, so
    E(wo) = ∫ [4 cos θi V(wi, wo) (wo·m) / cos θm] D(m) cos θm dm, V = G2/(4 cos θi cos θo),
    which stays finite at grazing wo. ``wo`` has shape (n, 3); returns (n,).
    """
    wo = np.asarray(wo, dtype=np.float64).reshape(-1, 3)
    m, w = dist.quadrature(n_s, n_psi)
    out = np.empty(len(wo))
    # Chunks of directions keep the (directions × nodes) temporaries small.
    step = max(1, 400_000 // len(m))
    for a in range(0, len(wo), step):
        o = wo[a : a + step, None, :]
        dot = np.einsum("aki,ki->ak", o, m)  # (directions, nodes)
        wi = 2.0 * dot[..., None] * m[None] - o
        v = dist.visibility(wi, np.broadcast_to(o, wi.shape), correlated=correlated)
        g = np.where(dot > 0, 4.0 * wi[..., 2] * v * dot / m[None, :, 2], 0.0)
        out[a : a + step] = g @ w
    return np.clip(out, 0.0, 1.0)


@dataclass(frozen=True)
class AlbedoTable:
    """E(w) tabulated over t = sqrt(cos θ) (dense near grazing, where E changes
    fastest) and, for anisotropic lobes, φ in [0, π/2]; linear interpolation."""

    t: np.ndarray  # (n_t,) nodes in sqrt(cos θ), 0 … 1
    phi: np.ndarray  # (n_phi,) nodes in [0, π/2]; a single 0 when isotropic
    values: np.ndarray  # (n_t, n_phi)
    average: float  # E_avg = (1/π) ∫ E cos θ dw

    @classmethod
    def build(cls, dist: MicrofacetDistribution, correlated: bool = True, n_t: int = 65, n_phi: int = 17):
        t = np.linspace(0.0, 1.0, n_t)
        phi = np.array([0.0]) if dist.isotropic else np.linspace(0.0, 0.5 * np.pi, n_phi)
        # Node 0 stands for the grazing limit of E, not for E at exactly
        # cos θ = 0, where the BRDF (and so the integrand) is defined as 0.
        mu = np.maximum(t * t, 1e-7)
        st = np.sqrt(np.maximum(1.0 - mu * mu, 0.0))
        w = np.stack(
            np.broadcast_arrays(
                st[:, None] * np.cos(phi)[None], st[:, None] * np.sin(phi)[None], mu[:, None]
            ),
            axis=-1,
        )
        values = single_scatter_albedo(dist, w.reshape(-1, 3), correlated).reshape(len(t), len(phi))
        # E_avg = 2 ∫ E μ dμ averaged over φ; with μ = t², dμ = 2t dt:
        # E_avg = 4 ∫ E t³ dt. Gauss–Legendre on the interpolant.
        x, gw = np.polynomial.legendre.leggauss(48)
        tq = 0.5 * (x + 1.0)
        avg_phi = np.array([np.interp(tq, t, values[:, j]) for j in range(len(phi))])  # (n_phi, 48)
        per_phi = 4.0 * (avg_phi * tq**3) @ (0.5 * gw)
        average = float(per_phi[0] if len(phi) == 1 else np.trapezoid(per_phi, phi) / (0.5 * np.pi))
        return cls(t, phi, values, average)

    def __call__(self, w) -> np.ndarray:
        w = np.asarray(w)
        dt = float_dtype(w)
        w = as_float(w, dt)
        mu = np.clip(w[..., 2], 0.0, 1.0)
        tq = np.sqrt(mu)
        if len(self.phi) == 1:
            return np.interp(tq, self.t, self.values[:, 0]).astype(dt, copy=False)
        # φ folded into [0, π/2] by the symmetries x → -x and y → -y.
        phi = np.arctan2(np.abs(w[..., 1]), np.abs(w[..., 0]))
        ft = np.clip(tq * (len(self.t) - 1), 0, len(self.t) - 1)
        fp = np.clip(phi / (0.5 * np.pi) * (len(self.phi) - 1), 0, len(self.phi) - 1)
        i0 = np.minimum(ft.astype(np.intp), len(self.t) - 2)
        j0 = np.minimum(fp.astype(np.intp), len(self.phi) - 2)
        u = ft - i0
        v = fp - j0
        e = self.values
        out = (1 - u) * (1 - v) * e[i0, j0] + u * (1 - v) * e[i0 + 1, j0]
        out = out + (1 - u) * v * e[i0, j0 + 1] + u * v * e[i0 + 1, j0 + 1]
        return out.astype(dt, copy=False)


@dataclass(frozen=True)
class KullaConty:
    """The Kulla–Conty multiple-scattering lobe for one distribution and Fresnel."""

    albedo: AlbedoTable
    f_ms: np.ndarray  # (channels,) F_ms colour factor

    @classmethod
    def build(cls, dist: MicrofacetDistribution, fresnel_avg, correlated: bool = True):
        table = AlbedoTable.build(dist, correlated)
        f_avg = np.asarray(fresnel_avg, dtype=np.float64)
        e_avg = table.average
        f_ms = f_avg * f_avg * e_avg / (1.0 - f_avg * (1.0 - e_avg))
        return cls(table, f_ms)

    def eval(self, wi, wo) -> np.ndarray:
        """f_ms(wi, wo), shape (..., channels); 0 unless both are above the
        surface; NaN for a pair with a non-finite component (gonio.physics._numerics)."""
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        wi, wo, bad = finite_directions(wi, wo, dt)
        if bad is not None:
            return nan_where(self.eval(wi, wo), bad)
        up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        loss = 1.0 - self.albedo.average
        # Guard: a lobe that loses no energy (α → 0, E_avg → 1) needs no
        # compensation; dividing by 1 - E_avg ≈ 0 would amplify quadrature noise.
        if loss <= 1e-9:
            return np.zeros(up.shape + self.f_ms.shape, dtype=dt)
        k = (1.0 - self.albedo(wi)) * (1.0 - self.albedo(wo)) / (np.pi * loss)
        k = np.where(up, k, 0.0)
        return (k[..., None] * self.f_ms.astype(dt)).astype(dt, copy=False)
