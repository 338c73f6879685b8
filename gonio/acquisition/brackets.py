"""Exposure brackets: the prior's predicted radiance on a coarse pixel grid, and the fewest exposures that serve
it (see :mod:`gonio.acquisition.planner`, whose module docstring describes the choice); shared by stop-and-go
and fly plans (:mod:`gonio.acquisition.fly`)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from gonio.rigs.rigfile import RigFile

__all__ = ["bracket_for", "max_snr", "predicted_radiance"]


# -------------------------------------------------------------------- brackets
def _coarse_camera(camera, step: int = 8):
    w, h = max(2, camera.width // step), max(2, camera.height // step)
    sx, sy = w / camera.width, h / camera.height
    return replace(camera, width=w, height=h, fx=camera.fx * sx, fy=camera.fy * sy,
                   cx=(camera.cx + 0.5) * sx - 0.5, cy=(camera.cy + 0.5) * sy - 0.5)


def predicted_radiance(rig: RigFile, prior, pose, step: int = 8) -> np.ndarray:
    """Predicted radiance (per channel) of the lit sample pixels on a coarse
    pixel grid (every ``step``-th pixel), (n, 3): f · I · cos θi / r² with the rig's nominal light."""
    cam = _coarse_camera(rig.camera, step)
    # the sample's window only: the same pixels in the same order as the whole frame's (decision 0027)
    g = rig.model.pixel_geometry(pose, cam, window=True)
    ok = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    f = prior.eval(g.wi[ok], g.wo[ok])
    I = np.asarray(rig.radiometry.light_intensity)
    return f * I * (g.wi[ok][:, 2] / g.light_distance[ok] ** 2)[:, None]


def _dn_for_snr(snr: float, k: float, read_e: float) -> float:
    """Signal (DN) at which e/sqrt(e + σr²) = snr, e = DN · k electrons."""
    s2 = snr * snr
    e = 0.5 * (s2 + math.sqrt(s2 * s2 + 4.0 * s2 * read_e * read_e))
    return e / k


def max_snr(rig: RigFile, gain: float = 1.0, headroom: float = 0.2) -> float:
    """The highest SNR one frame of ``rig`` gives a pixel: e/√(e + σr²) at full
    scale less the headroom (e = DN · electrons per DN at ``gain``)."""
    e = (rig.white_level - rig.black_level) * (1.0 - headroom) * rig.radiometry.electrons_per_dn / gain
    return e / math.sqrt(e + rig.radiometry.read_noise_e ** 2)


def bracket_for(rig: RigFile, radiance: np.ndarray, opt) -> tuple[list[float], int]:
    """The fewest exposures (seconds, longest first) that give every predicted
    pixel one unsaturated frame at the SNR; and the number of pixels no
    exposure in the camera's range can serve. A camera with discrete shutter
    speeds (the rig file's ``shutter_speeds_s``) gets only those: the greedy
    stabbing then takes the longest speed inside each interval, which is
    still the fewest."""
    rad = rig.radiometry
    S = np.asarray(rad.sensitivity)
    k = rad.electrons_per_dn / opt.gain
    full = (rig.white_level - rig.black_level) * (1.0 - opt.headroom)
    lo_dn = min(_dn_for_snr(opt.snr, k, rad.read_noise_e), full)
    rate = (radiance * S * opt.gain).reshape(-1)  # DN per second
    rate = rate[rate > 0]
    emin, emax = rig.exposure_range
    speeds = None if rig.shutter_speeds is None else np.asarray(rig.shutter_speeds, dtype=np.float64)
    if rate.size == 0:  # the prior predicts nothing lit: one frame at 10 ms (or the nearest the camera allows)
        t = min(max(0.01, emin), emax)
        return [float(speeds[np.argmin(np.abs(np.log(speeds / t)))]) if speeds is not None else t], 0
    rate = rate[rate >= rate.max() * opt.dynamic_range]
    t_lo, t_hi = lo_dn / rate, full / rate  # each pixel is served by t in [t_lo, t_hi]
    order = np.argsort(t_hi)
    t_lo, t_hi = t_lo[order], t_hi[order]
    chosen, unserved = [], 0
    covered = np.zeros(len(t_hi), dtype=bool)
    for n in range(len(t_hi)):
        if covered[n]:
            continue
        t = min(t_hi[n], emax)
        if speeds is not None:
            inside = speeds[(speeds <= t * (1 + 1e-12)) & (speeds >= t_lo[n] * (1 - 1e-12))]
            if inside.size:
                t = float(inside.max())
            else:  # no speed serves this pixel: the nearest one (in stops), counted as unserved
                t = float(speeds[np.argmin(np.abs(np.log(speeds / min(max(t_lo[n], emin), emax))))])
                unserved += 1
        elif t < emin or t < t_lo[n]:
            # too bright for the shortest exposure, or too dark for the longest
            t = min(max(t_lo[n], emin), emax)
            unserved += 1
        chosen.append(float(t))
        covered |= (t_lo <= t * (1 + 1e-12)) & (t <= t_hi * (1 + 1e-12))
        covered[n] = True
    return sorted(set(chosen), reverse=True), unserved
