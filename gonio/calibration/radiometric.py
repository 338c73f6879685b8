"""Radiometric calibration of a rig (issue 7): dark frames, linearity,
saturation, the light's warm-up and the white reference.

``gonio calibrate radiometric --rig RIG -o CAL.json`` runs, with a Lambertian
target of known albedo in the sample's place (a simulated rig renders one):

1. Dark frames (light off) at each exposure of the sweep, ``dark_repeats`` of
   each: the black level per CFA site, the read noise (from the difference of
   two frames, which cancels fixed patterns: σ = std(a − b)/√2), and the dark
   current (the least-squares slope of the black level against exposure, with
   its standard error from the scatter about the line).
2. Warm-up: with the light on, a reference frame every ``warmup_interval_s``
   of rig time until the target's mean signal changes by less than
   ``warmup_tolerance`` (relative) over ``warmup_window_s``; reported as the
   time waited, the total drift and the residual drift per minute (the
   least-squares slope over the last window). A light that does not settle
   within ``warmup_timeout_s`` is an error. Stable is relative: a lamp rising
   as 1 - a e^(-t/τ) is, when it passes, still short of its final output by
   about tolerance / (1 - e^(-window/τ)); K is the light as it then is.
3. Linearity: an exposure sweep of the target; the mean black-subtracted
   signal of its pixels per channel — the same pixels in every frame — must
   rise with the exposure; the rate is the least-squares line through the
   origin over the frames in which the mean is at least 5 % of full scale and
   none of those pixels is above 90 % of it (a target that is not evenly lit,
   as a sphere is, clips its brightest pixels long before its mean reaches
   full scale, and a clipped pixel in the mean reads as a sensor that is not
   linear), and the deviation reported is the largest relative departure from
   it (EMVA 1288's linearity error, here per channel). A deviation beyond
   ``linearity_tolerance`` is an error: the reducer's model is a linear sensor.
4. Saturation per gain: the raw level the target's pixels reach when
   overexposed, for each gain asked; the reducer masks pixels at or above the
   white level, so a sensor that clips below it is flagged.
5. White reference: K_c = rate · π r² / (ρ cos θi) per channel
   (:func:`gonio.calibration.white.white_reference`), from the sweep's frames in which no
   target pixel is saturated. A reference exposure with saturated target
   pixels is an error naming the frame.

Every frame is kept (DNG, beside the calibration file in ``CAL.frames/``; a
simulated rig's scene in ``CAL-scene.toml``, :mod:`gonio.calibration.sidefiles`)
and its sha256 recorded; the calibration file and its side files are written
only when every check passed, and a refused calibration leaves nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from drivers.frame import Frame
from drivers.raw import write_dng
from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.calibration.sidefiles import SideFiles
from gonio.calibration.white import white_reference
from gonio.reduction.hdr import NoiseModel
from gonio.rigs.caldocs import document_head, load_calibrations, read_calibration_doc
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import RigFile
from gonio.rigs.scenes import scene_variant

__all__ = ["RadiometricOptions", "radiometric", "dark_statistics", "linearity"]


@dataclass(frozen=True)
class RadiometricOptions:
    albedo: float = 0.98
    #: exposure of the reference frames; default: half of full scale on the
    #: brightest predicted target pixel
    exposure_s: float | None = None
    sweep: int = 9  # exposures of the linearity sweep, ×√2 apart, ending 2× past full scale
    dark_repeats: int = 2
    gains: tuple = (1.0,)
    warmup_interval_s: float = 10.0
    warmup_window_s: float = 30.0
    warmup_tolerance: float = 1e-3
    warmup_timeout_s: float = 1800.0
    #: the largest linearity deviation accepted (relative). EMVA 1288 data
    #: sheets of machine-vision sensors state 0.1–1 %; beyond 1 % a linear
    #: sensor model — the HDR merge's and the reducer's — is the wrong one.
    linearity_tolerance: float = 0.01
    #: geometric calibrations for the white reference's cos θi and r (default nominal)
    camera_file: str | None = None
    pose_file: str | None = None

    def __post_init__(self):
        if not 0 < self.albedo <= 1:  # checked before the rig is loaded: the first error a user sees
            raise InputError("--albedo", f"{self.albedo:g} is not an albedo in (0, 1]")
        if not 0 < self.linearity_tolerance < 1:
            raise InputError("--linearity-tolerance", f"{self.linearity_tolerance:g} is not a relative tolerance in "
                             "(0, 1), e.g. 0.01 for 1 %")
        if not 0 < self.warmup_tolerance < 1:  # NaN fails here too (it was taken for a lamp that never settles)
            raise InputError("--warmup-tolerance", f"{self.warmup_tolerance:g} is not a relative tolerance in (0, 1), "
                             "e.g. 1e-3")
        # stability is a change over warmup_window_s: a shorter wait cannot see it (-1 was an IndexError, NaN
        # was accepted and wrote the file)
        if not (math.isfinite(self.warmup_timeout_s) and self.warmup_timeout_s >= self.warmup_window_s):
            raise InputError("--warmup-timeout", f"{self.warmup_timeout_s:g} s: give a finite wait of at least "
                             f"{self.warmup_window_s:g} s (the window over which the light's stability is judged)")


# ----------------------------------------------------------------- analysis (pure)
def target_mask(rig: RigFile, pose: dict, erode: int = 2) -> np.ndarray:
    """The pixels that see the target with both directions above it, eroded
    (edge pixels mix target and background)."""
    g = rig.model.pixel_geometry({**rig.model.home_pose(), **pose}, rig.camera)
    m = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    return ndimage.binary_erosion(m, iterations=erode) if erode else m


def dark_statistics(frames_by_exposure: dict[float, list[Frame]]) -> dict:
    """Black level per CFA site and exposure, read noise (DN) and dark current
    (DN/s, with its standard error) from dark frames: {exposure: [frames, ≥ 2
    for the noise]}. The black level is the mean of every frame at the
    exposure; the dark current is the ordinary least-squares slope of the
    mean black level against exposure, its standard error
    sqrt(s² / Σ(t − t̄)²) with s² the residual variance on n − 2 degrees of
    freedom (Draper & Smith, *Applied Regression Analysis*, §1.4; None with
    fewer than three exposures, where there is no scatter to measure)."""
    exps = sorted(frames_by_exposure)
    black, noise = [], []
    for t in exps:
        fr = frames_by_exposure[t]
        raw = [f.raw.astype(np.float64) for f in fr]
        black.append([float(np.mean([r[i::2, j::2].mean() for r in raw])) for i in (0, 1) for j in (0, 1)])
        if len(raw) >= 2:
            noise.append(float(np.std(raw[0] - raw[1]) / math.sqrt(2.0)))
    mean_black = np.mean(np.asarray(black), axis=1)
    t = np.asarray(exps, dtype=np.float64)
    slope, se = 0.0, None
    if len(exps) >= 2 and np.ptp(t) > 0:
        sxx = float(np.sum((t - t.mean()) ** 2))
        slope = float(np.sum((t - t.mean()) * (mean_black - mean_black.mean())) / sxx)
        if len(exps) >= 3:
            r = mean_black - mean_black.mean() - slope * (t - t.mean())
            se = float(math.sqrt(float(r @ r) / (len(exps) - 2) / sxx))
    return {"exposures_s": exps, "black_per_site": black, "read_noise_dn": float(np.median(noise)) if noise else None,
            "dark_current_dn_per_s": slope, "dark_current_stderr_dn_per_s": se,
            "pattern": frames_by_exposure[exps[0]][0].cfa_pattern}


def dark_current_text(dark: dict) -> str:
    """The dark current for a person, with its standard error when known."""
    se = dark.get("dark_current_stderr_dn_per_s")
    return f"{dark['dark_current_dn_per_s']:.3g}" + (f" ± {se:.2g}" if se is not None else "") + " DN/s"


def channel_means(frame: Frame, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean black-subtracted signal (DN) of the mask's pixels per channel, and
    the fraction of them at or above the white level per channel."""
    means, fracs, _ = channel_stats(frame, mask)
    return means, fracs


