"""Helpers for the test suite: seeded direction samples and quadratures
written independently of gonio's own (so that a test of an integral does not
reuse the integrator it checks), and a counter of the rig files a command parses."""

from __future__ import annotations

import contextlib
import sys

import numpy as np
import pytest


@contextlib.contextmanager
def rig_file_reads():
    """The rig specs resolved to a file inside the block (load_rig resolves
    each spec once; code that resolved or loaded it again from the string would
    add an entry), counted in every gonio module that holds the function."""
    import importlib
    import pkgutil

    import gonio
    from gonio.rigs import rigfile

    for m in pkgutil.walk_packages(gonio.__path__, "gonio."):
        if not m.name.endswith("__main__"):
            importlib.import_module(m.name)
    seen = []
    real = rigfile.resolve_rig

    def counting(spec):
        seen.append(str(spec))
        return real(spec)

    with pytest.MonkeyPatch.context() as mp:
        for name, module in list(sys.modules.items()):
            if (name == "gonio" or name.startswith("gonio.")) and getattr(module, "resolve_rig", None) is real:
                mp.setattr(module, "resolve_rig", counting)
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
