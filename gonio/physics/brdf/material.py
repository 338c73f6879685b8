"""Material files: a TOML description of an analytic BRDF, validated.

A material file holds one table, ``[material]``::

    [material]
    name = "gold"                  # optional
    model = "microfacet"           # or "lambert"
    ndf = "ggx"                    # or "beckmann"           (default "ggx")
    alpha = 0.2                    # or alpha_x = .., alpha_y = ..
    fresnel = "conductor"          # "conductor" | "dielectric" | "schlick"
    eta = [0.18, 0.42, 1.37]       # per channel R, G, B (a single number: all three)
    k = [3.42, 2.35, 1.77]         # conductor only
    diffuse = [0.0, 0.0, 0.0]      # Lambertian albedo per channel (default 0)
    masking = "height-correlated"  # or "separable"          (default)
    multiple_scattering = false    # Kulla–Conty compensation (default false)
    second_alpha = 0.05            # optional second specular lobe (same ndf, Fresnel, masking),
    second_weight = 0.3            #   mixed in as (1 − w) f_s(alpha) + w f_s(second_alpha)
    tangent_deg = 0.0              # alpha_x's axis turned from the sample's x, degrees (default 0)

For ``fresnel = "schlick"`` give either ``f0`` (normal-incidence reflectance
per channel) or ``eta`` (and, for a metal, ``k``), from which F0 is computed.
A ``lambert`` material takes only ``diffuse`` (and ``name``, ``description``).

Every value is checked; any problem raises :class:`gonio.base.errors.InputError`
naming the file, the field and what is expected. Configuration values are
parsed by :mod:`tomllib` and never evaluated.
"""

from __future__ import annotations

import math

from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.base.tomlfile import read_toml
from gonio.physics.brdf.fresnel import schlick_f0
from gonio.physics.brdf.microfacet import ALPHA_MIN, distribution
from gonio.physics.brdf.models import Fresnel, Lambert, Microfacet

__all__ = ["anisotropic_lobe", "load_material", "read_material_file", "bundled_materials", "resolve_material",
           "ALPHA_MAX"]

#: Widest microfacet width accepted; beyond it the surface is no longer a
#: height field a microfacet model describes (slopes of 10 mean facets at 84°).
ALPHA_MAX = 10.0

_COMMON = {"name", "description", "model"}
_KEYS = {
    "microfacet": _COMMON
    | {"ndf", "alpha", "alpha_x", "alpha_y", "fresnel", "eta", "k", "f0", "diffuse", "masking", "multiple_scattering",
       "second_alpha", "second_weight", "tangent_deg"},
    "lambert": _COMMON | {"diffuse"},
}
_FRESNEL_KINDS = ["conductor", "dielectric", "schlick"]


def anisotropic_lobe(model):
    """The first microfacet distribution of a loaded material whose widths differ (αx ≠ αy: the material depends
    on the half vector's azimuth φh), or None for an isotropic material (either lobe of a two-lobe model)."""
    lobes = [getattr(model, "distribution", None), getattr(model, "second", None)]
    return next((d for d in lobes if d is not None and not d.isotropic), None)


