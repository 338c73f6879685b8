"""Helpers for the test suite: seeded direction samples and quadratures
written independently of gonio's own (so that a test of an integral does not
reuse the integrator it checks), and a counter of the rig files a command parses."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest


@contextlib.contextmanager
def rig_file_reads():
    """The rig files parsed inside the block, by the name load_rig gives them
    (it reads each through its module's read_toml)."""
    from gonio.rigs import rigfile

    seen = []
    real = rigfile.read_toml

    def counting(path, kind, name=None):
        if kind == "rig":
            seen.append(str(path) if name is None else name)
        return real(path, kind, name=name)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rigfile, "read_toml", counting)
        yield seen


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def hemisphere(n, seed=0, upper=True):
    """n directions spread over the upper hemisphere (or the whole sphere)."""
    rng = np.random.default_rng(seed)
    w = unit(rng.normal(size=(n, 3)))
    if upper:
        w[:, 2] = np.abs(w[:, 2])
    return w


def sph(theta, phi=0.0):
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)), -1)


def gl(n, a, b):
    """Gauss–Legendre nodes and weights on [a, b]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (b - a) * x + 0.5 * (b + a), 0.5 * (b - a) * w


def directional_albedo(brdf_eval, wi, n_theta=600, n_phi=256):
    """∫ f(wi, wo) cos θo dwo for one wi, integrating over the half vector h
    (wo = reflect(wi, h), dwo = 4 (wi·h) dh). θh = (π/2) v² puts nodes near
    the specular peak, as MERL's θh bins do; φh is split at 0 and π."""
    wi = np.asarray(wi, dtype=np.float64)
    v, wv = gl(n_theta, 0.0, 1.0)
    th = 0.5 * np.pi * v * v
    wth = wv * np.pi * v  # dθh = π v dv
    ph, wph = gl(n_phi, 0.0, 2.0 * np.pi)
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    W = np.outer(wth, wph) * np.sin(TH)
    h = sph(TH, PH)
    d = np.sum(h * wi, axis=-1)
    wo = 2.0 * d[..., None] * h - wi
    f = brdf_eval(np.broadcast_to(wi, wo.shape), wo)
    jac = np.where((d > 0) & (wo[..., 2] > 0), 4.0 * d * wo[..., 2], 0.0)
    return np.tensordot(W * jac, f, axes=([0, 1], [0, 1])) if f.ndim == 3 else np.sum(W * jac * f)
