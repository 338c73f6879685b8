"""Raw frames to linear rates and the HDR merge of a bracket.

Per frame (shared/reference/raw-and-hdr.md): decode through rawpy
(:func:`drivers.raw.read_raw`, the same path for simulated DNGs and a real
camera's raw files), subtract the black level of each CFA site, mask pixels at
or above the white level, divide by exposure and gain: a rate in DN/s at unit
gain, each CFA site a sample of its own channel (no demosaicing).

Per bracket: the inverse-variance weighted mean of the unsaturated exposures,
with the variance of each from the noise model — shot noise of the signal in
electrons plus read noise, var(DN) = DN/k + (σr/k)², k = electrons per DN at
that gain — evaluated at a first estimate (the longest unsaturated exposure's)
so that weights do not follow each frame's own noise. A pixel saturated in
every exposure is marked invalid, never NaN. Never OpenCV's MergeDebevec: its
weights span the container's range and reward saturated 12-bit data.

Which exposures a pixel uses must not depend on that pixel's own values. Dropping
a frame because the pixel itself reads at the white level keeps only the frames
whose noise went down: a truncated normal, biased low by σ φ(a)/Φ(a), a = (W −
μ)/σ (Johnson, Kotz and Balakrishnan, *Continuous Univariate Distributions* 1,
§10.1). Measured on this merge: up to 0.4 % low for pixels whose long exposure
sits within 2σ of white, 3e-4 on a whole sphere rig's red channel, which a fit's
χ² sees. So a frame is used at a pixel only where none of the pixel's four
same-colour neighbours (two pixels away on the Bayer grid) reads within
``SATURATION_MARGIN`` full-scale noise σ of the white level (:func:`usable`):
their noise is independent of the pixel's, so the choice does not bias it, and
a pixel whose neighbours are all that far below white reaches white itself only
on a gradient (a 5σ margin: below 3e-7 for a pixel at its neighbours' level).
Its own white-level reading still excludes it. Decision 0033.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.frame import Frame

__all__ = ["SATURATION_MARGIN", "NoiseModel", "linearize", "merge_bracket", "near_white_neighbours", "usable"]

#: full-scale noise σ below the white level at which a reading makes its neighbours' frame unusable
SATURATION_MARGIN = 5.0


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise: ``electrons_per_dn`` at gain 1 and read noise in electrons."""

    electrons_per_dn: float = 2.0
    read_noise_e: float = 3.0

    def var_dn(self, signal_dn, gain):
        k = self.electrons_per_dn / gain
        return np.maximum(signal_dn, 0.0) / k + (self.read_noise_e / k) ** 2


# ----------------------------------------------------------------- per frame
def usable(frame: Frame, noise: NoiseModel) -> np.ndarray:
    """Where the frame may be used (module docstring): below the white level, and no same-colour
    neighbour (±2 pixels in x or y) at or above white − SATURATION_MARGIN σ, σ the noise at full scale."""
    raw = np.asarray(frame.raw)
    ok = raw < frame.white_level
    near = near_white_neighbours(frame, noise)
    if near is not None:
        window, mask = near
        ok[window] &= ~mask
    return ok


def near_white_neighbours(frame: Frame, noise: NoiseModel):
    """The pixels a same-colour neighbour near white takes the frame from (:func:`usable`), as (window, mask
    within it), the window the readings near white span widened by the 2 pixels: None where none is near
    white (most frames), so that a frame costs one comparison."""
    raw = np.asarray(frame.raw)
    white = frame.white_level
    full = white - float(np.min(frame.black_level))
    threshold = white - SATURATION_MARGIN * math.sqrt(noise.var_dn(full, frame.gain))
    rows = np.flatnonzero(raw.max(axis=1) >= threshold)  # one pass over the frame
    if rows.size == 0:
        return None
    band = raw[rows[0]:rows[-1] + 1]
    cols = np.flatnonzero(band.max(axis=0) >= threshold)
    h, w = raw.shape
    y0, y1 = max(rows[0] - 2, 0), min(rows[-1] + 3, h)
    x0, x1 = max(cols[0] - 2, 0), min(cols[-1] + 3, w)
    window = (slice(y0, y1), slice(x0, x1))
    hw = raw[window] >= threshold
    mask = np.zeros(hw.shape, dtype=bool)
    mask[:, 2:] |= hw[:, :-2]
    mask[:, :-2] |= hw[:, 2:]
    mask[2:] |= hw[:-2]
    mask[:-2] |= hw[2:]
    return window, mask


def linearize(frame: Frame, noise: NoiseModel):
    """(rate, variance of the rate, valid) per pixel: DN/s at unit gain; valid where :func:`usable`."""
    raw = frame.raw.astype(np.float64)
    signal = raw - frame.black_map()
    valid = usable(frame, noise)
    scale = 1.0 / (frame.exposure_s * frame.gain)
    rate = signal * scale
    var = noise.var_dn(signal, frame.gain) * scale * scale
    return rate, var, valid


def merge_bracket(frames: list[Frame], noise: NoiseModel):
    """Inverse-variance HDR merge of one pose's frames.

    Returns (rate, variance, valid); invalid pixels (saturated in every
    exposure) have rate 0 and variance 0 and must be ignored.
    """
    if not frames:
        raise ValueError("an empty bracket")
    order = sorted(range(len(frames)), key=lambda i: frames[i].exposure_s * frames[i].gain)
    lin = [linearize(frames[i], noise) for i in order]
    # First estimate: the longest unsaturated exposure of each pixel.
    est = np.zeros(frames[0].raw.shape)
    have = np.zeros(frames[0].raw.shape, dtype=bool)
    for rate, _, ok in lin:  # shortest to longest: later (longer) ones overwrite
        est = np.where(ok, rate, est)
        have |= ok
    wsum = np.zeros_like(est)
    acc = np.zeros_like(est)
    for i, (rate, _, ok) in zip(order, lin):
        f = frames[i]
        tg = f.exposure_s * f.gain
        # variance of this exposure's rate at the common estimate (not at its own noisy value)
        var = noise.var_dn(np.maximum(est, 0.0) * tg, f.gain) / (tg * tg)
        w = np.where(ok, 1.0 / var, 0.0)  # var > 0 always: read noise floor
        wsum += w
        acc += w * rate
    valid = have & (wsum > 0)
    ws = np.where(valid, wsum, 1.0)
    return np.where(valid, acc / ws, 0.0), np.where(valid, 1.0 / ws, 0.0), valid
