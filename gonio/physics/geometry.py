"""Directions in the sample's local frame and the half/difference parameterisation.

The local frame has the surface normal along +z. Directions are unit vectors
in arrays of shape (..., 3); every function broadcasts over the leading axes.
``wi`` points toward the light and ``wo`` toward the camera.

The frame helpers follow pbrt-v4 (Pharr, Jakob, Humphreys, *Physically Based
Rendering*, 4th ed., §3.8.3): ``cos_theta(w) = w.z`` and friends, each guarded
so that a vector a rounding step off unit length gives no NaN.

The half/difference transform is Rusinkiewicz's (S. Rusinkiewicz, "A New
Change of Variables for Efficient BRDF Representation", EGWR 1998):

* ``h = normalize(wi + wo)``; (θh, φh) are the spherical angles of ``h``;
* (θd, φd) are the spherical angles of ``wi`` in the frame obtained by
  rotating the local frame by -φh about z and then by -θh about y, i.e. the
  frame in which ``h`` is the pole.

Polar angles are computed as ``atan2(sqrt(x² + y²), z)`` rather than
``acos(z)``: acos loses half the digits near the pole (an error of 1e-16 in z
is an error of 1e-8 in θ at θ = 1e-8), atan2 keeps them, which is what makes
the transform round-trip to 1e-12 at θh = 0 and θd = 0.

References
----------
Rusinkiewicz 1998 (above); Matusik, Pfister, Brand, McMillan, "A Data-Driven
Reflectance Model", SIGGRAPH 2003 (the MERL tables use this parameterisation).
"""

from __future__ import annotations

import numpy as np

from gonio.physics._numerics import as_float, clamp_unit, float_dtype, tiny

__all__ = [
    "cos_theta",
    "cos2_theta",
    "sin2_theta",
    "sin_theta",
    "tan2_theta",
    "cos_phi",
    "sin_phi",
    "spherical_to_vector",
    "vector_to_spherical",
    "dot",
    "normalize",
    "half_vector",
    "reflect",
    "to_half_diff",
    "from_half_diff",
]


def _vec(w) -> np.ndarray:
    w = np.asarray(w)
    w = as_float(w, float_dtype(w))
    if w.shape[-1:] != (3,):
        raise ValueError(f"expected directions of shape (..., 3), got shape {w.shape}")
    return w


def cos_theta(w) -> np.ndarray:
    """cos θ of a direction: its z component.

    >>> float(cos_theta([0.0, 0.6, 0.8]))
    0.8
    """
    return _vec(w)[..., 2]


def cos2_theta(w) -> np.ndarray:
    """cos² θ, clamped to [0, 1] (a vector a rounding step long gives z² > 1)."""
    z = _vec(w)[..., 2]
    return np.minimum(z * z, 1.0)


def sin2_theta(w) -> np.ndarray:
    """sin² θ = 1 - cos² θ, clamped at 0 (it rounds below 0 for z ≈ ±1).

    >>> round(float(sin2_theta([0.0, 0.6, 0.8])), 12)
    0.36
    """
    return np.maximum(1.0 - cos2_theta(w), 0.0)


def sin_theta(w) -> np.ndarray:
    """sin θ = sqrt(sin² θ), never NaN."""
    return np.sqrt(sin2_theta(w))


def tan2_theta(w) -> np.ndarray:
    """tan² θ = sin² θ / cos² θ.

    Guard: at the horizon (cos θ = 0) tan² θ is infinite; cos² θ is floored at
    the dtype's smallest normal number, so the result is the largest value the
    dtype can carry in its place (about 1/tiny) and never inf or NaN.
    """
    w = _vec(w)
    return sin2_theta(w) / np.maximum(cos2_theta(w), tiny(w.dtype))


def cos_phi(w) -> np.ndarray:
    """cos φ = x / sin θ; 1 at the poles, where φ is undefined (pbrt-v4's convention)."""
    w = _vec(w)
    s = np.hypot(w[..., 0], w[..., 1])
    # Guard: at the pole s = 0 and φ is arbitrary; return the φ = 0 limit.
    safe = np.where(s > 0, s, 1.0)
    return np.where(s > 0, clamp_unit(w[..., 0] / safe), 1.0)


def sin_phi(w) -> np.ndarray:
    """sin φ = y / sin θ; 0 at the poles, where φ is undefined."""
    w = _vec(w)
    s = np.hypot(w[..., 0], w[..., 1])
    safe = np.where(s > 0, s, 1.0)
    return np.where(s > 0, clamp_unit(w[..., 1] / safe), 0.0)


