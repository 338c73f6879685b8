"""Analytic BRDFs: Fresnel terms, microfacet distributions, masking, models, materials.

>>> from gonio.physics.brdf import load_material
>>> gold = load_material({"material": {"model": "microfacet", "ndf": "ggx", "alpha": 0.2,
...     "fresnel": "conductor", "eta": [0.18, 0.42, 1.37], "k": [3.42, 2.35, 1.77]}})
>>> gold.eval([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).shape
(3,)
"""

from gonio.physics.brdf.fresnel import (
    fresnel_conductor,
    fresnel_dielectric,
    fresnel_schlick,
    hemispherical_average,
    schlick_f0,
)
from gonio.physics.brdf.material import anisotropic_lobe, bundled_materials, load_material, resolve_material
from gonio.physics.brdf.microfacet import ALPHA_MIN, GGX, Beckmann, MicrofacetDistribution, distribution
from gonio.physics.brdf.models import Fresnel, Lambert, Microfacet
from gonio.physics.brdf.multiscatter import AlbedoTable, KullaConty, single_scatter_albedo

__all__ = [
    "ALPHA_MIN",
    "AlbedoTable",
    "Beckmann",
    "Fresnel",
    "GGX",
    "KullaConty",
    "Lambert",
    "Microfacet",
    "MicrofacetDistribution",
    "anisotropic_lobe",
    "bundled_materials",
    "distribution",
    "fresnel_conductor",
    "fresnel_dielectric",
    "fresnel_schlick",
    "hemispherical_average",
    "load_material",
    "resolve_material",
    "schlick_f0",
    "single_scatter_albedo",
]
