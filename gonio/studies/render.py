"""A sphere rendered with a material or a measured table, by Mitsuba 3 where it is installed (``gonio
render``; issue 19, decision 0034), by gonio's own one-bounce preview otherwise.

The scene: a unit sphere seen orthographically along −z, under a point light from the upper left (the
preview's :data:`gonio.studies.fitplots.SPHERE_LIGHT`, unit irradiance) and a uniform environment of radiance
``ENV_RADIANCE``; Mitsuba's ``direct`` integrator (one bounce). The preview is
:func:`gonio.studies.fitplots.render_sphere`'s: the same light, under gonio fit's sky. A material renders with its
Mitsuba plugins (:mod:`gonio.physics.brdf.mitsuba`: their notes are printed), or sampled into a ``.bsdf``
(``sampled``) so that Mitsuba's ``measured`` plugin shows gonio's model exactly; a table renders through a
``.bsdf`` written from it (:mod:`gonio.physics.table.rgl`), a ``.bsdf`` file as it is.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.studies.fitplots import SPHERE_LIGHT, tonemap

__all__ = ["ENV_RADIANCE", "render_mitsuba", "write_png"]

#: the environment's radiance (uniform): a fifth of the point light's irradiance
ENV_RADIANCE = 0.2
#: the point light's distance (world units; the sphere's radius is 1): far enough to be a direction
LIGHT_DISTANCE = 100.0


def write_png(img: np.ndarray, path, scale: float | None = None) -> float:
    """``img`` (radiance) tone-mapped to ``path``; ``scale`` None: the 99th percentile of the lit pixels maps to
    Reinhard's 0.8. Returns the scale (so that images side by side share one)."""
    import matplotlib.pyplot as plt

    if scale is None:
        lit = img[img.max(axis=-1) > 0]
        p = float(np.percentile(lit.max(axis=-1), 99)) if lit.size else 1.0
        scale = 4.0 / p if p > 0 else 1.0
    plt.imsave(str(path), tonemap(img, scale))
    return scale


def _variant(mi, spectral: bool) -> None:
    want = "scalar_spectral" if spectral else "scalar_rgb"
    if mi.variant() != want:
        mi.set_variant(want)


def render_mitsuba(bsdf: dict, size: int = 256, spp: int = 64, spectral: bool = False, seed: int = 0) -> np.ndarray:
    """The sphere (module docstring) with the Mitsuba plugin dictionary ``bsdf``: linear RGB radiance, (size,
    size, 3). ``spectral``: a spectral variant (a spectral ``.bsdf`` needs one)."""
    import mitsuba as mi

    _variant(mi, spectral)
    ell = np.asarray(SPHERE_LIGHT, dtype=np.float64)
    ell = ell / np.linalg.norm(ell)
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {"type": "orthographic",
                   "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": int(size), "height": int(size), "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)}},
        "sphere": {"type": "sphere", "radius": 1.0, "bsdf": bsdf},
        "light": {"type": "point", "position": (ell * LIGHT_DISTANCE).tolist(),
                  "intensity": {"type": "rgb" if not spectral else "spectrum",
                                "value": [LIGHT_DISTANCE**2] * 3 if not spectral else LIGHT_DISTANCE**2}},
        "env": {"type": "constant", "radiance": {"type": "rgb" if not spectral else "spectrum",
                                                  "value": [ENV_RADIANCE] * 3 if not spectral else ENV_RADIANCE}},
    })
    img = np.array(mi.render(scene), dtype=np.float64)
    return img[..., :3]


def measured_plugin(f_eval, description: str, grid=(16, 32)) -> tuple[dict, tempfile.TemporaryDirectory]:
    """A ``measured`` plugin dictionary for the BRDF ``f_eval`` through a temporary RGB ``.bsdf`` (kept while
    the returned directory object lives)."""
    from gonio.physics.table.rgl import write_bsdf

    tmp = tempfile.TemporaryDirectory(prefix="gonio-render-")
    path = Path(tmp.name) / "m.bsdf"
    write_bsdf(path, f_eval, description, n_theta_i=grid[0], n=grid[1], rgb=True)
    return {"type": "measured", "filename": str(path)}, tmp


def bsdf_file_plugin(path) -> tuple[dict, bool]:
    """(the ``measured`` plugin of a ``.bsdf`` file as it is, whether it is spectral)."""
    from gonio.physics.table.rgl import read_tensor_file

    try:
        fields = read_tensor_file(path)
    except ValueError as e:
        raise InputError(str(path), str(e)) from None
    return {"type": "measured", "filename": str(Path(path).resolve())}, "wavelengths" in fields

