"""Anisotropic BRDFs in the RGL ``.bsdf`` format (issue 31): the isotropic writer's parameterisation
(:mod:`gonio.physics.table.rgl`, Dupuy and Jakob 2018) with the incident azimuth φi sampled and every azimuth absolute.

What Mitsuba 3's ``measured`` plugin expects of an anisotropic file (``src/bsdfs/measured.cpp`` at b45b0a93 and
``include/mitsuba/core/distr_2d.h``, cross-checked with rgl-epfl/brdf-loader's ``powitacq_rgb.inl``):

* ``phi_i`` has at least three entries (two or fewer mean isotropic), ascending, from −π to +π for a full turn
  (the reader's half- and quarter-turn reductions are not written: powitacq rejects them). The slices at ±π are
  the same direction; the reader interpolates linearly in φi and θi without wrapping, so both are written.
* The microfacet azimuth φm is absolute (not taken relative to φi as for isotropic data): ``ndf`` is a grid over
  (φm rows, θm columns) covering the whole circle, and ``sigma`` one over the absolute incident (φi, θi).
* ``vndf`` [Nφi, Nθi, H, W], ``luminance`` [Nφi, Nθi, N, N] and ``spectra`` [Nφi, Nθi, Nλ, N, N] (or ``rgb``
  [Nφi, Nθi, 3, N, N]), φi slowest; ``jacobian`` 1 (powitacq always multiplies by D/(4σ)).

As in the isotropic writer, the NDF and σ steer where the nodes fall and nothing else: every stored value is
f cos θo · 4σ/D with σ and D the stored grids' bilinear interpolants where the reader takes them, so the reader
gets f cos θo back exactly at every node. D here is the retro-reflection's f(ω, ω) cos θ on the (u, v) grid
(the isotropic writer's first step, without its power iteration: a sampling density, not a fitted NDF), floored
at 1e-6 of its peak; σ(ωi) = ∫ ⟨ωi, ωm⟩⁺ D dωm by the midpoint rule over the square.
"""

from __future__ import annotations

import math

import numpy as np

from gonio.physics.table.rgl import LUMA, _sph, _theta2u, _u2theta, bsdf_fields, warp

__all__ = ["build_bsdf_aniso"]

#: the NDF's and σ's grid: rows in φ (both ends, ±π), columns in u = √(2θ/π)
NDF_GRID = (65, 64)
#: σ's quadrature points over the square (u, v)
SIGMA_POINTS = (128, 128)


def _bilerp(grid, u, v):
    """Bilinear interpolation of ``grid`` [rows v, columns u] at (u, v) on the unit square, clamped: the reader's
    parameter-free Marginal2D ``eval`` (distr_2d.h)."""
    g = np.asarray(grid, dtype=np.float64)
    h, w = g.shape
    x = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) * (w - 1)
    y = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0) * (h - 1)
    i = np.minimum(np.floor(x).astype(np.intp), w - 2)
    j = np.minimum(np.floor(y).astype(np.intp), h - 2)
    fx, fy = x - i, y - j
    return ((g[j, i] * (1 - fx) + g[j, i + 1] * fx) * (1 - fy) + (g[j + 1, i] * (1 - fx) + g[j + 1, i + 1] * fx) * fy)


def _ndf(f_eval) -> np.ndarray:
    """The sampling NDF on :data:`NDF_GRID` from the retro-reflection (module docstring), float32."""
    h, w = NDF_GRID
    U, V = np.meshgrid(np.linspace(0.0, 1.0, w), np.linspace(0.0, 1.0, h))
    th = _u2theta(U)
    d = _sph(th, 2.0 * math.pi * V - math.pi)
    retro = np.asarray(f_eval(d.reshape(-1, 3), d.reshape(-1, 3)), dtype=np.float64) @ LUMA
    D = np.maximum(retro.reshape(h, w), 0.0) * np.cos(th)
    peak = D.max()
    if not peak > 0:  # a black source: the uniform NDF
        return np.full((h, w), 1.0 / math.pi, dtype=np.float32)
    return np.maximum(D, 1e-6 * peak).astype(np.float32)


