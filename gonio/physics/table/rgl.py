"""Isotropic BRDFs in the RGL material database's ``.bsdf`` tensor format (issue 19; decision 0034).

The format is Dupuy and Jakob's parameterisation ("An adaptive parameterization for efficient material
acquisition and rendering", ACM TOG 37(6), 2018), which Mitsuba 3's ``measured`` plugin
(``src/bsdfs/measured.cpp``) and pbrt-v4's ``measured`` material read; the facts used are in
shared/reference/rgl-bsdf.md and decision 0034. In outline:

* Unit-square coordinates: u = √(2θ/π) for an elevation, v = (φ + π)/(2π) for an azimuth; a microfacet's
  azimuth is taken relative to φi (isotropic). Every 2-D grid is stored [v, u] (rows φ, columns θ).
* ``ndf`` D(ωm) and ``sigma`` σ(ωi) = ∫ ⟨ωi, ωm⟩⁺ D dωm on that square, raw values (only D/σ is used).
* ``vndf``: per incident θi node, the visible-normal density ⟨ωi, ωm⟩⁺ D / σ as a density over the square,
  times dω/du dv = 2π² u sin θm. The reader turns it into a continuous 2-D warp (Mitsuba's ``Marginal2D``:
  bilinear density, marginal in v, conditional in u).
* ``spectra``: per θi node and wavelength, the reflectance on the warped grid: at sample node (x, y), ωm =
  warp(x, y) and ωo = reflect(ωi, ωm), the value f cos θo · 4σ(ωi)/D(ωm) (``jacobian`` = 1: the reader
  multiplies by D/(4σ) again). D and σ are the stored grids' interpolants, so the reader gets f cos θo back
  exactly at every node. ``luminance``: the same grid's Y, used only to importance-sample.

What is written here by our own code, not Mitsuba's: the tensor container (its layout: a 12-byte magic, the
version, per field its name, dtype code, offset and shape), and the forward warp :func:`warp`, which mirrors
the reader's sampling routine (``Marginal2D::sample_continuous``) so that the nodes land where the reader
will look. The tests load the files in Mitsuba and compare its ``eval`` with the source.

RGB to spectra: a partition of unity of three flat bands with 20 nm linear ramps on six wavelength nodes —
B on 360–480 nm, G on 500–570, R on 590–830 — which Mitsuba's linear interpolation in λ reproduces exactly.
A spectral render of it is a few per cent off the RGB colour (the bands are not the sRGB primaries' spectra);
an RGB variant of Mitsuba reads the ``rgb`` field instead, written alongside when asked (``rgb=True``).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from gonio.base.files import atomic_write

__all__ = ["brdf_ndf", "build_bsdf", "read_tensor_file", "retro_ndf", "sigma_of", "vndf_density", "warp", "write_bsdf",
           "WAVELENGTHS", "LUMA"]

#: the tensor file's magic and the version written (1.0, as the database's files)
MAGIC = b"tensor_file\0"
#: dtype codes of the container (Mitsuba's Struct::Type: UInt8 1, Float32 10, …)
_CODES = {np.dtype(np.uint8): 1, np.dtype(np.int8): 2, np.dtype(np.uint16): 3, np.dtype(np.int16): 4,
          np.dtype(np.uint32): 5, np.dtype(np.int32): 6, np.dtype(np.uint64): 7, np.dtype(np.int64): 8,
          np.dtype(np.float16): 9, np.dtype(np.float32): 10, np.dtype(np.float64): 11}
_TYPES = {v: k for k, v in _CODES.items()}

#: wavelength nodes (nm) of the RGB upsampling and the channel (R 0, G 1, B 2) each node carries
WAVELENGTHS = np.array([360.0, 480.0, 500.0, 570.0, 590.0, 830.0], dtype=np.float32)
_BAND = np.array([2, 2, 1, 1, 0, 0])
#: Rec. 709 luminance weights (the ``luminance`` field)
LUMA = np.array([0.2126, 0.7152, 0.0722])
#: dr::Epsilon<float>: the reader clips its samples to [ε, 1 − ε]
_EPS32 = 2.0**-24


def _u2theta(u):
    return u * u * (0.5 * math.pi)


def _theta2u(t):
    return np.sqrt(np.asarray(t) * (2.0 / math.pi))


def _sph(theta, phi):
    theta, phi = np.broadcast_arrays(theta, phi)
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=-1)


# ---------------------------------------------------------------------------------------- container
def write_tensor_file(path, fields: dict) -> int:
    """Write ``fields`` (name → array) as a tensor file, little-endian, C order, each array 8-byte aligned,
    atomically. Returns the size in bytes."""
    arrs = {k: np.ascontiguousarray(v, dtype=np.asarray(v).dtype.newbyteorder("<")) for k, v in fields.items()}
    head = len(MAGIC) + 2 + 4 + sum(2 + len(k.encode()) + 2 + 1 + 8 + 8 * a.ndim for k, a in arrs.items())
    pos, offsets = head, {}
    for k, a in arrs.items():
        pos = (pos + 7) // 8 * 8
        offsets[k] = pos
        pos += a.nbytes
    out = bytearray(MAGIC + struct.pack("<BBI", 1, 0, len(arrs)))
    for k, a in arrs.items():
        name = k.encode()
        out += struct.pack("<H", len(name)) + name
        out += struct.pack("<HBQ", a.ndim, _CODES[a.dtype.newbyteorder("=")], offsets[k])
        out += struct.pack("<" + "Q" * a.ndim, *a.shape)
    for k, a in arrs.items():
        out += b"\0" * (offsets[k] - len(out))
        out += a.tobytes(order="C")
    atomic_write(Path(path), bytes(out))
    return len(out)


def read_tensor_file(path) -> dict:
    """The fields of a tensor file (name → array). ValueError naming what is wrong for a file that is not
    one (a bad magic, a version other than 1.x, an unknown dtype, a field past the end)."""
    data = Path(path).read_bytes()
    if len(data) < 18 or data[:12] != MAGIC:
        raise ValueError("not a tensor file (.bsdf): it does not start with 'tensor_file'")
    major, minor, n = struct.unpack_from("<BBI", data, 12)
    if major != 1:
        raise ValueError(f"tensor file version {major}.{minor}; this reader knows 1.x")
    pos, out = 18, {}
    try:
        for _ in range(n):
            (ln,) = struct.unpack_from("<H", data, pos)
            name = data[pos + 2: pos + 2 + ln].decode()
            pos += 2 + ln
            ndim, code, off = struct.unpack_from("<HBQ", data, pos)
            pos += 11
            shape = struct.unpack_from("<" + "Q" * ndim, data, pos)
            pos += 8 * ndim
            if code not in _TYPES:
                raise ValueError(f"field {name!r} has an unknown dtype code {code}")
            dt = _TYPES[code].newbyteorder("<")
            size = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            if off + size > len(data):
                raise ValueError(f"field {name!r} runs past the end of the file (truncated?)")
            out[name] = np.frombuffer(data, dtype=dt, count=int(np.prod(shape, dtype=np.int64)),
                                      offset=off).reshape(shape)
    except struct.error as e:
        raise ValueError(f"the tensor file's header is truncated ({e})") from None
    return out


# ---------------------------------------------------------------------------------------- the NDF
def sigma_of(D_nodes, u_nodes, theta_i, n_theta: int = 512, n_phi: int = 256) -> np.ndarray:
    """σ(θi) = ∫ ⟨ωi, ωm⟩⁺ D(ωm) dωm for an isotropic D given at ``u_nodes`` (linear in u between them, as the
    reader interpolates), by the midpoint rule over (u, v) with dω = 2π² u sin θm du dv."""
    u = (np.arange(n_theta) + 0.5) / n_theta
    th = _u2theta(u)
    Du = np.interp(u, u_nodes, D_nodes)
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2.0 * math.pi - math.pi
    w = Du * 2.0 * math.pi**2 * u * np.sin(th) / (n_theta * n_phi)  # (n_theta,)
    out = np.empty(np.size(theta_i))
    cp = np.cos(phi)
    for q, t in enumerate(np.atleast_1d(theta_i)):
        dotp = np.maximum(math.cos(t) * np.cos(th)[:, None] + math.sin(t) * np.sin(th)[:, None] * cp[None, :], 0.0)
        out[q] = float(np.sum(w[:, None] * dotp))
    return out


def retro_ndf(f_retro, u_nodes, iterations: int = 8) -> np.ndarray:
    """The isotropic NDF at ``u_nodes`` from the retro-reflection f(ω, ω) (luminance) at those elevations
    (Dupuy and Jakob 2018, §4: f(ω, ω) = F D(ω) G(ω, ω) / (4 cos² θ) with G ≈ G1 = cos θ / σ(ω), so D ∝
    f(ω, ω) cos θ σ[D](ω), σ linear in D: the fixed point by power iteration), normalised ∫ D cos θm dωm = 1.
    A diffuse part stays in it as a floor, which keeps f cos θo / pdf smooth where the diffuse part dominates
    (taking it off, or mixing in a uniform NDF, measured worse on the plastic: decision 0034). Only where the
    reader's nodes fall depends on D: every stored value is divided by the same D, so any positive NDF gives a
    file that evaluates to its source at its nodes. Floored at 1e-6 of its peak (the warp needs a density
    that is nowhere zero); a black table gets the uniform NDF."""
    th = _u2theta(np.asarray(u_nodes, dtype=np.float64))
    f = np.maximum(np.asarray(f_retro, dtype=np.float64), 0.0)
    if not np.any(f > 0):
        uni = np.full(th.shape, 1.0 / math.pi)
        return uni / _projected(uni, u_nodes)
    D = f * np.cos(th)
    D = D / _projected(D, u_nodes)
    for _ in range(iterations):
        D = f * np.cos(th) * sigma_of(D, u_nodes, th)
        D = D / _projected(D, u_nodes)
    D = np.maximum(D, 1e-6 * D.max())
    return D / _projected(D, u_nodes)


def brdf_ndf(f_eval, n_nodes: int = 64) -> np.ndarray:
    """:func:`retro_ndf` of the BRDF ``f_eval`` (its luminance's retro-reflection) at ``n_nodes`` elevations
    evenly in u."""
    u_nodes = np.linspace(0.0, 1.0, n_nodes)
    retro = _sph(_u2theta(u_nodes), 0.0)
    return retro_ndf(np.asarray(f_eval(retro, retro)) @ LUMA, u_nodes)


def _projected(D, u_nodes) -> float:
    """∫ D cos θm dωm (σ at normal incidence)."""
    return float(sigma_of(D, u_nodes, [0.0])[0])


# ---------------------------------------------------------------------------------------- the warp
def _segment(s, inv_width, v0, v1):
    """Invert a linear density v0 → v1 over a segment (Marginal2D::sample_segment)."""
    non_const = np.abs(v0 - v1) > 1e-4 * (v0 + v1)
    divisor = np.where(non_const, v0 - v1, v0 + v1)
    s = s * 2.0 * inv_width
    s = np.where(non_const, v0 - np.sqrt(np.maximum(v0 * v0 + s * (v1 - v0), 0.0)), s)
    return np.where(divisor != 0.0, s / np.where(divisor != 0.0, divisor, 1.0), s)


def warp(density, xs, ys):
    """Mitsuba's continuous 2-D warp of a bilinear ``density`` (H rows v, W columns u) at sample points
    (xs, ys): the row from the marginal CDF, then the column from the conditional one, each segment inverted
    as a linear density. Returns (u, v) on the unit square."""
    d = np.asarray(density, dtype=np.float64)
    h, w = d.shape
    cond = np.cumsum(0.5 / (w - 1) * (d[:, :-1] + d[:, 1:]), axis=1)  # (h, w − 1)
    marg = np.cumsum(0.5 / (h - 1) * (cond[:-1, -1] + cond[1:, -1]))  # (h − 1,)
    norm = 1.0 / marg[-1]
    cond, marg, d = cond * norm, marg * norm, d * norm
    x = np.clip(np.asarray(xs, dtype=np.float64), _EPS32, 1.0 - _EPS32)
    y = np.clip(np.asarray(ys, dtype=np.float64), _EPS32, 1.0 - _EPS32)
    row = np.minimum(np.searchsorted(marg, y, side="left"), h - 2)
    y = y - np.where(row > 0, marg[np.maximum(row - 1, 0)], 0.0)
    r0, r1 = cond[row, -1], cond[row + 1, -1]
    y = _segment(y, h - 1, r0, r1)
    x = x * (r0 + (r1 - r0) * y)
    fetch = cond[row] + (cond[row + 1] - cond[row]) * y[:, None]  # (n, w − 1)
    col = np.minimum(np.sum(fetch < x[:, None], axis=1), w - 2)
    x = x - np.where(col > 0, fetch[np.arange(col.size), np.maximum(col - 1, 0)], 0.0)
    v00, v10 = d[row, col], d[row, col + 1]
    v01, v11 = d[row + 1, col], d[row + 1, col + 1]
    c0 = v00 + (v01 - v00) * y
    c1 = v10 + (v11 - v10) * y
    x = _segment(x, w - 1, c0, c1)
    return (col + x) / (w - 1), (row + y) / (h - 1)


def vndf_density(D_nodes, u_nodes, theta_i: float, sigma_i: float, n: int):
    """The visible-normal density of an isotropic D (at ``u_nodes``, linear in u between them) for incidence
    θi (azimuth 0) on an n × n node grid of the unit square [v rows, u columns], as a density over the square:
    ⟨ωi, ωm⟩⁺ D(ωm) / σ(ωi) · 2π² u sin θm. Returns (density, ωm per node)."""
    g = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(g, g)
    th_m = _u2theta(U)
    m = _sph(th_m, 2.0 * math.pi * V - math.pi)
    wi = np.array([math.sin(theta_i), 0.0, math.cos(theta_i)])
    D = np.interp(U, u_nodes, np.asarray(D_nodes, dtype=np.float64))
    return np.maximum(m @ wi, 0.0) * D / sigma_i * (2.0 * math.pi**2 * U * np.sin(th_m)), m


def warped_pairs(D_nodes, theta_i, n: int, n_density: int = 64):
    """Direction pairs (ωi, ωo) of Dupuy and Jakob's sampling for an isotropic NDF: per incident elevation in
    ``theta_i`` (azimuth 0), an n × n grid of cell centres on the unit square warped by that incidence's VNDF
    (on an ``n_density``² node grid) to normals ωm, ωo = reflect(ωi, ωm); pairs with ωo at or below the
    horizon are left out. Returns (wi, wo), each (k, 3)."""
    D = np.asarray(D_nodes, dtype=np.float64)
    u_nodes = np.linspace(0.0, 1.0, D.size)
    sig = sigma_of(D, u_nodes, theta_i)
    c = (np.arange(n) + 0.5) / n
    X, Y = (a.reshape(-1) for a in np.meshgrid(c, c))
    wis, wos = [], []
    for ti, si in zip(np.atleast_1d(theta_i), sig):
        dens, _ = vndf_density(D, u_nodes, float(ti), float(si), n_density)
        um, vm = warp(dens, X, Y)
        m = _sph(_u2theta(um), 2.0 * math.pi * vm - math.pi)
        wi = np.array([math.sin(ti), 0.0, math.cos(ti)])
        wo = 2.0 * (m @ wi)[:, None] * m - wi
        up = wo[:, 2] > 1e-6
        wis.append(np.broadcast_to(wi, (int(up.sum()), 3)))
        wos.append(wo[up])
    return np.concatenate(wis), np.concatenate(wos)


# ---------------------------------------------------------------------------------------- the file
def build_bsdf(f_eval, description: str, n_theta_i: int = 16, n: int = 32, n_ndf: int = 64,
               rgb: bool = False) -> dict:
    """The fields of an isotropic ``.bsdf`` for the BRDF ``f_eval(wi, wo) → (…, 3)`` (RGB, 1/sr, local frame):
    θi nodes evenly in θ up to 90° − 0.1° (at 90° f cos θo over the density is 0/0), φi one node (isotropic),
    an ``n`` × ``n`` warped grid per θi, the NDF on ``n_ndf`` elevations from the retro-reflection. ``rgb``:
    the ``rgb`` field in place of ``spectra`` and ``wavelengths`` (Mitsuba's RGB variants read it; its
    spectral ones read only spectral files)."""
    u_nodes = np.linspace(0.0, 1.0, n_ndf)
    th_nodes = _u2theta(u_nodes)
    D32 = brdf_ndf(f_eval, n_ndf).astype(np.float32)
    sig = sigma_of(D32.astype(np.float64), u_nodes, th_nodes)
    sig32 = sig.astype(np.float32)
    theta_i = np.linspace(0.0, 0.5 * math.pi - math.radians(0.1), n_theta_i).astype(np.float32)
    g = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(g, g)  # rows v, columns u
    vndf = np.zeros((1, n_theta_i, n, n))
    values = np.zeros((1, n_theta_i, 3, n, n))
    xs, ys = U.reshape(-1), V.reshape(-1)  # the sample nodes (x the u column, y the v row)
    for t, ti in enumerate(theta_i.astype(np.float64)):
        wi = np.array([math.sin(ti), 0.0, math.cos(ti)])
        sig_i = float(np.interp(_theta2u(ti), u_nodes, sig32.astype(np.float64)))
        dens, _ = vndf_density(D32.astype(np.float64), u_nodes, float(ti), sig_i, n)
        vndf[0, t] = dens
        if not np.any(dens > 0):
            # the warp (and Mitsuba's Marginal2D reading the file) normalises by the density's integral over
            # the nodes: with every node where the visible normals have no density (a 2 × 2 grid's corners, or
            # a lobe narrower than a cell), that is 0/0 and the file would hold NaN
            from gonio.base.errors import InputError

            raise InputError("--grid", f"the {n} × {n} grid at θi = {math.degrees(ti):.1f}° has no node where the "
                             "BRDF's visible normals have any density (a lobe narrower than a cell): use a finer grid")
        um, vm = warp(dens.astype(np.float32), xs, ys)
        mm = _sph(_u2theta(um), 2.0 * math.pi * vm - math.pi)
        wo = 2.0 * (mm @ wi)[:, None] * mm - wi
        cos_o = wo[:, 2]
        up = cos_o > 0
        d_m = np.interp(um, u_nodes, D32.astype(np.float64))
        f = np.zeros((xs.size, 3))
        if up.any():
            f[up] = np.asarray(f_eval(np.broadcast_to(wi, (int(up.sum()), 3)), wo[up]), dtype=np.float64)
        val = f * (np.where(up, cos_o, 0.0) * 4.0 * sig_i / np.maximum(d_m, 1e-300))[:, None]
        values[0, t] = val.T.reshape(3, n, n)
    return bsdf_fields(description, theta_i, np.zeros(1, dtype=np.float32), np.tile(D32, (2, 1)),
                       np.tile(sig32, (2, 1)), vndf, values, rgb)


def bsdf_fields(description: str, theta_i, phi_i, ndf, sigma, vndf, values, rgb: bool) -> dict:
    """A ``.bsdf``'s fields from its grids and its values (φi, θi, channel, rows, columns): the luminance of the
    values (floored: the reader normalises each slice, which must never be all 0), ``jacobian`` 1, and ``rgb`` or
    the spectral upsampling's ``wavelengths`` and ``spectra``."""
    lum = np.einsum("c,ptcij->ptij", LUMA, values)
    peak = lum.max(axis=(2, 3), keepdims=True)
    lum = np.maximum(lum, 1e-6 * np.where(peak > 0, peak, 1.0))
    fields = {
        "description": np.frombuffer(description.encode(), dtype=np.uint8),
        "jacobian": np.array([1], dtype=np.uint8),
        "theta_i": theta_i,
        "phi_i": phi_i,
        "ndf": ndf,
        "sigma": sigma,
        "vndf": vndf.astype(np.float32),
        "luminance": lum.astype(np.float32),
    }
    if rgb:
        fields["rgb"] = values.astype(np.float32)
    else:
        fields["wavelengths"] = WAVELENGTHS
        fields["spectra"] = values[:, :, _BAND].astype(np.float32)
    return fields


def write_bsdf(path, f_eval, description: str, **kw) -> int:
    """:func:`build_bsdf` written to ``path`` (atomically). Returns the file's size."""
    return write_tensor_file(path, build_bsdf(f_eval, description, **kw))


# ---------------------------------------------------------------------------------------- reading
#: wavelength bands (nm) whose mean spectrum a spectral file's R, G and B are read as: the flat parts of the
#: upsampling's bands (so a file written here reads back its RGB exactly; for the database's measured spectra
#: an approximation of the CIE colour, which the tests do not claim)
BANDS = ((600.0, 700.0), (500.0, 570.0), (400.0, 480.0))


def _interval(nodes, x):
    """(index i, weight of i + 1) of x between nodes[i] and nodes[i + 1] (Mitsuba's find_interval and its
    clipped weight; one node: (0, 0))."""
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.size == 1:
        return np.zeros(np.shape(x), dtype=np.intp), np.zeros(np.shape(x))
    i = np.clip(np.searchsorted(nodes, x, side="left") - 1, 0, nodes.size - 2)
    w = np.clip((x - nodes[i]) / (nodes[i + 1] - nodes[i]), 0.0, 1.0)
    return i, w


def _bilinear(grid, s):
    """Bilinear interpolation of ``grid`` (..., H, W) at unit-square points s = (x, y) (n, 2), per leading
    index given as an (n,) slice selector (the caller blends slices)."""
    h, w = grid.shape[-2:]
    x = np.clip(s[:, 0], 0.0, 1.0) * (w - 1)
    y = np.clip(s[:, 1], 0.0, 1.0) * (h - 1)
    ix = np.minimum(x.astype(np.intp), w - 2)
    iy = np.minimum(y.astype(np.intp), h - 2)
    fx, fy = x - ix, y - iy
    return ix, iy, fx, fy


def _check_fields(fields: dict) -> None:
    """What measured.cpp checks of a file (its "Invalid file structure"), and what the evaluation divides by:
    ValueError naming the first field that is wrong."""
    need = ("theta_i", "phi_i", "ndf", "sigma", "vndf", "jacobian")
    missing = [k for k in need if k not in fields]
    if missing or not ("rgb" in fields or ("spectra" in fields and "wavelengths" in fields)):
        raise ValueError(f"not a measured-BSDF file: missing {', '.join(missing) or 'spectra (with wavelengths) or rgb'}")
    vals = "rgb" if "rgb" in fields else "spectra"
    want = {"theta_i": (1, np.float32), "phi_i": (1, np.float32), "ndf": (2, np.float32), "sigma": (2, np.float32),
            "vndf": (4, np.float32), "jacobian": (1, np.uint8), vals: (5, np.float32)}
    if vals == "spectra":
        want["wavelengths"] = (1, np.float32)
    for k, (nd, dt) in want.items():
        a = fields[k]
        if a.ndim != nd or a.dtype.newbyteorder("=") != np.dtype(dt) or a.size == 0:
            raise ValueError(f"field {k!r} is {a.dtype} of shape {a.shape}; the format has a non-empty {nd}-D "
                             f"{np.dtype(dt)} array")
    if fields["phi_i"].shape[0] > 2:
        raise ValueError("an anisotropic .bsdf (more than two φi entries): gonio reads isotropic ones")
    t = np.asarray(fields["theta_i"], dtype=np.float64)
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError("field 'theta_i' is not increasing and finite")
    p, nt, h, w = fields["vndf"].shape
    v = fields[vals]
    if (p, nt) != (fields["phi_i"].shape[0], t.size) or v.shape[:2] != (p, nt) or v.shape[3:] != (h, w):
        raise ValueError(f"fields vndf {fields['vndf'].shape} and {vals} {v.shape} do not share (φi, θi, H, W) with "
                         f"phi_i and theta_i")
    if vals == "rgb" and v.shape[2] != 3 or vals == "spectra" and v.shape[2] != fields["wavelengths"].size:
        raise ValueError(f"field {vals!r} has {v.shape[2]} channels for {fields.get('wavelengths', np.zeros(3)).size}")
    if min(h, w, *fields["ndf"].shape, *fields["sigma"].shape) < 2:
        raise ValueError("a grid (vndf, ndf or sigma) is under 2 wide: the reader interpolates between nodes")
    for k in ("ndf", "sigma", "vndf", vals):
        if not np.all(np.isfinite(fields[k])):
            raise ValueError(f"field {k!r} holds a non-finite value")
    if not (np.all(fields["sigma"] > 0) and np.all(fields["ndf"] >= 0) and np.all(fields["vndf"] >= 0)):
        raise ValueError("fields sigma (> 0), ndf and vndf (≥ 0) are out of range: the value is divided by σ")


class BsdfFile:
    """An isotropic ``.bsdf`` file evaluated as Mitsuba's ``measured`` plugin evaluates it (the module
    docstring; measured.cpp's eval): f(ωi, ωo) per RGB channel, 1/sr. ``eval`` takes (…, 3) local directions,
    as gonio's materials do. Directions beyond 89° are unreliable (the file holds f cos θo, and f is that over
    a vanishing cosine: divided by at least cos 89°); :func:`read_bsdf` leaves those bins out."""

    def __init__(self, fields: dict, source: str = ".bsdf"):
        _check_fields(fields)
        self.theta_i = np.asarray(fields["theta_i"], dtype=np.float64)
        vndf = np.asarray(fields["vndf"][0], dtype=np.float64)  # isotropic: φi slice 0 (two entries are equal)
        _, h, w = vndf.shape
        cond = np.cumsum(0.5 / (w - 1) * (vndf[..., :-1] + vndf[..., 1:]), axis=-1)
        marg = np.cumsum(0.5 / (h - 1) * (cond[:, :-1, -1] + cond[:, 1:, -1]), axis=-1)
        if not np.all(marg[:, -1] > 0):
            raise ValueError("its vndf has an incident elevation whose density is zero everywhere (the reader "
                             "normalises each one)")
        norm = 1.0 / marg[:, -1]
        self.vdata = vndf * norm[:, None, None]
        self.cond = cond * norm[:, None, None]
        self.marg = marg * norm[:, None]
        self.ndf = np.asarray(fields["ndf"], dtype=np.float64)
        self.sigma = np.asarray(fields["sigma"], dtype=np.float64)
        self.jacobian = bool(fields["jacobian"][0])
        if "rgb" in fields:
            self.values = np.asarray(fields["rgb"][0], dtype=np.float64)  # (θi, 3, H, W)
        else:
            # each band's mean, 11 points, linear in λ between the file's nodes: a fixed combination of the
            # wavelength planes (the value is linear in them), formed once
            spectra = np.asarray(fields["spectra"][0], dtype=np.float64)  # (θi, λ, H, W)
            lam = np.asarray(fields["wavelengths"], dtype=np.float64)
            coef = np.zeros((3, lam.size))
            for c, (lo, hi) in enumerate(BANDS):
                i, wgt = _interval(lam, np.linspace(lo, hi, 11))
                np.add.at(coef[c], i, (1.0 - wgt) / 11.0)
                np.add.at(coef[c], np.minimum(i + 1, lam.size - 1), wgt / 11.0)
            self.values = np.einsum("cl,tlhw->tchw", coef, spectra)
        self.source = source

    def _blend(self, arr, k, w, *index):
        """arr[k, *index] (1 − w) + arr[k + 1, *index] w (the θi slices' blend; a single slice: itself)."""
        k1 = np.minimum(k + 1, arr.shape[0] - 1)
        return arr[(k, *index)] * (1.0 - w) + arr[(k1, *index)] * w

    def eval(self, wi, wo) -> np.ndarray:
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        wi, wo = np.broadcast_arrays(wi, wo)
        lead = wi.shape[:-1]
        wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
        out = np.zeros((wi.shape[0], 3))
        up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        if up.any():
            out[up] = self._eval_up(wi[up], wo[up])
        return out.reshape(lead + (3,))

    def _eval_up(self, wi, wo):
        m = wi + wo
        m = m / np.linalg.norm(m, axis=-1, keepdims=True)
        th_i = 2.0 * np.arcsin(np.minimum(0.5 * np.linalg.norm(wi - [0.0, 0.0, 1.0], axis=-1), 1.0))
        th_m = 2.0 * np.arcsin(np.minimum(0.5 * np.linalg.norm(m - [0.0, 0.0, 1.0], axis=-1), 1.0))
        phi_i = np.arctan2(wi[:, 1], wi[:, 0])
        phi_m = np.arctan2(m[:, 1], m[:, 0])
        u_wi = np.stack([_theta2u(th_i), (phi_i + math.pi) / (2.0 * math.pi)], axis=-1)
        v = (phi_m - phi_i + math.pi) / (2.0 * math.pi)
        u_m = np.stack([_theta2u(th_m), v - np.floor(v)], axis=-1)
        k, w = _interval(self.theta_i, th_i)
        sample = self._invert(u_m, k, w)
        ix, iy, fx, fy = _bilinear(self.values, sample)
        vals = np.zeros((wi.shape[0], 3))
        for c in range(3):
            g = self.values[:, c]
            v00 = self._blend(g, k, w, iy, ix)
            v10 = self._blend(g, k, w, iy, ix + 1)
            v01 = self._blend(g, k, w, iy + 1, ix)
            v11 = self._blend(g, k, w, iy + 1, ix + 1)
            vals[:, c] = (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy
        if self.jacobian:
            vals *= (self._grid(self.ndf, u_m) / (4.0 * self._grid(self.sigma, u_wi)))[:, None]
        # the file holds f cos θo (Mitsuba's eval); f is that over cos θo, which is not brought to 0 at the horizon:
        # below cos 89° (READ_COS_MIN) the division only magnifies the interpolation's error, so it stops there
        return vals / np.maximum(wo[:, 2:3], READ_COS_MIN)

    @staticmethod
    def _grid(g, s):
        ix, iy, fx, fy = _bilinear(g, s)
        return ((g[iy, ix] * (1 - fx) + g[iy, ix + 1] * fx) * (1 - fy)
                + (g[iy + 1, ix] * (1 - fx) + g[iy + 1, ix + 1] * fx) * fy)

    def _invert(self, u, k, w):
        """Marginal2D::invert_continuous of the θi-blended VNDF at points u (n, 2): the sample coordinates."""
        h, wd = self.vdata.shape[-2:]
        s = np.clip(u, 0.0, 1.0) * [wd - 1, h - 1]
        px = np.minimum(s[:, 0].astype(np.intp), wd - 2)
        py = np.minimum(s[:, 1].astype(np.intp), h - 2)
        x, y = s[:, 0] - px, s[:, 1] - py
        d, cond, marg = self.vdata, self.cond, self.marg
        v00 = self._blend(d, k, w, py, px)
        v10 = self._blend(d, k, w, py, px + 1)
        v01 = self._blend(d, k, w, py + 1, px)
        v11 = self._blend(d, k, w, py + 1, px + 1)
        c0 = v00 + (v01 - v00) * y
        c1 = v10 + (v11 - v10) * y
        x = x * (c0 + (c1 - c0) * 0.5 * x) / (wd - 1)  # invert_segment
        prev = np.maximum(px - 1, 0)
        f0 = self._blend(cond, k, w, py, prev)
        f1 = self._blend(cond, k, w, py + 1, prev)
        x = x + np.where(px > 0, f0 + (f1 - f0) * y, 0.0)
        r0 = self._blend(cond, k, w, py, np.full_like(py, wd - 2))
        r1 = self._blend(cond, k, w, py + 1, np.full_like(py, wd - 2))
        x = x / (r0 + (r1 - r0) * y)
        y = y * (r0 + (r1 - r0) * 0.5 * y) / (h - 1)
        y = y + np.where(py > 0, self._blend(marg, k, w, np.maximum(py - 1, 0)), 0.0)
        return np.stack([x, y], axis=-1)


#: the file holds f cos θo; dividing by a cos θo below cos 89° amplifies its interpolation error at the horizon
#: (to 1e6 1/sr on gold): bins whose centre pair is that low are left unmeasured
READ_COS_MIN = math.cos(math.radians(89.0))


def read_bsdf(path, shape=None):
    """A ``.bsdf`` file as a table of ``shape`` (MERL's by default): each bin the file's value at the bin's
    centre, as ``gonio table analytic`` fills one, where both directions are above 89° (READ_COS_MIN).
    ValueError for a file that is not an isotropic measured-BSDF tensor file."""
    from gonio.physics.geometry import from_half_diff
    from gonio.physics.table.core import MERL_SHAPE, BRDFTable, bin_angles

    fields = read_tensor_file(path)
    f = BsdfFile(fields, str(path))
    desc = bytes(fields.get("description", np.zeros(0, np.uint8))).decode(errors="replace")
    shape = MERL_SHAPE if shape is None else tuple(shape)
    table = BRDFTable(shape, {"source": f"rgl-bsdf:{Path(path).name}", "description": desc[:500],
                              "bsdf": {k: list(v.shape) for k, v in fields.items()}})
    th, td, pd = bin_angles(shape)
    i, j, k = (a.reshape(-1) for a in np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), np.arange(shape[2]),
                                                  indexing="ij"))
    wi, wo = (np.asarray(a) for a in from_half_diff(th[i], td[j], pd[k]))
    keep = (wi[:, 2] > READ_COS_MIN) & (wo[:, 2] > READ_COS_MIN)
    idx = (i[keep], j[keep], k[keep])
    for lo in range(0, int(keep.sum()), 1 << 18):  # in chunks: a few arrays of the chunk's size at a time
        sl = slice(lo, lo + (1 << 18))
        table.add(tuple(a[sl] for a in idx), f.eval(wi[keep][sl], wo[keep][sl]))
    return table
