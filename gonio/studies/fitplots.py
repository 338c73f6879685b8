"""Pictures of a fit (``gonio fit --out DIR``; issue 18): measured against fitted along the standard slices,
the residuals over (θh, θd), and spheres rendered with gonio's own BRDF evaluation (one bounce, no renderer):
the measured table beside the fitted model, and beside the truth where the scene is known."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gonio.physics.table import BRDFTable, bin_angles
from gonio.studies.compare import material_table
from gonio.studies.demo import slice_curves, slices_figure

__all__ = ["render_sphere", "residual_map", "write_fit_plots", "SPHERE_LIGHT", "tonemap"]

#: the point light's direction (world: the camera looks down −z), upper left, towards the viewer
SPHERE_LIGHT = np.array([-0.5, 0.6, 0.62])


def _frames(n: np.ndarray):
    """An orthonormal tangent frame (t, b) at each normal (isotropic BRDFs: any tangent will do)."""
    up = np.where(np.abs(n[..., 2:3]) < 0.999, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    t = np.cross(up, n)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    return t, np.cross(n, t)


def _env_dirs(count: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """A simple environment: directions of a Fibonacci lattice over the upper hemisphere (world, +z towards the
    viewer's sky), each with radiance 0.2 + 0.8 · max(0, d_y) (a sky brighter overhead) times its solid angle."""
    k = np.arange(count) + 0.5
    z = 1.0 - k / count  # uniform in cos over the hemisphere facing the camera
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    weight = (0.2 + 0.8 * np.maximum(d[:, 1], 0.0)) * (2.0 * math.pi / count)
    return d, weight


def render_sphere(evaluate, size: int = 160, light=SPHERE_LIGHT, environment: bool = False) -> np.ndarray:
    """Radiance of a sphere seen orthographically along −z, shape (size, size, 3), one bounce: under a point
    light of unit irradiance from ``light``, or (``environment``) under :func:`_env_dirs`' sky. ``evaluate``:
    (wi, wo) local unit vectors (..., 3) → BRDF (..., 3). Pixels off the sphere are 0."""
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    r2 = x * x + y * y
    on = r2 < 1.0
    n = np.stack([x[on], y[on], np.sqrt(1.0 - r2[on])], axis=-1)
    t, b = _frames(n)

    def local(d):
        return np.stack([(d * t).sum(-1), (d * b).sum(-1), (d * n).sum(-1)], axis=-1)

    wo = local(np.broadcast_to(np.array([0.0, 0.0, 1.0]), n.shape))
    img = np.zeros((size, size, 3))
    if environment:
        dirs, weight = _env_dirs()
        acc = np.zeros((n.shape[0], 3))
        for d, w in zip(dirs, weight):
            wi = local(np.broadcast_to(d, n.shape))
            cos = np.clip(wi[:, 2], 0.0, None)
            acc += evaluate(wi, wo) * (w * cos)[:, None]
        img[on] = acc
    else:
        ell = np.asarray(light, dtype=np.float64)
        ell = ell / np.linalg.norm(ell)
        wi = local(np.broadcast_to(ell, n.shape))
        img[on] = evaluate(wi, wo) * np.clip(wi[:, 2], 0.0, None)[:, None]
    return img


def _table_eval(table: BRDFTable):
    def ev(wi, wo):
        v, _ = table.lookup(wi, wo, "nearest")
        return v  # 0 where the table measured nothing: the holes show black

    return ev


def tonemap(img: np.ndarray, scale: float) -> np.ndarray:
    """Reinhard on the scaled radiance (negative radiance, a noisy table's, as 0), then the sRGB gamma (2.2)."""
    v = np.maximum(img, 0.0) * scale
    return np.clip(v / (1.0 + v), 0.0, 1.0) ** (1.0 / 2.2)


def residual_map(table: BRDFTable, fitted: np.ndarray) -> np.ndarray:
    """The log residual ln(1 + f_fit cos θi) − ln(1 + f cos θi)'s mean over φd and the channels, per (θh, θd)
    (NaN where nothing was measured); cos θi from the bins' centres."""
    from gonio.studies.compare import _cos_i

    cos = _cos_i(tuple(table.shape))
    m = table.measured
    r = np.log1p(np.maximum(fitted, 0.0) * cos) - np.log1p(np.maximum(table.mean, 0.0) * cos)
    num = np.where(m, r, 0.0).sum(axis=(2, 3))
    cnt = m.sum(axis=(2, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, num / np.maximum(cnt, 1), np.nan)


def _save(fig, path: Path, tight: bool = True) -> Path:
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_fit_plots(table: BRDFTable, result, out: Path, title: str, truth=None) -> list[Path]:
    """slices.png, residuals.png and spheres.png of a fit in ``out`` (made if missing); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = result.model
    fitted = material_table(model, tuple(table.shape))
    paths = []
    # measured against fitted along the θh slices at θd near 10, 30, 60 deg (the specular plane's φd = 90 deg)
    fig = slices_figure(slice_curves(table, fitted), f"{title}: measured against the fitted {result.family.label}")
    fig.suptitle(f"{title}: measured against the fitted {result.family.label}\nbins with |φd − 90°| ≤ 15° pooled per "
                 "θh bin (mean ± 2 SE); the fit pooled over the same bins", fontsize=9)
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label().startswith("truth"):
                line.set_label(line.get_label().replace("truth", "fitted"))
        if ax.get_legend() is not None:
            ax.legend(fontsize=6.5)
    paths.append(_save(fig, out / "slices.png", tight=False))
    # residuals over (θh, θd)
    th, td, _ = bin_angles(table.shape)
    res = residual_map(table, fitted)
    fig, ax = plt.subplots(figsize=(6, 4.8), dpi=110)
    lim = float(np.nanmax(np.abs(res))) if np.isfinite(res).any() else 1.0
    im = ax.pcolormesh(np.degrees(td), np.degrees(th), res, cmap="coolwarm", vmin=-lim, vmax=lim, shading="nearest")
    fig.colorbar(im, ax=ax, label="log residual, fitted − measured (mean over φd, channels)")
    ax.set_xlabel("θd (degrees)")
    ax.set_ylabel("θh (degrees)")
    ax.set_title(f"{title}: residuals of the {result.family.label} fit", fontsize=9)
    paths.append(_save(fig, out / "residuals.png"))
    # spheres: point light and environment; measured, fitted (and truth)
    columns = [("measured table", _table_eval(table)), ("fitted model", model.eval)]
    if truth is not None:
        columns.append(("truth", truth.eval))
    rows = [("point light", False), ("environment", True)]
    imgs = {(r, c): render_sphere(ev, environment=env) for r, env in rows for c, ev in columns}
    fig, axes = plt.subplots(len(rows), len(columns), figsize=(3.2 * len(columns), 6.4), dpi=110, squeeze=False)
    for a, (r, env) in enumerate(rows):
        ref = imgs[(r, "fitted model")]
        scale = 1.0 / max(float(np.percentile(ref[ref > 0], 99)) if (ref > 0).any() else 1.0, 1e-12)
        for b, (c, _) in enumerate(columns):
            axes[a, b].imshow(tonemap(imgs[(r, c)], scale))
            axes[a, b].set_axis_off()
            axes[a, b].set_title(f"{c}, {r}", fontsize=8)
    fig.suptitle(f"{title}: one bounce, gonio's own BRDF evaluation (unmeasured bins black)", fontsize=9)
    paths.append(_save(fig, out / "spheres.png"))
    return paths