def channel_stats(frame: Frame, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per channel, over the mask's pixels: the mean black-subtracted signal
    (DN), the fraction at or above the white level, and the largest signal."""
    ch = frame.channel_map()
    sig = frame.raw.astype(np.float64) - frame.black_map()
    sat = frame.raw >= frame.white_level
    means, fracs, peaks = np.zeros(3), np.zeros(3), np.zeros(3)
    for c in range(3):
        m = mask & (ch == c)
        if m.any():
            means[c], fracs[c], peaks[c] = float(np.mean(sig[m])), float(np.mean(sat[m])), float(np.max(sig[m]))
    return means, fracs, peaks


def linearity(exposures, means, full_scale: float, names=None, peaks=None) -> dict:
    """Rate (DN/s) per channel through the origin over the points between 5 %
    and 90 % of ``full_scale``, and the largest relative deviation from it.
    ``means``: (n, 3) mean signals of the same pixels in every frame;
    ``peaks``: (n, 3) the largest signal among them, when given a frame is
    used only while it is at most 90 % of full scale (no pixel of the mean
    clipped or near it). A signal that falls as the exposure rises (below
    90 % of full scale) is an error naming the frames."""
    t = np.asarray(exposures, dtype=np.float64)
    y = np.asarray(means, dtype=np.float64)
    top = y if peaks is None else np.asarray(peaks, dtype=np.float64)
    order = np.argsort(t)
    t, y, top = t[order], y[order], top[order]
    names = [names[i] for i in order] if names is not None else [f"{x:g} s" for x in t]
    rate, dev, used = [], [], []
    for c in range(3):
        for k in range(1, len(t)):
            if y[k - 1, c] < 0.9 * full_scale and y[k, c] < y[k - 1, c]:
                raise InputError(names[k], f"the exposure sweep is not monotone in channel {'RGB'[c]}: "
                                 f"{y[k, c]:.1f} DN at {t[k]:g} s after {y[k - 1, c]:.1f} DN at {t[k - 1]:g} s "
                                 f"({names[k - 1]}); is the light stable and the target still?")
        ok = (y[:, c] >= 0.05 * full_scale) & (top[:, c] <= 0.9 * full_scale)
        if ok.sum() < 3:
            raise InputError(names[-1], f"fewer than three frames of the sweep between 5 % and 90 % of full scale in "
                             f"channel {'RGB'[c]}; widen the sweep (--exposure sets its middle)")
        r = float(np.sum(t[ok] * y[ok, c]) / np.sum(t[ok] * t[ok]))
        rate.append(r)
        dev.append(float(np.max(np.abs(y[ok, c] / (r * t[ok]) - 1.0))))
        used.append(int(ok.sum()))
    return {"rate_dn_per_s": rate, "max_deviation": dev, "frames_used": used}


def _window(series, window_s):
    """The readings of the last ``window_s`` seconds, from the last one taken
    at or before its start (so that they span at least the window), or None
    while the series is shorter than the window."""
    t_end = series[-1][0]
    start = [k for k, (s, _) in enumerate(series) if s <= t_end - window_s]
    return series[start[-1]:] if start else None


# ------------------------------------------------------------------ acquisition
class _Store:
    """Frames kept beside the calibration file (staged in ``side``, a
    :class:`~gonio.calibration.sidefiles.SideFiles`), with their checksums."""

    def __init__(self, side: SideFiles):
        self.side = side
        self.inputs: list[dict] = []

    def keep(self, frame: Frame, name: str, role: str) -> str:
        path = write_dng(frame, self.side.frames / f"{name}.dng")
        rel = self.side.rel(path)
        self.inputs.append({"file": rel, "sha256": sha256_file(path), "role": role,
                            "exposure_s": frame.exposure_s, "gain": frame.gain})
        return rel


def _reference_exposure(rig: RigFile, mask: np.ndarray, albedo: float) -> float:
    """Half of full scale on the brightest target pixel, from the rig file's
    nominal radiometry (a Lambertian target: f = ρ/π)."""
    g = rig.model.pixel_geometry(rig.model.home_pose(), rig.camera)
    irr = g.wi[..., 2][mask] / g.light_distance[mask] ** 2
    rad = rig.radiometry
    peak = max(np.asarray(rad.sensitivity) * np.asarray(rad.light_intensity)) * albedo / math.pi * float(irr.max())
    t = 0.5 * (rig.white_level - rig.black_level) / peak
    lo, hi = rig.exposure_range
    return float(min(max(t, lo), hi))


def radiometric(rig: RigFile, out, opts: RadiometricOptions = RadiometricOptions(), scene=None,
                progress=print) -> dict:
    """Run the radiometric calibration and write ``out``; returns the document."""
    out = Path(out)
    if out.exists() and out.is_dir():
        raise InputError(str(out), "is a folder; give the calibration file to write")
    pose = rig.model.home_pose()
    mask = target_mask(rig, pose)
    if not mask.any():
        raise InputError(rig.source, "no camera pixel sees the target at the home pose")
    t_ref = opts.exposure_s if opts.exposure_s is not None else _reference_exposure(rig, mask, opts.albedo)
    lo, hi = rig.exposure_range
    if not lo <= t_ref <= hi:
        raise InputError("--exposure", f"{t_ref:g} s is outside the camera's [{lo:g}, {hi:g}] s")
    for gain in opts.gains:
        glo, ghi = rig.gain_range
        if not glo <= gain <= ghi:
            raise InputError("--gain", f"{gain:g} is outside the camera's [{glo:g}, {ghi:g}]")
    for path, kind in ((opts.camera_file, "camera"), (opts.pose_file, "pose")):
        if path:  # --camera a camera calibration, --pose a pose one: a radiometric file in --pose was taken
            read_calibration_doc(path, kind)
    geo = load_calibrations([p for p in (opts.camera_file, opts.pose_file) if p], rig)
    half = opts.sweep // 2
    sweep = sorted({float(min(max(t_ref * math.sqrt(2.0) ** (k - half + 1), lo), hi)) for k in range(opts.sweep)})
    full_scale = rig.white_level - rig.black_level
    target = {"name": "white-reference", "model": "lambert", "diffuse": float(opts.albedo)}
    with SideFiles(out) as side:
        scene_path = None
        if rig.backend == "sim":
            scene_path = scene_variant(Path(scene) if scene else rig.scene, side.scene, target)
        store = _Store(side)
        dark, warm, sweep_frames, names, saturation = _measure(rig, scene_path, pose, mask, t_ref, sweep, store, opts,
                                                               progress)
        ref_frames = [f for f in sweep_frames if f.exposure_s == min(sweep, key=lambda t: abs(t - t_ref))]
        sat = channel_means(ref_frames[0], mask)[1]
        if np.any(sat > 0):
            raise InputError(names[sweep.index(ref_frames[0].exposure_s)],
                             f"{100 * float(sat.max()):.2f} % of the white reference's pixels are saturated at "
                             f"{ref_frames[0].exposure_s:g} s; a reference must be unsaturated: shorten --exposure")
        stats = [channel_stats(f, mask) for f in sweep_frames]
        lin = linearity([f.exposure_s for f in sweep_frames], [m for m, _, _ in stats], full_scale, names,
                        peaks=[p for _, _, p in stats])
        lin["tolerance"] = opts.linearity_tolerance
        worst = int(np.argmax(lin["max_deviation"]))
        if lin["max_deviation"][worst] > opts.linearity_tolerance:
            raise InputError(str(out), "the sensor is not linear within the tolerance: linearity deviation "
                             + ", ".join(f"{c} {100 * v:.3f} %" for c, v in zip("RGB", lin["max_deviation"]))
                             + f" (tolerance {100 * opts.linearity_tolerance:g} %, over "
                             f"{min(lin['frames_used'])}–{max(lin['frames_used'])} frames of the sweep); nothing "
                             "written. Check the sensor's response (a gain or a black level set wrong, a light "
                             "that changed during the sweep), or accept it with --linearity-tolerance")
        noise = NoiseModel(rig.radiometry.electrons_per_dn, rig.radiometry.read_noise_e)
        usable = [f for f, (_, fr, _) in zip(sweep_frames, stats) if not np.any(fr > 0)]
        cal = white_reference(rig, usable, opts.albedo, noise, camera=geo.camera, stage=geo.stage)
        records = [{**rec, "file": side.rel(rec["file"])} for rec in geo.records]
        doc = {**document_head(rig, "radiometric"), "k_rgb": list(cal.k_rgb), "k_stderr": list(cal.k_stderr),
               "reference_albedo": opts.albedo, "reference_exposure_s": t_ref, "dark": dark, "warmup": warm,
               "linearity": lin, "saturation": saturation, "inputs": store.inputs, "geometry": records,
               "scene": side.rel(scene_path) if scene_path else None}
        side.commit(doc)
    return doc


def _measure(rig, scene_path, pose, mask, t_ref, sweep, store: _Store, opts: RadiometricOptions, progress):
    """The captures: dark frames, warm-up, the linearity sweep, saturation per
    gain. Returns (dark statistics, warm-up record, sweep frames, their
    recorded names, saturation records)."""
    hi = rig.exposure_range[1]
    r = open_rig(rig, scene_path)
    with r:
        r.move(pose)
        # 1. dark frames
        r.light.off()
        darks: dict[float, list[Frame]] = {}
        for t in sweep:
            for k in range(max(1, opts.dark_repeats)):
                f = r.capture(t, info={"role": "dark"})
                store.keep(f, f"dark-{t:.6g}s-{k}", "dark")
                darks.setdefault(t, []).append(f)
        dark = dark_statistics(darks)
        noise_text = f"{dark['read_noise_dn']:.2f} DN" if dark["read_noise_dn"] is not None else "not measured"
        progress(f"dark frames: {len(sweep)} exposures × {opts.dark_repeats}; read noise {noise_text}, dark current "
                 f"{dark_current_text(dark)}")
        # 2. warm-up
        r.light.on()
        t0 = r.clock.now()
        series = []
        while True:
            f = r.capture(t_ref, info={"role": "warm-up"})
            m, _ = channel_means(f, mask)
            series.append((r.clock.now() - t0, float(np.mean(m))))
            window = _window(series, opts.warmup_window_s)
            if window is not None:
                change = (max(v for _, v in window) - min(v for _, v in window)) / max(abs(series[-1][1]), 1e-300)
                if change < opts.warmup_tolerance:
                    store.keep(f, "warmup-last", "warm-up")
                    break
            if series[-1][0] > opts.warmup_timeout_s:
                rate = (series[-1][1] - series[-2][1]) / max(series[-1][0] - series[-2][0], 1e-9) * 60.0
                raise InputError(str(store.side.out), f"the light did not settle within {opts.warmup_timeout_s:g} s "
                                 f"of rig time (still drifting {100 * rate / max(series[-1][1], 1e-300):.3f} % per "
                                 "minute); nothing written. Check the lamp, or raise --warmup-timeout")
            r.clock.sleep(opts.warmup_interval_s)
        first, last = series[0][1], series[-1][1]
        # residual drift: the least-squares slope over the last window
        ts, vs = np.array(_window(series, opts.warmup_window_s)).T
        residual = float(np.polyfit(ts, vs, 1)[0]) * 60.0 / max(last, 1e-300)
        warm = {"waited_s": series[-1][0], "frames": len(series), "drift": (last - first) / max(last, 1e-300),
                "residual_per_minute": residual, "tolerance": opts.warmup_tolerance,
                "window_s": opts.warmup_window_s}
        progress(f"warm-up: stable after {warm['waited_s']:.0f} s of rig time ({len(series)} frames), "
                 f"drift {100 * warm['drift']:+.2f} %")
        # 3. linearity sweep (and the white reference's frames)
        sweep_frames, names = [], []
        for t in sweep:
            f = r.capture(t, info={"role": "linearity"})
            names.append(store.keep(f, f"sweep-{t:.6g}s", "linearity"))
            sweep_frames.append(f)
        # 4. saturation per gain: 8 × the reference exposure at each gain
        saturation = []
        for gain in opts.gains:
            t_sat = float(min(hi, 8.0 * t_ref / gain))
            f = r.capture(t_sat, gain=gain, info={"role": "saturation"})
            store.keep(f, f"saturation-gain{gain:g}", "saturation")
            level = float(np.median(f.raw[mask]))
            saturation.append({"gain": gain, "exposure_s": t_sat, "level_dn": level,
                               "clips_below_white_level": bool(level < f.white_level - 0.5),
                               "white_level": int(f.white_level)})
        r.light.off()
    return dark, warm, sweep_frames, names, saturation