def spherical_to_vector(theta, phi) -> np.ndarray:
    """Unit vector with polar angle ``theta`` and azimuth ``phi`` (radians), shape (..., 3).

    >>> spherical_to_vector(0.0, 0.0).tolist()
    [0.0, 0.0, 1.0]
    """
    theta = np.asarray(theta)
    phi = np.asarray(phi)
    dt = float_dtype(theta, phi)
    theta = as_float(theta, dt)
    phi = as_float(phi, dt)
    st = np.sin(theta)
    return np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), np.cos(theta)), axis=-1)


def vector_to_spherical(w) -> tuple[np.ndarray, np.ndarray]:
    """(θ, φ) of direction(s) ``w``: θ in [0, π], φ in (-π, π] (0 at the poles).

    θ is atan2(sqrt(x² + y²), z), accurate to the last digit near the poles,
    and defined for vectors that are not exactly unit length.
    """
    w = _vec(w)
    rho = np.hypot(w[..., 0], w[..., 1])
    return np.arctan2(rho, w[..., 2]), np.arctan2(w[..., 1], w[..., 0])


def dot(a, b) -> np.ndarray:
    """a·b over the last axis, broadcasting (einsum: no (..., 3) temporary).

    >>> float(dot([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]))
    32.0
    """
    a = np.asarray(a)
    b = np.asarray(b)
    return np.einsum("...i,...i->...", *np.broadcast_arrays(a, b))


def normalize(v) -> np.ndarray:
    """v / |v|; a zero vector stays zero (there is no direction to give it)."""
    v = _vec(v)
    n = np.sqrt(dot(v, v))[..., None]
    # Guard: |v| = 0 would give 0/0 = NaN.
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


def reflect(w, m) -> np.ndarray:
    """Mirror reflection of ``w`` about the unit normal ``m``: 2 (w·m) m - w."""
    w = _vec(w)
    m = _vec(m)
    return 2.0 * dot(w, m)[..., None] * m - w


def half_vector(wi, wo) -> np.ndarray:
    """h = normalize(wi + wo), with the degenerate case wi = -wo given its limit.

    When wi = -wo the sum vanishes and h is any vector perpendicular to wi.
    The one returned is the perpendicular nearest the normal, normalize(n - (n·wi) wi):
    for the only such pair with both directions above the surface (wi and wo
    opposite on the horizon) that is the limit of h = n as the pair
    approaches the horizon symmetrically. If wi = ±n as well, h = +x.
    """
    wi = _vec(wi)
    wo = _vec(wo)
    dt = np.result_type(wi, wo)
    s = wi + wo
    # Where θd > 45° (|wi - wo| > |wi + wo|), make h exactly perpendicular to
    # wi - wo: s·(wi - wo) = |wi|² - |wo|² is rounding noise of the inputs'
    # lengths, but as θd → 90° (|s| = 2 cos θd → 0) that noise tilts h by
    # eps / cos θd and wi reflected about the tilted h misses wo by as much.
    # Below 45° the projection would cost more (eps / sin θd) than it saves.
    d = wi - wo
    dd = dot(d, d)[..., None]
    ss = dot(s, s)[..., None]
    sd = dot(s, d)[..., None]
    proj = dd > ss
    s = s - np.where(proj, sd / np.where(proj, dd, 1.0), 0.0) * d
    n2 = dot(s, s)[..., None]
    # Guard: the sum of two unit vectors is either of length > ~1e-8 or a
    # cancellation to rounding noise; below 64 ulp² of a unit vector treat it
    # as exactly opposite (its direction would be rounding noise).
    degenerate = n2 <= 64.0 * np.finfo(dt).eps ** 2
    if np.any(degenerate):
        # n - (n·wi) wi, formed as wi × (n × wi): the cross products keep
        # their relative accuracy when wi is within rounding of ±n, where the
        # subtraction form cancels and leaves a vector not perpendicular to wi.
        wb = np.broadcast_to(wi, s.shape)
        a = np.stack((-wb[..., 1], wb[..., 0], np.zeros_like(wb[..., 0])), axis=-1)  # n × wi
        perp = np.cross(wb, a)
        p2 = dot(perp, perp)[..., None]
        x = np.zeros_like(perp)
        x[..., 0] = 1.0
        perp = np.where(p2 > 0, perp, x)  # wi = ±n exactly: any perpendicular, +x
        s = np.where(degenerate, perp, s)
        n2 = dot(s, s)[..., None]
    return s / np.sqrt(n2)


