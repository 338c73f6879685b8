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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.frame import Frame

__all__ = ["NoiseModel", "linearize", "merge_bracket"]


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise: ``electrons_per_dn`` at gain 1 and read noise in electrons."""

    electrons_per_dn: float = 2.0
    read_noise_e: float = 3.0

    def var_dn(self, signal_dn, gain):
        k = self.electrons_per_dn / gain
        return np.maximum(signal_dn, 0.0) / k + (self.read_noise_e / k) ** 2


# ----------------------------------------------------------------- per frame
def linearize(frame: Frame, noise: NoiseModel):
    """(rate, variance of the rate, valid) per pixel: DN/s at unit gain."""
    raw = frame.raw.astype(np.float64)
    signal = raw - frame.black_map()
    valid = frame.raw < frame.white_level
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
