"""What a table holds of what it could: coverage of the bins above the horizon and of those a rig reaches,
means below zero, and the flagged layer of estimates for unmeasured bins (:func:`fill_nearest`,
:class:`FilledLayer`), which is never a measurement. Each takes a table (:class:`gonio.physics.table.core.BRDFTable`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gonio.physics.table.bins import above_horizon, bin_angles, bin_edges, bin_measure, reachable_bins

__all__ = ["REACHABLE_KEY", "THETA_H_STEP_KEY", "VARIANCE_KEY", "VARIANCE_SHOT", "FilledLayer", "coverage_counts",
           "fill_nearest", "negative_means", "reachable_coverage"]

#: a table's metadata key for the θd range its rig reaches, [low, high] degrees
REACHABLE_KEY = "reachable_theta_d_deg"
#: and for how far θh moves from one pixel to the next on it, degrees
THETA_H_STEP_KEY = "theta_h_step_deg"
#: a table's metadata key for how its samples' variances were formed; VARIANCE_SHOT: each sample's variance is
#: the noise model's at its own measured signal (photon shot noise), so a bin's variance follows its mean
VARIANCE_KEY = "variance_model"
VARIANCE_SHOT = "shot-noise at the measured signal"


def _up(shape) -> np.ndarray:
    """The bins above the horizon of either kind of table: an anisotropic one's (four axes) are the isotropic
    bins' at every φh (:func:`gonio.physics.table.anisobins.above_horizon4`)."""
    if len(shape) == 4:
        from gonio.physics.table.anisobins import above_horizon4

        return above_horizon4(shape)
    return above_horizon(shape)


def _reach(shape, theta_d_deg) -> np.ndarray:
    """:func:`reachable_bins` of either kind: a rig that turns the sample reaches every φh of a bin it reaches."""
    if len(shape) == 4:
        nh, nph, nd, npd = shape
        return np.broadcast_to(reachable_bins((nh, nd, npd), theta_d_deg)[:, None], tuple(shape))
    return reachable_bins(shape, theta_d_deg)


def _measure(shape) -> np.ndarray:
    if len(shape) == 4:
        from gonio.physics.table.anisobins import bin_measure4

        return bin_measure4(shape)
    return bin_measure(shape)


def _iso_shape(shape) -> tuple:
    """The θh, θd, φd bin counts of either kind of table."""
    return (shape[0], shape[2], shape[3]) if len(shape) == 4 else tuple(shape)


def _reachable_range(metadata):
    """The metadata's θd range when it is one ([low, high], 0 ≤ low ≤ high ≤ 90, finite), else None: the key is
    a report's aid, so a table whose metadata lacks it, or mangles it, is read as before (no reachable block)."""
    r = metadata.get(REACHABLE_KEY) if isinstance(metadata, dict) else None
    if (isinstance(r, list) and len(r) == 2 and all(isinstance(x, int | float) and not isinstance(x, bool)
                                                    and math.isfinite(x) for x in r) and 0 <= r[0] <= r[1] <= 90):
        return float(r[0]), float(r[1])
    return None


def coverage_counts(table) -> dict:
    """What a table holds of the bins it is expected to hold (:func:`above_horizon`):
    ``bins`` (their number), ``all_channels`` (of them, measured in every
    channel), ``per_channel`` (three counts), ``outside`` (measured bins that
    no pair above the surface reaches — a table filled by hand or by rounding
    at the horizon; not counted), ``filled`` (bins of a filled layer, not
    measured: not counted) and ``fraction`` (all_channels / bins, 0 for an
    empty mask)."""
    up = _up(table.shape)
    meas = table.measured
    full = np.all(meas, axis=-1)
    n = int(np.count_nonzero(up))
    all_ch = int(np.count_nonzero(full & up))
    filled = 0
    if table.filled is not None:
        filled = int(np.count_nonzero(np.any(table.filled.mask & ~meas, axis=-1)))
    out = {
        "bins": n,
        "all_channels": all_ch,
        "per_channel": [int(np.count_nonzero(meas[..., c] & up)) for c in range(meas.shape[-1])],
        "outside": int(np.count_nonzero(np.any(meas, axis=-1) & ~up)),
        "filled": filled,
        "fraction": all_ch / n if n else 0.0,
    }
    rng = _reachable_range(table.metadata)
    if rng is not None and np.any(reachable_bins(_iso_shape(table.shape), rng)):  # a range that meets no bin: no block
        step = table.metadata.get(THETA_H_STEP_KEY)
        ok = isinstance(step, int | float) and not isinstance(step, bool) and math.isfinite(step) and step > 0
        out["reachable"] = reachable_coverage(table, rng, float(step) if ok else None)
    return out