def to_half_diff(wi, wo) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rusinkiewicz angles (θh, φh, θd, φd) of direction pairs (radians).

    Parameters
    ----------
    wi, wo : array_like, shape (..., 3)
        Unit vectors toward the light and toward the camera, local frame.

    Returns
    -------
    theta_h : θh in [0, π]
    phi_h : φh in (-π, π]; 0 where θh = 0 (undefined there). Near θh = 0 φh
        and φd are ill-conditioned (an error of eps/θh), though the pair
        of vectors they give back is not: compare vectors there, not angles.
        Likewise (θh, φh) carry an error of eps / cos θd near θd = 90°: h is
        the direction of wi + wo = 2 cos θd h, and rounding of the inputs
        moves it by that much. θd and the vectors round-trip to 1e-12.
    theta_d : θd in [0, π]
    phi_d : φd in (-π, π]; 0 where θd = 0 (undefined there). The reciprocity
        fold into [0, π) is the table's business, not this function's.

    At θd = 90° (wo = -wi) the pair does not determine h; :func:`half_vector`
    returns the perpendicular to wi nearest the normal, and the angles are
    those of that h (from_half_diff of them gives the same wi and wo back).

    Examples
    --------
    >>> th, ph, td, pd = to_half_diff([0.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    >>> float(th), float(td)
    (0.0, 0.0)
    """
    wi = _vec(wi)
    wo = _vec(wo)
    h = half_vector(wi, wo)
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    rho = np.hypot(hx, hy)
    theta_h = np.arctan2(rho, hz)
    # Guard: at the pole φh is arbitrary; take φh = 0. "At the pole" includes
    # an h whose x and y are rounding noise of a sum (the mirror pair wi + wo
    # leaves ~1e-17 there), else the noise would pick φh and, through it, φd.
    has_rho = rho > 4.0 * np.finfo(h.dtype).eps
    phi_h = np.where(has_rho, np.arctan2(hy, hx), 0.0)
    # cos/sin of φh and θh straight from h's components: no trig round trip.
    rho_safe = np.where(has_rho, rho, 1.0)
    cp = np.where(has_rho, hx / rho_safe, 1.0)
    sp = np.where(has_rho, hy / rho_safe, 0.0)
    ct, st = hz, rho
    # wi rotated by -φh about z, then by -θh about y.
    x1 = cp * wi[..., 0] + sp * wi[..., 1]
    y1 = -sp * wi[..., 0] + cp * wi[..., 1]
    z1 = wi[..., 2]
    xd = ct * x1 - st * z1
    yd = y1
    zd = st * x1 + ct * z1
    # θd and φd from the rotated wi, consistently with the h used: then
    # from_half_diff gives the same pair back to rounding even where h itself
    # is ill-determined (near θd = 90°, see Returns).
    theta_d = np.arctan2(np.hypot(xd, yd), zd)
    phi_d = np.arctan2(yd, xd)
    return theta_h, phi_h, theta_d, phi_d


def from_half_diff(theta_h, theta_d, phi_d, phi_h=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Direction pairs (wi, wo) of Rusinkiewicz angles; the inverse of :func:`to_half_diff`.

    The difference vector d = (sin θd cos φd, sin θd sin φd, cos θd) is ``wi``
    in the frame of h; ``wo`` is its mirror image about h, (-dx, -dy, dz).
    Both are rotated by θh about y and then by φh about z.

    Examples
    --------
    >>> wi, wo = from_half_diff(0.0, np.pi / 4, 0.0)
    >>> (np.round(wi, 12) + 0.0).tolist(), (np.round(wo, 12) + 0.0).tolist()
    ([0.707106781187, 0.0, 0.707106781187], [-0.707106781187, 0.0, 0.707106781187])
    """
    arrs = [np.asarray(a) for a in (theta_h, theta_d, phi_d, phi_h)]
    dt = float_dtype(*arrs)
    th, td, pd, ph = np.broadcast_arrays(*[as_float(a, dt) for a in arrs])
    std, ctd = np.sin(td), np.cos(td)
    dx, dy, dz = std * np.cos(pd), std * np.sin(pd), ctd
    sth, cth = np.sin(th), np.cos(th)
    sph, cph = np.sin(ph), np.cos(ph)

    def rotate(x, y, z):
        # Ry(θh), then Rz(φh).
        x1 = cth * x + sth * z
        z1 = -sth * x + cth * z
        return np.stack((cph * x1 - sph * y, sph * x1 + cph * y, z1), axis=-1)

    return rotate(dx, dy, dz), rotate(-dx, -dy, dz)

