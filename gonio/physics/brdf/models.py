"""Analytic BRDF models, per RGB channel, in 1/sr.

* :class:`Lambert` — f = ρ/π.
* :class:`Microfacet` — the Cook–Torrance microfacet reflection term
  f_s = D(h) F(wi·h) G2(wi, wo) / (4 cos θi cos θo) (Walter 2007 eq. 20;
  Cook & Torrance 1982) plus an optional Lambertian term ρ/π and an optional
  Kulla–Conty multiple-scattering lobe; optionally two specular lobes
  (1 − w) f_s(α) + w f_s(α₂) of the same distribution, Fresnel and masking,
  as Ngan et al. 2005 fitted (a mixture of two normalised NDFs is a normalised
  NDF, so the mix keeps f_s's energy bound).

``eval(wi, wo)`` takes unit vectors of shape (..., 3) in the local frame and
returns (..., 3); the value is 0 unless both directions are strictly above the
surface (cos θ > 0). A pair with a NaN or infinite component gives NaN in
every channel, on the compiled and the numpy path alike, without a warning
(the non-finite rule, :mod:`gonio.physics._numerics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gonio.physics._numerics import as_float, finite_directions, float_dtype, huge, nan_where
from gonio.physics.brdf import fresnel as fr
from gonio.physics.brdf import kernels as _kernels
from gonio.physics.brdf.microfacet import GGX, Beckmann, MicrofacetDistribution
from gonio.physics.brdf.multiscatter import KullaConty
from gonio.physics.geometry import dot, half_vector

__all__ = ["Fresnel", "Lambert", "Microfacet", "isotropic_gap"]


def _rgb(v, name: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(v, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


@dataclass(frozen=True)
class Fresnel:
    """A Fresnel term per RGB channel.

    kind "dielectric": exact, real index ``eta``; "conductor": exact, complex
    index ``eta`` + i ``k``; "schlick": Schlick's approximation with ``f0``.
    """

    kind: Literal["dielectric", "conductor", "schlick"]
    eta: np.ndarray | None = None
    k: np.ndarray | None = None
    f0: np.ndarray | None = None

    def __call__(self, cos_theta) -> np.ndarray:
        """Reflectance for cosines of shape (...), returned as (..., 3)."""
        c = np.asarray(cos_theta)[..., None]
        dt = float_dtype(c)
        if self.kind == "dielectric":
            return fr.fresnel_dielectric(c, self.eta.astype(dt))
        if self.kind == "conductor":
            return fr.fresnel_conductor(c, self.eta.astype(dt), self.k.astype(dt))
        return fr.fresnel_schlick(c, self.f0.astype(dt))

    def average(self) -> np.ndarray:
        """Cosine-weighted hemispherical average per channel (Kulla & Conty's F_avg)."""
        return fr.hemispherical_average(lambda mu: self(mu[..., 0]))


@dataclass(frozen=True)
class Lambert:
    """Lambertian reflector: f = albedo / π per channel."""

    albedo: np.ndarray

    def eval(self, wi, wo) -> np.ndarray:
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        wi, wo, bad = finite_directions(wi, wo, dt)
        up = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        return nan_where(np.where(up[..., None], (self.albedo / np.pi).astype(dt), dt.type(0)), bad)


@dataclass(frozen=True)
class Microfacet:
    """Microfacet specular reflection plus optional diffuse and multiple scattering.

    Parameters
    ----------
    distribution : MicrofacetDistribution
    fresnel : Fresnel
    diffuse : (3,) Lambertian albedo added as diffuse/π (0 by default)
    correlated : height-correlated G2 (True) or separable (False)
    multiple_scattering : add the Kulla–Conty lobe; its albedo table is
        computed here, once, and only when this is True.
    second : a second specular lobe's distribution (same kind), mixed in with
        weight ``second_weight`` w ∈ [0, 1]: (1 − w) f_s + w f_s,2.
    tangent : the angle (radians) from the sample's x axis to the material's
        (the direction of ``alpha_x``), about the normal, counter-clockwise: a
        brushed sample mounted turned. The model is evaluated at the directions
        turned by −tangent (the material's frame); 0 for an isotropic one.
    """

    distribution: MicrofacetDistribution
    fresnel: Fresnel
    diffuse: np.ndarray = field(default_factory=lambda: np.zeros(3))
    correlated: bool = True
    multiple_scattering: bool = False
    second: MicrofacetDistribution | None = None
    second_weight: float = 0.0
    tangent: float = 0.0
    _ms: KullaConty | None = field(default=None, init=False, repr=False, compare=False)
    _two: list | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _rgb(self.diffuse, "diffuse"))
        w = float(self.second_weight)
        if not (math.isfinite(w) and 0.0 <= w <= 1.0):
            raise ValueError(f"second_weight must be in [0, 1], got {self.second_weight!r}")
        if not math.isfinite(float(self.tangent)):
            raise ValueError(f"tangent must be a finite angle in radians, got {self.tangent!r}")
        if self.second is not None and type(self.second) is not type(self.distribution):
            raise ValueError("the second lobe's distribution is of the first one's kind")
        if self.second is not None and self.multiple_scattering:
            raise ValueError("multiple scattering is for one lobe (Kulla-Conty's albedo tables are a single lobe's)")
        if self.second is not None:
            first = Microfacet(self.distribution, self.fresnel, correlated=self.correlated)
            object.__setattr__(self, "_two", [(first, 1.0 - w), (Microfacet(self.second, self.fresnel,
                                                                             correlated=self.correlated), w)])
        if self.multiple_scattering:
            ms = KullaConty.build(self.distribution, self.fresnel.average(), self.correlated)
            object.__setattr__(self, "_ms", ms)

    def _kernel_ndf(self) -> str | None:
        """The compiled kernel's name for this distribution, or None (numpy path)."""
        if not _kernels.AVAILABLE:
            return None
        return {GGX: "ggx", Beckmann: "beckmann"}.get(type(self.distribution))

    def _lobes(self):
        """The specular lobes: (single-lobe model, weight) pairs (built once, in __post_init__)."""
        return self._two if self._two is not None else [(self, 1.0)]

    def _mixed(self, wi, wo, term, diffuse=None) -> np.ndarray:
        """(1 − w) term(lobe 1) + w term(lobe 2), plus ``diffuse``/π where both directions are above."""
        wi, wo = np.asarray(wi), np.asarray(wo)
        dt = float_dtype(wi, wo)
        out = None
        for lobe, w in self._lobes():
            part = term(lobe) * dt.type(w)
            out = part if out is None else out + part
        if diffuse is not None and np.any(diffuse):
            up = (as_float(wi, dt)[..., 2] > 0) & (as_float(wo, dt)[..., 2] > 0)
            out = out + np.where(up[..., None], (diffuse / np.pi).astype(dt), dt.type(0))
        return np.minimum(out, huge(dt)).astype(dt, copy=False)

    def _compiled(self, wi, wo, ndf, diffuse=None) -> np.ndarray:
        if self.second is not None:
            return self._mixed(wi, wo, lambda lobe: lobe._compiled(wi, wo, ndf), diffuse)
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        ax, ay = self.distribution._alphas(np.dtype(np.float64))
        fr_ = self.fresnel
        return _kernels.microfacet_specular(wi, wo, ndf, float(ax), float(ay), fr_.kind, fr_.eta, fr_.k, fr_.f0,
                                            self.correlated, dt, diffuse)

    def _turned(self, wi, wo):
        """(wi, wo) in the material's frame: turned by −tangent about the normal (the identity for 0)."""
        if not self.tangent:
            return wi, wo
        c, s = math.cos(self.tangent), math.sin(self.tangent)

        def turn(w):
            w = np.asarray(w)
            x, y = w[..., 0], w[..., 1]
            return np.stack([c * x + s * y, c * y - s * x, w[..., 2]], axis=-1)

        return turn(wi), turn(wo)

    def specular(self, wi, wo) -> np.ndarray:
        """The single-scattering term D F G2 / (4 cos θi cos θo), shape (..., 3).

        A GGX or Beckmann lobe is evaluated by the compiled kernels
        (gonio.physics.brdf.kernels) when numba is there; they compute the same
        formulas and guards as :meth:`specular_numpy`, 10–40 times faster.
        """
        return self._specular(*self._turned(wi, wo))

    def _specular(self, wi, wo) -> np.ndarray:
        ndf = self._kernel_ndf()
        if ndf is not None:
            return self._compiled(wi, wo, ndf)  # the kernel applies the non-finite rule (0028)
        return self._specular_numpy(wi, wo)

    def specular_numpy(self, wi, wo) -> np.ndarray:
        """:meth:`specular` in numpy array expressions (any distribution)."""
        return self._specular_numpy(*self._turned(wi, wo))

    def _specular_numpy(self, wi, wo) -> np.ndarray:
        if self.second is not None:
            return self._mixed(wi, wo, lambda lobe: lobe.specular_numpy(wi, wo))
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        wi, wo, bad = finite_directions(wi, wo, dt)
        h = half_vector(wi, wo)
        d = self.distribution.D(h)
        v = self.distribution.visibility(wi, wo, self.correlated)
        f = self.fresnel(dot(wi, h))
        # D, F and V are finite by construction. (D F) V may overflow only at
        # the mirror configuration at grazing incidence, where the true value
        # diverges like 1/cos θ: the largest finite value stands in. D F comes
        # first so that F = 0 gives 0, where D V could give inf · 0 = NaN.
        with np.errstate(over="ignore"):
            out = (d[..., None] * f) * v[..., None]
        return nan_where(np.minimum(out, huge(dt)).astype(dt, copy=False), bad)

    def eval(self, wi, wo) -> np.ndarray:
        """BRDF value in 1/sr, shape (..., 3); NaN for a pair with a non-finite component."""
        return self._eval(*self._turned(wi, wo))

    def _eval(self, wi, wo) -> np.ndarray:
        ndf = self._kernel_ndf()
        if ndf is not None and self._ms is None:
            # the kernel adds the diffuse term and applies the non-finite rule in its loop: no isfinite
            # pass here, which on one core took up to four times the kernel's own time (0028)
            return self._compiled(wi, wo, ndf, self.diffuse)
        wi = np.asarray(wi)
        wo = np.asarray(wo)
        dt = float_dtype(wi, wo)
        wi, wo, bad = finite_directions(wi, wo, dt)
        if bad is not None:
            return nan_where(self._eval(wi, wo), bad)
        out = self._specular(wi, wo)
        added = False
        if np.any(self.diffuse):
            up = (as_float(wi, dt)[..., 2] > 0) & (as_float(wo, dt)[..., 2] > 0)
            out = out + np.where(up[..., None], (self.diffuse / np.pi).astype(dt), dt.type(0))
            added = True
        if self._ms is not None:
            out = out + self._ms.eval(wi, wo)
            added = True
        # the specular term is already clamped to the largest finite value; a sum may pass it
        return np.minimum(out, huge(dt)).astype(dt, copy=False) if added else out