def _sigma(D32) -> np.ndarray:
    """σ(ωi) = ∫ ⟨ωi, ωm⟩⁺ D(ωm) dωm at every node of D's grid (ωi absolute), float32: the midpoint rule over the
    square, dω = 2π² u sin θm du dv, D bilinear (the reader's)."""
    h, w = D32.shape
    nu, nv = SIGMA_POINTS
    uq, vq = np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv)
    th = _u2theta(uq)
    m = _sph(th, 2.0 * math.pi * vq - math.pi).reshape(-1, 3)
    wq = (_bilerp(D32, uq, vq) * 2.0 * math.pi**2 * uq * np.sin(th)).reshape(-1) / (nu * nv)
    U, V = np.meshgrid(np.linspace(0.0, 1.0, w), np.linspace(0.0, 1.0, h))
    wi = _sph(_u2theta(U), 2.0 * math.pi * V - math.pi).reshape(-1, 3)
    out = np.empty(wi.shape[0])
    for a in range(0, wi.shape[0], 256):  # (256 × 16,384) at a time
        out[a:a + 256] = np.maximum(wi[a:a + 256] @ m.T, 0.0) @ wq
    return out.reshape(h, w).astype(np.float32)


def build_bsdf_aniso(f_eval, description: str, n_theta_i: int = 16, n_phi_i: int = 25, n: int = 32,
                     rgb: bool = False) -> dict:
    """The fields of an anisotropic ``.bsdf`` for the BRDF ``f_eval(wi, wo) → (…, 3)`` (RGB, 1/sr, the sample's
    frame): θi nodes as the isotropic writer's (evenly to 90° − 0.1°), ``n_phi_i`` φi nodes evenly over [−π, π]
    (both ends), an ``n`` × ``n`` warped grid per (φi, θi). ``rgb``: the ``rgb`` field in place of ``spectra``."""
    if n_phi_i < 3:
        raise ValueError(f"an anisotropic file has at least 3 φi nodes (2 or fewer read as isotropic), got {n_phi_i}")
    D32 = _ndf(f_eval)
    sig32 = _sigma(D32)
    theta_i = np.linspace(0.0, 0.5 * math.pi - math.radians(0.1), n_theta_i).astype(np.float32)
    phi_i = np.linspace(-math.pi, math.pi, n_phi_i).astype(np.float32)
    g = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(g, g)  # rows v (φm), columns u (θm)
    th_m = _u2theta(U)
    m_nodes = _sph(th_m, 2.0 * math.pi * V - math.pi)
    D_nodes = _bilerp(D32, U, V)
    xs, ys = U.reshape(-1), V.reshape(-1)
    vndf = np.zeros((n_phi_i, n_theta_i, n, n))
    values = np.zeros((n_phi_i, n_theta_i, 3, n, n))
    for a, pi_ in enumerate(phi_i.astype(np.float64)):
        for t, ti in enumerate(theta_i.astype(np.float64)):
            wi = _sph(np.float64(ti), np.float64(pi_)).reshape(3)
            sig_i = float(_bilerp(sig32, _theta2u(ti), (pi_ + math.pi) / (2.0 * math.pi)))
            dens = np.maximum(m_nodes @ wi, 0.0) * D_nodes / sig_i * (2.0 * math.pi**2 * U * np.sin(th_m))
            if not np.any(dens > 0):  # as the isotropic writer: a grid with no visible normal would hold NaN
                from gonio.base.errors import InputError

                raise InputError("--grid", f"the {n} × {n} grid at θi = {math.degrees(ti):.1f}° has no node where the "
                                 "BRDF's visible normals have any density: use a finer grid")
            vndf[a, t] = dens
            um, vm = warp(dens.astype(np.float32), xs, ys)
            mm = _sph(_u2theta(um), 2.0 * math.pi * vm - math.pi)
            wo = 2.0 * (mm @ wi)[:, None] * mm - wi
            up = wo[:, 2] > 0
            d_m = _bilerp(D32, um, vm - np.floor(vm))  # the reader wraps φm's coordinate into [0, 1)
            f = np.zeros((xs.size, 3))
            if up.any():
                f[up] = np.asarray(f_eval(np.broadcast_to(wi, (int(up.sum()), 3)), wo[up]), dtype=np.float64)
            val = f * (np.where(up, wo[:, 2], 0.0) * 4.0 * sig_i / np.maximum(d_m, 1e-300))[:, None]
            values[a, t] = val.T.reshape(3, n, n)
    return bsdf_fields(description, theta_i, phi_i, D32, sig32, vndf, values, rgb)
