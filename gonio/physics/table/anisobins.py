"""The bins of an anisotropic table in the four half/difference angles (θh, φh, θd, φd): their edges, centres,
the bin of a direction pair, the horizon and the measure (issue 31; the isotropic bins: :mod:`.bins`).

An anisotropic BRDF depends on the half vector's azimuth φh, the angle of the plane of h and the normal from
the surface's tangent direction; an isotropic table folds it away. These bins keep it, and are otherwise the
isotropic ones (MERL's, Matusik et al. 2003), so that a 4D table summed over φh is binned as a 3D one:

* θh ∈ [0, π/2], square-root mapping: bin i starts at (i/n_θh)² π/2;
* φh ∈ [0, 2π), linear: bin l starts at l · 2π/n_φh (any finite φh is first taken mod 2π);
* θd ∈ [0, π/2], linear; φd ∈ [0, π), linear, after the reciprocity fold φd < 0 → φd + π.

The fold is reciprocity's in 4D too: exchanging wi and wo keeps h and turns d into its mirror about h,
(θd, φd) → (θd, φd + π) (Rusinkiewicz 1998, §2), so a pair and its reverse share a bin; φh keeps its full
circle (an anisotropic material's symmetries, where it has any, are the table's to show, not the bins' to
assume). θh, θd and φd are binned by :func:`.bins.bin_index` itself, MERL's reader's operations.

The horizon does not depend on φh: turning a pair about the normal leaves both heights unchanged, so the bins a
table can hold are the isotropic ones at every φh (:func:`above_horizon4`).
"""

from __future__ import annotations

import math

import numpy as np

from gonio.base.errors import InputError
from gonio.physics.table.bins import MAX_TABLE_BINS, above_horizon, bin_angles, bin_edges, bin_index, bin_measure

__all__ = ["ANISO_SHAPE", "above_horizon4", "bin_angles4", "bin_edges4", "bin_index4", "bin_measure4", "check_shape4"]

_TWO_PI = 2.0 * math.pi

#: the default anisotropic table, (n_θh, n_φh, n_θd, n_φd): why these counts, decision 0042
ANISO_SHAPE = (8, 12, 6, 6)


def check_shape4(shape) -> tuple[int, int, int, int]:
    """``shape`` as four positive bin counts (n_θh, n_φh, n_θd, n_φd), refused past :data:`.bins.MAX_TABLE_BINS`
    bins before anything is allocated."""
    try:
        shape = tuple(int(n) for n in shape)
    except (TypeError, ValueError):
        raise InputError("resolution", f"{shape!r} is not four bin counts (n_theta_h, n_phi_h, n_theta_d, "
                         "n_phi_d)") from None
    if len(shape) != 4 or any(n < 1 for n in shape):
        raise InputError("resolution", f"an anisotropic table's resolution is four positive bin counts (n_theta_h, "
                         f"n_phi_h, n_theta_d, n_phi_d), got {shape}")
    n = math.prod(shape)
    if n > MAX_TABLE_BINS:
        raise InputError("resolution", f"{','.join(map(str, shape))} is {n:,} bins ({n * 144 / 1e9:,.3g} GB of "
                         f"statistics); a table holds at most {MAX_TABLE_BINS:,} bins")
    return shape


def _iso(shape) -> tuple[int, int, int]:
    nh, _, nd, npd = shape
    return nh, nd, npd


def bin_index4(theta_h, phi_h, theta_d, phi_d, shape) -> tuple[np.ndarray, ...]:
    """Bin indices (i, l, j, k) of half/difference angles (radians; φh and φd as
    :func:`gonio.physics.geometry.to_half_diff` gives them, or any finite value), edges included.

    >>> [int(x) for x in bin_index4(0.0, -0.1, np.pi / 4, -0.1, (90, 8, 90, 180))]
    [0, 7, 45, 174]
    """
    shape = check_shape4(shape)
    i, j, k = bin_index(theta_h, theta_d, phi_d, _iso(shape))
    ph = np.asarray(phi_h, dtype=np.float64)
    # mod 2π leaves [0, 2π) exact and brings (-π, 0) up by 2π; a value that rounds to 2π itself is clipped into
    # the last bin
    ph = np.mod(ph, _TWO_PI)
    l = np.clip(np.floor(ph / _TWO_PI * shape[1]).astype(np.intp), 0, shape[1] - 1)
    i, l, j, k = np.broadcast_arrays(i, l, j, k)
    return i, l, j, k


def bin_edges4(shape) -> tuple[np.ndarray, ...]:
    """The bins' edges (θh, φh, θd, φd), radians, four 1-D arrays of n + 1 values."""
    shape = check_shape4(shape)
    eh, ed, ep = bin_edges(_iso(shape))
    return eh, np.arange(shape[1] + 1) * (_TWO_PI / shape[1]), ed, ep


def bin_angles4(shape) -> tuple[np.ndarray, ...]:
    """The angles the bins stand for, their centres in index space (θh, φh, θd, φd), radians; index → centre →
    index is the identity for every bin."""
    shape = check_shape4(shape)
    th, td, pd = bin_angles(_iso(shape))
    return th, (np.arange(shape[1]) + 0.5) * (_TWO_PI / shape[1]), td, pd


def above_horizon4(shape) -> np.ndarray:
    """Boolean mask of shape ``shape`` (a read-only view): the bins holding some pair of directions both above
    the surface, the isotropic mask at every φh (module docstring)."""
    shape = check_shape4(shape)
    up = above_horizon(_iso(shape))
    return np.broadcast_to(up[:, None, :, :], shape)


def bin_measure4(shape) -> np.ndarray:
    """Each bin's share of the (ωi, ωo) measure, dωi dωo = 4 sin θh cos θd sin θd dθh dφh dθd dφd (Rusinkiewicz
    1998, §3), at the bin's centre times its extent; the constant 4 left out. Summed over φh it is the isotropic
    :func:`.bins.bin_measure` times 2π (which leaves φh's 2π out). Shape ``shape``, read-only."""
    shape = check_shape4(shape)
    w = bin_measure(_iso(shape))[:, None, :, :] * (_TWO_PI / shape[1])
    w = np.ascontiguousarray(np.broadcast_to(w, shape))
    w.setflags(write=False)
    return w