#: Rec. 709 luminance weights, for one number per pair out of a model's RGB
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def isotropic_gap(model, pairs: int = 5_000, max_theta_deg: float = 70.0, seed: int = 0) -> dict:
    """How far ``model`` is from its isotropic version, the one a file that stores a single incident azimuth
    holds (an isotropic RGL ``.bsdf``: Dupuy & Jakob 2018, §6; MERL's tables): at ``pairs`` direction pairs drawn
    uniformly in solid angle with θi, θo ≤ ``max_theta_deg`` (seeded), the relative difference of the
    luminance of f(ωi, ωo) and of f at the pair turned about the normal so that ωi has azimuth 0 — which is f
    itself for every pair exactly when the model is isotropic. Returns {"median", "p99"} (fractions) and
    ``pairs``. Pairs whose value is 0 (below the horizon: none here) are left out, so no 0/0 is taken."""

    def turned(wi, wo):  # about z by −φi: ωi onto the x–z plane, ωo with it (their relative azimuth kept)
        phi = np.arctan2(wi[:, 1], wi[:, 0])
        c, s = np.cos(-phi), np.sin(-phi)

        def turn(w):
            return np.stack([c * w[:, 0] - s * w[:, 1], s * w[:, 0] + c * w[:, 1], w[:, 2]], axis=-1)

        return model.eval(turn(wi), turn(wo))

    return eval_gap(model.eval, turned, pairs, max_theta_deg, seed)