def reachable_coverage(table, theta_d_deg, theta_h_step_deg: float | None = None) -> dict:
    """Coverage of the bins a rig reaches (:func:`reachable_bins`): ``theta_d_deg``,
    ``bins``, ``per_channel`` and ``all_channels`` (counts of them measured),
    and the same as fractions of the measure (:func:`bin_measure`):
    ``weighted_per_channel``, ``weighted_all_channels`` — a bin near the
    specular peak (small θh) weighs little, one at grazing θd little too.

    With ``theta_h_step_deg`` (how far θh moves from one pixel to the next,
    :meth:`theta_h_step_deg` of the rig models in :mod:`gonio.rigs.kinematics`) also
    ``theta_h_step_deg`` and ``finer_than_a_pixel``: the reachable bins
    narrower in θh than that step (MERL's θh bins near 0 are a few hundredths
    of a degree) — a pixel straddles several of them, so most get no pixel of
    their own at this resolution — and ``finer_than_a_pixel_measured``: how
    many of those some pixel fell in anyway."""
    reach = _reach(table.shape, theta_d_deg)
    meas = table.measured
    w = _measure(table.shape)
    total = float(np.sum(w[reach]))
    frac = (lambda m: float(np.sum(w[m & reach]) / total)) if total > 0 else (lambda m: 0.0)
    full = np.all(meas, axis=-1)
    out = {"theta_d_deg": [float(x) for x in theta_d_deg], "bins": int(np.count_nonzero(reach)),
           "per_channel": [int(np.count_nonzero(meas[..., c] & reach)) for c in range(meas.shape[-1])],
           "all_channels": int(np.count_nonzero(full & reach)),
           "weighted_per_channel": [frac(meas[..., c]) for c in range(meas.shape[-1])],
           "weighted_all_channels": frac(full)}
    if theta_h_step_deg is not None:
        eh, _, _ = bin_edges(_iso_shape(table.shape))
        narrow = np.diff(eh) < math.radians(theta_h_step_deg)
        fine = narrow.reshape((-1,) + (1,) * (len(table.shape) - 1)) & reach
        out |= {"theta_h_step_deg": float(theta_h_step_deg), "finer_than_a_pixel": int(np.count_nonzero(fine)),
                "finer_than_a_pixel_measured": int(np.count_nonzero(fine & np.any(meas, axis=-1)))}
    return out