def bundled_materials() -> dict[str, Path]:
    """The example materials shipped with gonio, by name."""
    root = resources.files("gonio") / "data" / "materials"
    return {p.name[:-5]: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def resolve_material(spec: str | Path) -> Path:
    """A material file's path: ``spec`` itself when it is a file, else a bundled name."""
    p = Path(spec)
    if p.is_file():
        return p
    bundled = bundled_materials()
    if str(spec) in bundled:
        return bundled[str(spec)]
    raise InputError(
        str(spec),
        "no such material file, and no bundled material of that name; "
        f"bundled materials: {', '.join(sorted(bundled))}",
    )


class _Reader:
    """Typed access to the [material] table, raising InputError on any problem."""

    def __init__(self, table: Mapping, source: str):
        self.t = table
        self.source = source

    def fail(self, key: str, msg: str):
        raise InputError(self.source, msg, field=f"[material].{key}")

    def string(self, key: str, choices=None, default=None) -> str | None:
        if key not in self.t:
            return default
        v = self.t[key]
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            self.fail(key, f"unknown value {v!r}; expected one of: {', '.join(choices)}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"expected true or false, got {v!r}")
        return v

    def number(self, key: str, lo: float, hi: float) -> float:
        v = self.t[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(key, f"expected a number in [{lo:g}, {hi:g}], got {v!r}")
        if not (np.isfinite(v) and lo <= v <= hi):
            self.fail(key, f"expected a number in [{lo:g}, {hi:g}], got {v!r}")
        return float(v)

    def rgb(self, key: str, lo: float, hi: float, default=None, lo_open: bool = False) -> np.ndarray:
        if key not in self.t:
            if default is None:
                self.fail(key, "missing; give a number or a list of three numbers (R, G, B)")
            return np.asarray(default, dtype=np.float64)
        v = self.t[key]
        vals = v if isinstance(v, list) else [v]
        bound = f"({lo:g}, {hi:g}]" if lo_open else f"[{lo:g}, {hi:g}]"
        want = f"a number in {bound} or a list of three such numbers (R, G, B)"
        if len(vals) not in (1, 3) or any(isinstance(x, bool) or not isinstance(x, int | float) for x in vals):
            self.fail(key, f"expected {want}, got {v!r}")
        a = np.broadcast_to(np.asarray(vals, dtype=np.float64), (3,)).copy()
        ok = np.isfinite(a) & (a <= hi) & ((a > lo) if lo_open else (a >= lo))
        if not np.all(ok):
            self.fail(key, f"expected {want}, got {v!r}")
        return a


def read_material_file(path: str | Path) -> dict:
    """The parsed TOML document of a material file (not yet validated)."""
    return read_toml(path, "material")


def load_material(source: str | Path | Mapping, name: str | None = None):
    """A material from a TOML file or from a mapping of the same structure.

    Parameters
    ----------
    source : path to a ``.toml`` file, the name of a bundled material
        (:func:`bundled_materials`, e.g. ``"gold-ggx"``: what the command line
        accepts), or a mapping ``{"material": {...}}``
    name : what error messages call a mapping's source (default "<mapping>")

    Returns
    -------
    A :class:`~gonio.physics.brdf.models.Microfacet` or :class:`~gonio.physics.brdf.models.Lambert`
    whose ``eval(wi, wo)`` gives BRDF values in 1/sr, shape (..., 3).

    Raises
    ------
    InputError
        For a missing or unreadable file, malformed TOML, an unknown key or
        model, or a value of the wrong type or out of range.

    Examples
    --------
    >>> load_material("gold-ggx").eval([0, 0, 1.0], [0, 0, 1.0]).shape
    (3,)
    >>> m = load_material({"material": {"model": "lambert", "diffuse": 0.5}})
    >>> round(float(m.eval([0, 0, 1.0], [0, 0, 1.0])[0]) * np.pi, 12)
    0.5
    """
    if isinstance(source, Mapping):
        doc, name = source, name or "<mapping>"
    else:
        p = Path(source)
        if not p.exists() and p.suffix != ".toml" and len(p.parts) == 1:
            p = resolve_material(source)  # a name: a bundled material, or the list of them
        doc, name = read_material_file(p), str(source)
    extra = set(doc) - {"material"}
    if extra:
        raise InputError(name, f"unknown table(s) {sorted(extra)}; a material file holds only [material]")
    table = doc.get("material")
    if not isinstance(table, Mapping):
        raise InputError(name, "missing the [material] table", field="[material]")
    r = _Reader(table, name)
    model = r.string("model", choices=sorted(_KEYS))
    if model is None:
        r.fail("model", f"missing; expected one of: {', '.join(sorted(_KEYS))}")
    unknown = sorted(set(table) - _KEYS[model])
    if unknown:
        r.fail(unknown[0], f"unknown key for model {model!r}; allowed keys: {', '.join(sorted(_KEYS[model]))}")
    r.string("name")
    r.string("description")

    if model == "lambert":
        return Lambert(r.rgb("diffuse", 0.0, 1.0))

    ndf = r.string("ndf", choices=["beckmann", "ggx"], default="ggx")
    has_iso = "alpha" in table
    has_aniso = "alpha_x" in table or "alpha_y" in table
    if has_iso and has_aniso:
        r.fail("alpha", "give either alpha or both alpha_x and alpha_y, not both")
    if has_iso:
        ax = ay = r.number("alpha", ALPHA_MIN, ALPHA_MAX)
    elif "alpha_x" in table and "alpha_y" in table:
        ax = r.number("alpha_x", ALPHA_MIN, ALPHA_MAX)
        ay = r.number("alpha_y", ALPHA_MIN, ALPHA_MAX)
    else:
        missing = "alpha_y" if "alpha_x" in table else "alpha_x" if "alpha_y" in table else "alpha"
        r.fail(missing, f"missing; give alpha (isotropic) or alpha_x and alpha_y, each in [{ALPHA_MIN:g}, {ALPHA_MAX:g}]")

    kind = r.string("fresnel", choices=_FRESNEL_KINDS)
    if kind is None:
        r.fail("fresnel", f"missing; expected one of: {', '.join(_FRESNEL_KINDS)}")
    if kind == "conductor":
        if "f0" in table:
            r.fail("f0", "only for fresnel = \"schlick\"; a conductor takes eta and k")
        fres = Fresnel("conductor", eta=r.rgb("eta", 0.0, 1e3, lo_open=True), k=r.rgb("k", 0.0, 1e4))
    elif kind == "dielectric":
        for key in ("k", "f0"):
            if key in table:
                r.fail(key, "not used by fresnel = \"dielectric\"; a dielectric takes only eta")
        fres = Fresnel("dielectric", eta=r.rgb("eta", 0.0, 1e3, lo_open=True))
    else:
        if "f0" in table:
            for key in ("eta", "k"):
                if key in table:
                    r.fail(key, "give either f0 or eta (and k) for fresnel = \"schlick\", not both")
            f0 = r.rgb("f0", 0.0, 1.0)
        elif "eta" in table:
            f0 = schlick_f0(r.rgb("eta", 0.0, 1e3, lo_open=True), r.rgb("k", 0.0, 1e4, default=[0.0] * 3))
        else:
            r.fail("f0", "missing; fresnel = \"schlick\" needs f0, or eta (and k for a metal)")
        fres = Fresnel("schlick", f0=f0)

    masking = r.string("masking", choices=["height-correlated", "separable"], default="height-correlated")
    ms = r.boolean("multiple_scattering", False)
    second, weight = None, 0.0
    if ("second_alpha" in table) != ("second_weight" in table):
        r.fail("second_weight" if "second_alpha" in table else "second_alpha",
               "a second lobe needs both second_alpha and second_weight")
    if "second_alpha" in table:
        if ms:
            r.fail("second_alpha", "multiple_scattering is for one lobe; give no second lobe with it")
        second = distribution(ndf, *(2 * (r.number("second_alpha", ALPHA_MIN, ALPHA_MAX),)))
        weight = r.number("second_weight", 0.0, 1.0)
    return Microfacet(
        distribution(ndf, ax, ay),
        fres,
        diffuse=r.rgb("diffuse", 0.0, 1.0, default=[0.0] * 3),
        correlated=masking == "height-correlated",
        multiple_scattering=ms,
        second=second,
        second_weight=weight,
        # the anisotropy's axis turned from the sample's x (degrees, counter-clockwise about the normal)
        tangent=math.radians(r.number("tangent_deg", -180.0, 180.0)) if "tangent_deg" in table else 0.0,
    )