def eval_gap(f_eval, g_eval, pairs: int = 5_000, max_theta_deg: float = 70.0, seed: int = 0) -> dict:
    """How far ``g_eval`` is from ``f_eval`` (two BRDFs' eval functions): at ``pairs`` direction pairs drawn
    uniformly in solid angle with θi, θo ≤ ``max_theta_deg`` (seeded), the relative difference |g − f| / f of
    their luminances. Returns {"median", "p99"} (fractions) and ``pairs``; pairs where f is 0 are left out (no
    0/0). What an export that leaves part of a material out says of it (:func:`isotropic_gap`, the
    multiple-scattering lobe of :mod:`gonio.physics.brdf.mitsuba` and :mod:`~gonio.physics.brdf.pbrt`)."""
    rng = np.random.default_rng(seed)
    cmax = math.cos(math.radians(max_theta_deg))

    def directions():
        z = rng.uniform(cmax, 1.0, pairs)  # uniform in solid angle on the cap: z uniform (Archimedes)
        phi = rng.uniform(0.0, 2.0 * math.pi, pairs)
        s = np.sqrt(1.0 - z * z)
        return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)

    wi = directions()
    wo = directions()
    f = np.asarray(f_eval(wi, wo), dtype=np.float64) @ _LUMA
    g = np.asarray(g_eval(wi, wo), dtype=np.float64) @ _LUMA
    ok = f > 0
    rel = np.abs(g[ok] - f[ok]) / f[ok]
    if not rel.size:
        return {"median": 0.0, "p99": 0.0, "pairs": 0}
    return {"median": float(np.median(rel)), "p99": float(np.quantile(rel, 0.99)), "pairs": int(rel.size)}


def single_scattering_gap(model) -> dict:
    """How far a material with the Kulla–Conty lobe is from it without (what an export to a renderer whose rough
    BSDFs scatter once leaves out): :func:`eval_gap` of the model and the model without the lobe."""
    from dataclasses import replace

    return eval_gap(model.eval, replace(model, multiple_scattering=False).eval)
