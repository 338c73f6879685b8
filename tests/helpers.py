"""Helpers for the test suite: seeded direction samples and quadratures
written independently of gonio's own (so that a test of an integral does not
reuse the integrator it checks), a counter of the rig files a command parses, and
the rigs' pinhole camera written apart from the rig model's pixel_geometry (so that
a test of the simulator or the reducer does not take its directions from them)."""

from __future__ import annotations

import contextlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

#: sim:sphere as it was before issue 16 — a 256 × 256 sensor, the sphere 200 pixels across — for the tests where
#: the resolution is not the point (a frame costs a twentieth of the bundled 1.4 MP one's); a path, as a user's
#: own rig file is named
SPHERE_256 = str(Path(__file__).resolve().parent / "data" / "rigs" / "sphere-256.toml")

#: sim:gonio4 as it was before issue 16 — a 320 × 240 sensor, the sample 180 pixels across — for the tests where the
#: resolution is not the point (the bundled rig's 5 MP camera has 65 times its pixels); a path, as SPHERE_256
GONIO4_320 = str(Path(__file__).resolve().parent / "data" / "rigs" / "gonio4-320.toml")

#: a scene file with the rigs' nominal sensor and shot and read noise: .format(seed=…, material=…)
NOISY_SCENE = """
[scene]
seed = {seed}
material = "{material}"
[sensor]
sensitivity = [3.0e5, 3.5e5, 2.5e5]
electrons_per_dn = 2.0
[effects.shot_noise]
[effects.read_noise]
sigma_e = 3.0
"""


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


def pinhole_geometry(rf, pose):
    """Per pixel (v, u): hit, wi and wo in a local frame of the surface (any tangent frame: the materials are
    isotropic), the distance to the lamp, and the pixels within a hair of the sample's outline (left out).
    The camera is the rig files' pinhole on +x looking at the origin (x_cam = K·[R|t]·X with the image's
    right = +y, down = −z); the lamp is on its arm in the x-y plane at the arm's angle."""
    m, cam = rf.model, rf.camera
    assert np.allclose(cam.position, [m.camera_distance, 0, 0]) and np.allclose(cam.forward, [-1, 0, 0])
    assert np.allclose(cam.right, [0, 1, 0]) and np.allclose(cam.down, [0, 0, -1]) and cam.k1 == cam.k2 == 0
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    d = np.stack([-np.ones_like(u), (u - cam.cx) / cam.fx, -(v - cam.cy) / cam.fy], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.array([m.camera_distance, 0.0, 0.0])
    a = math.radians(pose["light"])
    lamp = m.light_distance * np.array([math.cos(a), math.sin(a), 0.0])
    if hasattr(m, "radius"):  # a sphere of radius R at the origin
        b = d @ o
        disc = b * b - (o @ o - m.radius**2)
        hit = disc > 0
        p = o + (-b - np.sqrt(np.maximum(disc, 0)))[..., None] * d
        n = p / m.radius
        edge = np.abs(disc) < 1e-3 * m.radius**2
    else:  # a square of side s through the origin, turned by the stage
        R = m.sample_rotation(pose)
        n = np.broadcast_to(R[:, 2], d.shape)
        tt = -(o @ R[:, 2]) / (d @ R[:, 2])
        p = o + tt[..., None] * d
        x, y = p @ R[:, 0], p @ R[:, 1]
        lim = np.maximum(np.abs(x), np.abs(y))
        hit = (tt > 0) & (lim <= m.sample_size / 2)
        edge = np.abs(lim - m.sample_size / 2) < 1e-3 * m.sample_size
    t1 = np.cross(n, [0.0, 0.0, 1.0])
    t1 = np.where(np.linalg.norm(t1, axis=-1, keepdims=True) > 1e-6, t1, np.cross(n, [0.0, 1.0, 0.0]))
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    to_l = lamp - p
    r_l = np.linalg.norm(to_l, axis=-1)
    frame = lambda w: np.stack([np.sum(w * t1, -1), np.sum(w * t2, -1), np.sum(w * n, -1)], -1)
    return hit, frame(to_l / r_l[..., None]), frame(-d), r_l, edge
