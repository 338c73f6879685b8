"""A gonio material as pbrt-v4 scene-file material directives (issue 19; decision 0034).

The output is ``MakeNamedMaterial`` lines: a scene uses the material with ``NamedMaterial "NAME"``. The parameter
names are pbrt-v4's (``src/pbrt/materials.cpp``: ``ConductorMaterial::Create`` takes ``eta`` and ``k`` as
unbounded spectra, ``uroughness``/``vroughness``, ``remaproughness``). Roughness is given as α directly, with
``remaproughness`` false (pbrt's default remaps a perceptual roughness to α). RGB values are written as
``"rgb …"``, which pbrt-v4 upsamples to spectra. What maps:

* a GGX conductor → ``conductor``: pbrt-v4's one microfacet distribution is Trowbridge–Reitz (GGX), its masking
  height-correlated, G = 1/(1 + Λ(ωo) + Λ(ωi)), so gonio's default matches; a separable material is noted.
* two lobes → ``mix`` of the two, ``amount`` = w. pbrt-v4 picks ``materials[1]`` with probability ``amount``
  (``MixMaterial::ChooseMaterial``), so the expectation is (1 − w) f₁ + w f₂.
* a dielectric (with or without diffuse) → ``coateddiffuse`` (``eta`` η, ``reflectance`` the albedo, no
  absorption in the coat): its diffuse part is the base under a stochastic layered coat (pbrt-v4's
  ``CoatedDiffuseBxDF``), not ρ/π added; noted.
* Schlick → ``conductor`` with η from F0 and k = 0 (as for Mitsuba, :func:`gonio.physics.brdf.mitsuba.schlick_eta`).
* Lambert → ``diffuse``: exact.

Refused (:class:`gonio.physics.brdf.mitsuba.NoEquivalent`): Beckmann (pbrt-v4 has no Beckmann distribution),
a conductor or Schlick material with diffuse (no sum of materials: ``mix`` weights add to 1), a dielectric with
a different η per channel. No pbrt binary is at hand to load these in a test (decision 0034): the directives
are checked against pbrt-v4's parameter names and the mixture's convention, read from its source.
"""

from __future__ import annotations

import numpy as np

from gonio.physics.brdf.microfacet import GGX
from gonio.physics.brdf.mitsuba import NoEquivalent, masking_gap, ms_note, schlick_eta, tangent_note
from gonio.physics.brdf.material import anisotropic_lobe
from gonio.physics.brdf.models import Lambert, Microfacet

__all__ = ["pbrt_material"]


def _nums(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(np.asarray(v, dtype=np.float64)))


def _rgb(name: str, v) -> str:
    return f'"rgb {name}" [ {_nums(np.broadcast_to(np.asarray(v, dtype=np.float64), (3,)))} ]'


def _rough(dist) -> list[str]:
    return [f'"float uroughness" [ {_nums(dist.alpha_x)} ]', f'"float vroughness" [ {_nums(dist.alpha_y)} ]',
            '"bool remaproughness" false']


def _lobe(model: Microfacet, dist) -> list[str]:
    fr = model.fresnel
    if fr.kind == "conductor":
        return ['"string type" "conductor"', *_rough(dist), _rgb("eta", fr.eta), _rgb("k", fr.k)]
    if fr.kind == "schlick":
        return ['"string type" "conductor"', *_rough(dist), _rgb("eta", schlick_eta(fr.f0)), _rgb("k", np.zeros(3))]
    eta = np.asarray(fr.eta, dtype=np.float64)
    if not np.all(eta == eta[0]):
        raise NoEquivalent(f"a dielectric with η {eta.tolist()} per channel: give the material one η for pbrt's "
                           "coateddiffuse")
    return ['"string type" "coateddiffuse"', *_rough(dist), f'"float eta" [ {_nums(eta[0])} ]',
            _rgb("reflectance", model.diffuse), '"rgb albedo" [ 0 0 0 ]']


def _directive(name: str, params: list[str]) -> str:
    return f'MakeNamedMaterial "{name}"\n' + "".join(f"    {p}\n" for p in params)


def pbrt_material(model, name: str, comments=()) -> tuple[str, list[str]]:
    """(pbrt-v4 ``MakeNamedMaterial`` directives defining ``name``, the notes on what does not match exactly).
    Raises NoEquivalent for a material pbrt-v4 has no counterpart of (module docstring)."""
    notes: list[str] = []
    name = name.replace('"', "'").replace("\n", " ")  # a pbrt string has no escapes: no quote, no line break
    if isinstance(model, Lambert):
        body = _directive(name, ['"string type" "diffuse"', _rgb("reflectance", model.albedo)])
    elif isinstance(model, Microfacet):
        if not isinstance(model.distribution, GGX):
            raise NoEquivalent(f"a {type(model.distribution).__name__} material: pbrt-v4's microfacet materials use "
                               "Trowbridge-Reitz (GGX) only; fit a ggx family, or export it --format rgl-bsdf")
        fr = model.fresnel
        if fr.kind != "dielectric" and np.any(model.diffuse > 0):
            raise NoEquivalent(f"a {fr.kind} material with a diffuse term: pbrt-v4 has no sum of materials (mix "
                               "weights add to 1); export the specular part alone, or --format rgl-bsdf")
        if model.second is None:
            body = _directive(name, _lobe(model, model.distribution))
        else:
            a, b = f"{name}-lobe-1", f"{name}-lobe-2"
            body = (_directive(a, _lobe(model, model.distribution)) + _directive(b, _lobe(model, model.second))
                    + _directive(name, ['"string type" "mix"', f'"string materials" [ "{a}" "{b}" ]',
                                        f'"float amount" [ {_nums(model.second_weight)} ]']))
            notes.append("two lobes: pbrt's mix picks one lobe per shading point (amount = the second's weight), "
                         "equal to the mixture in expectation")
        if not model.correlated:
            notes.append(f"masking: pbrt-v4's is height-correlated; this material's is separable, "
                         f"{100 * masking_gap(model):.2g} % lower at θi = θo = 80° in the specular plane")
        if fr.kind == "schlick":
            notes.append(f"Fresnel: Schlick's F0 as the exact Fresnel of η {np.round(schlick_eta(fr.f0), 4).tolist()} "
                         "(k = 0), equal at normal incidence")
        if fr.kind == "dielectric":
            notes.append("coateddiffuse: a stochastic layered coat over the diffuse base (its internal reflections "
                         "included), not ρ/π added to the specular as here")
        if anisotropic_lobe(model) is not None:
            notes.append(tangent_note(model, "uroughness", "vroughness", "pbrt"))
        if model.multiple_scattering:
            notes.append(ms_note("pbrt's conductor scatters once", model))
    else:
        raise NoEquivalent(f"a {type(model).__name__} material: pbrt export takes microfacet and lambert ones")
    head = "".join(f"# {line}\n" for line in [*comments, *(f"note: {n}" for n in notes)])
    return head + body, notes