def negative_means(table) -> list[dict]:
    """Where a table's measured means are below 0, per channel (a list of three
    dicts), and how far below 0 in standard errors.

    A BRDF is never negative, but the mean of noisy samples of a BRDF near 0
    can be. Each dict: ``n`` (bins with a negative mean), ``measured``
    (measured bins of the channel); where n > 0 also: of the negative ones,
    ``within`` (z = mean / standard error ≥ -2: noise about a dark bin),
    ``between`` (-3 ≤ z < -2), ``beyond`` (z < -3: not noise alone),
    ``no_error`` (no standard error to judge by), ``min_z``, ``samples``
    ([min, max] per bin), the index ranges ``i``, ``j``, ``k`` ([min, max]),
    the angle ranges ``theta_h_deg``, ``theta_d_deg``, ``phi_d_deg`` ([low edge
    of the first bin, high edge of the last], degrees), and ``lowest`` (the
    most negative bin: ``bin``, ``angles_deg`` of its centre, ``mean``,
    ``std_error``). An anisotropic table's (four axes) also gives ``l`` and ``phi_h_deg``, its lowest bin four
    indices (i, l, j, k) and ``phi_h_deg`` of its centre.
    """
    aniso = len(table.shape) == 4
    eh, ed, ep = (np.degrees(e) for e in bin_edges(_iso_shape(table.shape)))
    ch, cd, cp = (np.degrees(a) for a in bin_angles(_iso_shape(table.shape)))
    nph = table.shape[1] if aniso else 1
    out = []
    for c in range(table.channels):
        m = table.measured[..., c]
        neg = m & (table.mean[..., c] < 0)
        d = {"n": int(np.count_nonzero(neg)), "measured": int(np.count_nonzero(m))}
        if d["n"]:
            nz = np.nonzero(neg)
            i, j, kk = (nz[0], nz[2], nz[3]) if aniso else nz
            v = table.mean[..., c][neg]
            se = table.std_error(where=(*nz, np.full(i.shape, c)))
            has = se > 0
            z = np.where(has, v / np.where(has, se, 1.0), 0.0)
            a = int(np.argmin(v))
            cnt = table.count[..., c][neg]
            d.update(
                within=int(np.count_nonzero(has & (z >= -2.0))),
                between=int(np.count_nonzero(has & (z < -2.0) & (z >= -3.0))),
                beyond=int(np.count_nonzero(has & (z < -3.0))),
                no_error=int(np.count_nonzero(~has)),
                min_z=float(np.min(z[has])) if has.any() else None,
                samples=[int(cnt.min()), int(cnt.max())],
                i=[int(i.min()), int(i.max())], j=[int(j.min()), int(j.max())], k=[int(kk.min()), int(kk.max())],
                theta_h_deg=[float(eh[i.min()]), float(eh[i.max() + 1])],
                theta_d_deg=[float(ed[j.min()]), float(ed[j.max() + 1])],
                phi_d_deg=[float(ep[kk.min()]), float(ep[kk.max() + 1])],
                lowest={"bin": [int(x[a]) for x in nz],
                        "angles_deg": [float(ch[i[a]]), float(cd[j[a]]), float(cp[kk[a]])],
                        "mean": float(v[a]), "std_error": float(se[a])},
            )
            if aniso:
                ll = nz[1]
                d.update(l=[int(ll.min()), int(ll.max())],
                         phi_h_deg=[360.0 * ll.min() / nph, 360.0 * (ll.max() + 1) / nph])
                d["lowest"]["phi_h_deg"] = 360.0 * (ll[a] + 0.5) / nph
        out.append(d)
    return out


def fill_nearest(table) -> tuple[np.ndarray, np.ndarray]:
    """A hole-filled layer: (values, mask) of shape shape + (3,), where each
    unmeasured bin above the horizon takes the value of its nearest measured
    bin (Euclidean in index space, per channel). The table is not changed:
    filled values are a separate, flagged layer, never measured ones."""
    from scipy import ndimage

    up = _up(table.shape)
    vals = np.zeros_like(table.mean)
    mask = np.zeros(table.mean.shape, dtype=bool)
    for c in range(table.channels):
        meas = table.measured[..., c]
        if not meas.any():
            continue
        idx = ndimage.distance_transform_edt(~meas, return_distances=False, return_indices=True)
        hole = up & ~meas
        vals[..., c] = np.where(hole, table.mean[..., c][tuple(idx)], 0.0)
        mask[..., c] = hole
    return vals, mask


@dataclass(frozen=True)
class FilledLayer:
    """Estimates for unmeasured bins (e.g. :func:`fill_nearest`), kept apart
    from the statistics: a filled bin is never measured, never counted in a
    coverage and never compared. ``values`` and ``mask`` have the table's
    shape + (3,); ``method`` names how the values were made."""

    values: np.ndarray
    mask: np.ndarray
    method: str = "nearest"
