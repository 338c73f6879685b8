"""A gonio material as Mitsuba 3 BSDF plugins (issue 19; decision 0034).

:func:`mitsuba_dict` gives the plugin dictionary ``mi.load_dict`` takes, :func:`mitsuba_xml` the same as a
Mitsuba 3 scene-file element. Every value is RGB (the ``scalar_rgb`` and ``llvm_ad_rgb`` variants use it as it
is; a spectral variant upsamples it). What maps, and how exactly (the tests evaluate each export in Mitsuba
against gonio's own model):

* Lambert → ``diffuse``: exact.
* a conductor → ``roughconductor`` (``ggx`` or ``beckmann``, ``alpha`` or ``alpha_u``/``alpha_v``, ``eta`` and
  ``k`` per channel): exact with separable masking. Mitsuba's microfacet models take Smith's masking separable,
  G1(ωi) G1(ωo) (its ``MicrofacetDistribution::G``); a height-correlated material is exported with a note of
  how much lower Mitsuba's value is at grazing.
* two lobes → ``blendbsdf`` of the two, weight w: exact, (1 − w) f₁ + w f₂ is what ``blendbsdf`` evaluates.
* a dielectric → ``roughplastic`` (``int_ior`` = η, ``diffuse_reflectance`` = the albedo, ``nonlinear``
  false): its specular coating is gonio's specular term exactly (masking as above); its diffuse part is the
  base seen through the coating, with the coating's transmission and internal reflections, where gonio's is
  ρ/π added — not the same, and the note says so. ``roughplastic`` rather than ``principled``: it has an exact
  dielectric Fresnel and a real index, as the fitted model does; ``principled``'s specular uses a Schlick-style
  blend and a ``specular`` amount that would have to be derived from η.
* Schlick → ``roughconductor`` with η = (1 + √F0)/(1 − √F0), k = 0: the exact Fresnel of the index whose normal
  reflectance is F0, equal at normal incidence; the note states the largest difference over angles.
* Kulla–Conty's multiple scattering has no counterpart (Mitsuba's rough BSDFs scatter once): left out, noted.

No equivalent, refused with one line (:class:`NoEquivalent`): a conductor or Schlick material with a diffuse
term (Mitsuba has no sum of BSDFs — ``blendbsdf`` mixes with weights that add to 1, and its reflectances are
at most 1), a dielectric with a different η per channel (``int_ior`` is one number), an anisotropic
dielectric (``roughplastic`` is isotropic).
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np

from gonio.physics.brdf.fresnel import fresnel_dielectric, fresnel_schlick
from gonio.physics.brdf.microfacet import GGX, Beckmann
from gonio.physics.brdf.material import anisotropic_lobe
from gonio.physics.brdf.models import Lambert, Microfacet

__all__ = ["NoEquivalent", "mitsuba_dict", "mitsuba_xml", "MITSUBA_VERSION"]

#: the scene-file version the XML declares
MITSUBA_VERSION = "3.0.0"


class NoEquivalent(ValueError):
    """The material has no Mitsuba counterpart (the message says why and what to do)."""


def _rgb(v) -> dict:
    return {"type": "rgb", "value": [float(x) for x in np.broadcast_to(np.asarray(v, dtype=np.float64), (3,))]}


def _ndf(model: Microfacet) -> str:
    d = model.distribution
    if isinstance(d, GGX):
        return "ggx"
    if isinstance(d, Beckmann):
        return "beckmann"
    raise NoEquivalent(f"a {type(d).__name__} distribution: Mitsuba's microfacet models are GGX or Beckmann")


def _alphas(dist) -> dict:
    ax, ay = float(dist.alpha_x), float(dist.alpha_y)
    return {"alpha": ax} if ax == ay else {"alpha_u": ax, "alpha_v": ay}


def masking_gap(model: Microfacet, theta_deg: float = 80.0) -> float:
    """How much lower separable masking is than height-correlated, relatively, at θi = θo = ``theta_deg`` on
    opposite sides (the specular configuration's worst case short of grazing): 1 − G1 G1 / G2."""
    t = math.radians(theta_deg)
    wi = np.array([math.sin(t), 0.0, math.cos(t)])
    wo = np.array([-math.sin(t), 0.0, math.cos(t)])
    d = model.distribution
    sep = float(d.visibility(wi, wo, False))
    cor = float(d.visibility(wi, wo, True))
    return 1.0 - sep / cor if cor > 0 else 0.0


def schlick_eta(f0) -> np.ndarray:
    """The real index whose normal-incidence reflectance is F0: ((η − 1)/(η + 1))² = F0 (Fresnel's equations at
    normal incidence). F0 at 1 has no finite index: capped at 1 − 1e-6 (η ≈ 4000)."""
    s = np.sqrt(np.clip(np.asarray(f0, dtype=np.float64), 0.0, 1.0 - 1e-6))
    return (1.0 + s) / (1.0 - s)


def schlick_gap(f0) -> float:
    """The largest relative difference, over angles, between Schlick's F and the exact Fresnel of
    :func:`schlick_eta` (per channel, the worst one), where Schlick's is above 1e-3."""
    mu = np.linspace(1e-3, 1.0, 2000)
    eta = schlick_eta(f0)
    s = fresnel_schlick(mu[:, None], np.asarray(f0, dtype=np.float64))
    e = fresnel_dielectric(mu[:, None], eta)
    ok = s > 1e-3
    return float(np.max(np.abs(e - s)[ok] / s[ok])) if ok.any() else 0.0


def _lobe(model: Microfacet, dist, notes: list) -> dict:
    fr = model.fresnel
    out = {"type": "roughconductor", "distribution": _ndf(model), **_alphas(dist)}
    if fr.kind == "conductor":
        out.update(eta=_rgb(fr.eta), k=_rgb(fr.k))
    elif fr.kind == "schlick":
        out.update(eta=_rgb(schlick_eta(fr.f0)), k=_rgb(np.zeros(3)))
    else:
        eta = np.asarray(fr.eta, dtype=np.float64)
        if not np.all(eta == eta[0]):
            raise NoEquivalent(f"a dielectric with η {eta.tolist()} per channel: Mitsuba's roughplastic takes one "
                               "index (int_ior); give the material one η")
        if dist.alpha_x != dist.alpha_y:
            raise NoEquivalent("an anisotropic dielectric: Mitsuba's roughplastic is isotropic")
        out = {"type": "roughplastic", "distribution": _ndf(model), "alpha": float(dist.alpha_x),
               "int_ior": float(eta[0]), "ext_ior": 1.0, "diffuse_reflectance": _rgb(model.diffuse),
               "nonlinear": False}
    return out


def mitsuba_dict(model) -> tuple[dict, list[str]]:
    """(the Mitsuba 3 plugin dictionary of ``model``, the notes on what does not match exactly).
    Raises :class:`NoEquivalent` for a material Mitsuba has no counterpart of (module docstring)."""
    notes: list[str] = []
    if isinstance(model, Lambert):
        return {"type": "diffuse", "reflectance": _rgb(model.albedo)}, notes
    if not isinstance(model, Microfacet):
        raise NoEquivalent(f"a {type(model).__name__} material: Mitsuba export takes microfacet and lambert ones")
    fr = model.fresnel
    if fr.kind != "dielectric" and np.any(model.diffuse > 0):
        raise NoEquivalent(f"a {fr.kind} material with a diffuse term: Mitsuba has no sum of BSDFs (blendbsdf mixes "
                           "with weights adding to 1, its reflectances at most 1); export the specular part alone "
                           "(diffuse = 0) or fit a dielectric with diffuse")
    lobes = [(model.distribution, 1.0 - model.second_weight)] if model.second is None else [
        (model.distribution, 1.0 - model.second_weight), (model.second, model.second_weight)]
    parts = [_lobe(model, d, notes) for d, _ in lobes]
    out = parts[0] if len(parts) == 1 else {"type": "blendbsdf", "weight": float(model.second_weight),
                                            "bsdf_0": parts[0], "bsdf_1": parts[1]}
    if model.correlated:
        notes.append(f"masking: Mitsuba's is separable Smith, G1(ωi) G1(ωo); this material's is height-correlated. "
                     f"Mitsuba's value is {100 * masking_gap(model):.2g} % lower at θi = θo = 80° in the specular "
                     "plane (0 at normal incidence)")
    if isinstance(model.distribution, Beckmann):
        notes.append("Beckmann masking: Mitsuba's G1 is Walter et al. 2007's rational approximation, within 0.6 % of "
                     "the exact one")
    if fr.kind == "schlick":
        notes.append(f"Fresnel: Schlick's F0 {np.round(fr.f0, 4).tolist()} as the exact Fresnel of η "
                     f"{np.round(schlick_eta(fr.f0), 4).tolist()} (k = 0), equal at normal incidence and up to "
                     f"{100 * schlick_gap(fr.f0):.0f} % apart elsewhere")
    if fr.kind == "dielectric" and np.any(model.diffuse > 0):
        notes.append("diffuse: roughplastic's is the albedo seen through the coating (its transmission in and out, "
                     "its internal reflections), not ρ/π added to the specular as here; the specular part matches")
    if anisotropic_lobe(model) is not None:
        notes.append(tangent_note(model, "alpha_u", "alpha_v", "Mitsuba"))
    if model.multiple_scattering:
        notes.append(ms_note("Mitsuba's rough BSDFs scatter once", model))
    return out, notes


def _xml_value(name: str, v, indent: str) -> list[str]:
    n = quoteattr(name)
    if isinstance(v, bool):
        return [f'{indent}<boolean name={n} value="{str(v).lower()}"/>']
    if isinstance(v, int | float):
        return [f'{indent}<float name={n} value="{float(v)!r}"/>']
    if isinstance(v, str):
        return [f"{indent}<string name={n} value={quoteattr(v)}/>"]
    if isinstance(v, dict) and v.get("type") == "rgb":
        return [f'{indent}<rgb name={n} value="{", ".join(repr(float(x)) for x in v["value"])}"/>']
    if isinstance(v, dict):
        return _xml_plugin(v, indent, name=None)
    raise TypeError(f"no XML form for {name} = {v!r}")  # pragma: no cover - mitsuba_dict makes none


def _xml_plugin(d: dict, indent: str, name=None, root_id=None) -> list[str]:
    attrs = f"type={quoteattr(d['type'])}"
    if root_id is not None:
        attrs = f'version="{MITSUBA_VERSION}" {attrs} id={quoteattr(root_id)}'
    lines = [f"{indent}<bsdf {attrs}>"]
    # blendbsdf's children in order: bsdf_0 first
    for key in sorted(k for k in d if k != "type"):
        lines += _xml_value(key, d[key], indent + "    ")
    return lines + [f"{indent}</bsdf>"]


def mitsuba_xml(model, name: str, comments=()) -> tuple[str, list[str]]:
    """(``model`` as a Mitsuba 3 XML ``<bsdf>`` element with id ``name``, loadable by ``mi.load_file``, the
    notes). ``comments``: lines put at the top as an XML comment (the notes follow them)."""
    d, notes = mitsuba_dict(model)
    head = [*comments, *(f"note: {n}" for n in notes)]
    text = ['<?xml version="1.0" encoding="utf-8"?>']
    if head:
        text.append("<!--")
        text += ["  " + line.replace("--", "- -") for line in head]
        text.append("-->")
    text += _xml_plugin(d, "", root_id=name)
    return "\n".join(text) + "\n", notes


def tangent_note(model, u: str, v: str, renderer: str) -> str:
    """The frame an anisotropic material's widths ``u`` and ``v`` are written in, for a renderer that takes them
    along the shape's dp/du, and how far a turned material's axis is from the sample's x."""
    text = (f"tangent frame: {u} is the width along the material's x axis (the tangent φh is measured from), {v} "
            f"along y; {renderer} takes {u} along the shape's dp/du, so the shape's u direction must follow the "
            "sample's tangent")
    if model.tangent:
        text += (f"; this material's x axis is turned {math.degrees(model.tangent):g}° from the sample's x (its "
                 "tangent_deg): turn the shape's u by as much")
    return text


def ms_note(renderer: str, model) -> str:
    """What leaving the Kulla–Conty lobe out costs, measured (models.single_scattering_gap)."""
    from gonio.physics.brdf.models import single_scattering_gap

    g = single_scattering_gap(model)
    return (f"multiple scattering: Kulla–Conty's lobe is left out; {renderer}: without it this material differs "
            f"from itself by a median {g['median']:.0%} (p99 {g['p99']:.0%}) over direction pairs with θi, θo ≤ 70°")
