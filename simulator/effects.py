"""Effects the simulator applies only when a scene lists them.

Each effect is a class with a name, typed parameters (with defaults) and one
or more hooks, called by the renderer and the rig builder *only* for the
effects a scene lists — an ideal scene (no effects) runs none of this code:

* ``configure(build)`` — at build time (stage errors, a hidden sample
  misalignment, the camera's true intrinsics, lens distortion);
* ``adjust_material(doc)`` — when the scene loads (the material's multiple
  scattering);
* ``radiance(ctx, L)`` — on the radiance image (vignetting, ambient light,
  light drift), returns the new image;
* ``electrons(ctx, e, rng)`` — on the signal in electrons (dark current, hot
  pixels, shot noise, read noise), returns the new signal.

Hooks run in the order of :data:`ORDER` (the physical order: light and optics
first, then the sensor's noise sources, read noise last), whatever the order
the scene lists them in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["EFFECTS", "ORDER", "Effect", "make_effect"]


@dataclass(frozen=True)
class Effect:
    name = "effect"

    def configure(self, build) -> None:  # noqa: B027 - optional hook
        """Build-time change (stage, material, hidden geometry)."""


@dataclass(frozen=True)
class ShotNoise(Effect):
    """Photon shot noise: the signal in electrons is Poisson distributed."""

    name = "shot_noise"

    def electrons(self, ctx, e, rng):
        return rng.poisson(np.maximum(e, 0.0)).astype(np.float64)


@dataclass(frozen=True)
class ReadNoise(Effect):
    """Gaussian read noise of ``sigma_e`` electrons RMS."""

    name = "read_noise"
    sigma_e: float = 3.0

    def electrons(self, ctx, e, rng):
        return e + rng.normal(0.0, self.sigma_e, e.shape)


@dataclass(frozen=True)
class DarkCurrent(Effect):
    """Thermal signal of ``e_per_s`` electrons per second per pixel (its shot
    noise comes with the shot-noise effect, applied after it)."""

    name = "dark_current"
    e_per_s: float = 5.0

    def electrons(self, ctx, e, rng):
        return e + self.e_per_s * ctx.exposure_s


@dataclass(frozen=True)
class HotPixels(Effect):
    """A fixed set of pixels (``fraction`` of them, chosen by the scene seed
    alone, so the same in every frame) with ``e_per_s`` electrons per second."""

    name = "hot_pixels"
    fraction: float = 1e-3
    e_per_s: float = 2e5

    def electrons(self, ctx, e, rng):
        mask = np.random.default_rng([ctx.seed, 0x407]).random(e.shape) < self.fraction
        return e + np.where(mask, self.e_per_s * ctx.exposure_s, 0.0)


@dataclass(frozen=True)
class Vignetting(Effect):
    """Natural vignetting: irradiance on the sensor falls as cos⁴ of the angle
    to the optical axis, to the power ``strength`` (1 = the full cos⁴ law)."""

    name = "vignetting"
    strength: float = 1.0

    def radiance(self, ctx, L):
        cos = ctx.cos_off_axis
        return L * (cos**4) ** self.strength


@dataclass(frozen=True)
class LensDistortion(Effect):
    """Radial lens distortion (OpenCV's k1, k2) the reducer is not told of."""

    name = "lens_distortion"
    k1: float = -0.05
    k2: float = 0.0

    def configure(self, build) -> None:
        build.distortion = (self.k1, self.k2)


@dataclass(frozen=True)
class AxisZeroOffsets(Effect):
    """Each axis's true zero is off its nominal one by these degrees (its home
    switch or index mark is not where the drawing says): the true position
    is the commanded one plus the offset, the read-back the commanded one."""

    name = "axis_zero_offsets"
    yaw: float = 0.0
    tilt: float = 0.0
    spin: float = 0.0
    light: float = 0.0

    def configure(self, build) -> None:
        build.zero_offsets = {"yaw": self.yaw, "tilt": self.tilt, "spin": self.spin, "light": self.light}


@dataclass(frozen=True)
class LightOffset(Effect):
    """The lamp sits off its nominal place on the arm by ``radial_m`` (away
    from the sample), ``along_m`` (along the arm's sweep) and ``up_m``."""

    name = "light_offset"
    radial_m: float = 0.0
    along_m: float = 0.0
    up_m: float = 0.0

    def configure(self, build) -> None:
        build.light_offset = (self.radial_m, self.along_m, self.up_m)


@dataclass(frozen=True)
class CameraIntrinsics(Effect):
    """The camera's true intrinsics differ from the rig file's nominal ones:
    focal lengths scaled by ``fx_scale``, ``fy_scale`` and the principal
    point shifted by ``cx_shift_px``, ``cy_shift_px`` (what a camera
    calibration must find)."""

    name = "camera_intrinsics"
    fx_scale: float = 1.01
    fy_scale: float = 1.01
    cx_shift_px: float = 0.0
    cy_shift_px: float = 0.0

    def configure(self, build) -> None:
        build.intrinsics = (self.fx_scale, self.fy_scale, self.cx_shift_px, self.cy_shift_px)


@dataclass(frozen=True)
class LightDrift(Effect):
    """The light's output drifts by ``per_hour`` (a fraction) per hour of rig time."""

    name = "light_drift"
    per_hour: float = 0.02

    def radiance(self, ctx, L):
        return L * max(0.0, 1.0 + self.per_hour * ctx.rig_time_s / 3600.0)


@dataclass(frozen=True)
class StageBacklash(Effect):
    """Mechanical play of ``degrees`` on every sample-stage and light axis."""

    name = "stage_backlash"
    degrees: float = 0.05

    def configure(self, build) -> None:
        build.backlash = self.degrees


@dataclass(frozen=True)
class StagePositioningError(Effect):
    """A seeded Gaussian positioning error of ``sigma_deg`` per move."""

    name = "stage_positioning_error"
    sigma_deg: float = 0.02

    def configure(self, build) -> None:
        build.position_sigma = self.sigma_deg


@dataclass(frozen=True)
class VelocityRipple(Effect):
    """A sweep's speed ripples: at constant commanded speed the mechanics run at v (1 + ``fraction`` sin(2π τ /
    ``period_s``)), τ from the start of the constant-speed part — a stepper's resonance or a servo loop's — so the
    true position runs ahead of and behind the read-back by up to fraction · v · period / 2π. Only moves at a
    commanded speed below the axis's maximum (a fly scan's sweeps) ripple; moves between poses do not."""

    name = "velocity_ripple"
    fraction: float = 0.02
    period_s: float = 0.5

    def configure(self, build) -> None:
        build.ripple = (self.fraction, self.period_s)


@dataclass(frozen=True)
class SampleMisalignment(Effect):
    """The sample sits tilted by ``tilt_deg`` about an axis in its plane at
    azimuth ``tilt_azimuth_deg``, and offset by ``offset_m`` (x, y, z, world),
    hidden from everything but the renderer."""

    name = "sample_misalignment"
    tilt_deg: float = 0.3
    tilt_azimuth_deg: float = 30.0
    offset_m: tuple = (0.0, 0.0, 0.0)

    def configure(self, build) -> None:
        a = math.radians(self.tilt_azimuth_deg)
        axis = np.array([math.cos(a), math.sin(a), 0.0])
        t = math.radians(self.tilt_deg)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        build.misalignment = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K  # Rodrigues
        build.offset = np.asarray(self.offset_m, dtype=np.float64)


@dataclass(frozen=True)
class AmbientLight(Effect):
    """Stray light: a constant radiance per channel reaching every pixel."""

    name = "ambient_light"
    radiance_rgb: tuple = (1e-3, 1e-3, 1e-3)

    def radiance(self, ctx, L):
        return L + np.asarray(self.radiance_rgb, dtype=np.float64)[ctx.channels]


@dataclass(frozen=True)
class MultipleScattering(Effect):
    """Render the material with its Kulla–Conty multiple-scattering lobe on."""

    name = "multiple_scattering"

    def adjust_material(self, doc: dict) -> dict:
        m = dict(doc["material"])
        if m.get("model") == "microfacet":
            m["multiple_scattering"] = True
        return {"material": m}


EFFECTS = {
    cls.name: cls
    for cls in (
        StageBacklash, StagePositioningError, VelocityRipple, AxisZeroOffsets, SampleMisalignment, LightOffset, CameraIntrinsics, LensDistortion, MultipleScattering,
        LightDrift, AmbientLight, Vignetting, DarkCurrent, HotPixels, ShotNoise, ReadNoise,
    )
}
ORDER = list(EFFECTS)


#: The largest magnitude of each effect parameter: each far beyond any real rig's error, and far below where
#: the rendering's products overflow float64 (a sample offset of 1e308 m made the footprint's t² inf).
#: Lengths in metres (the rigs are under a metre across), angles in degrees, pixels; LIMIT_DEFAULT elsewhere.
LIMITS = {"offset_m": 1.0, "radial_m": 1.0, "along_m": 1.0, "up_m": 1.0,
          "yaw": 360.0, "tilt": 360.0, "spin": 360.0, "light": 360.0, "degrees": 360.0, "sigma_deg": 360.0,
          "tilt_deg": 360.0, "tilt_azimuth_deg": 360.0, "period_s": 3600.0, "cx_shift_px": 1e5, "cy_shift_px": 1e5,
          "fx_scale": 100.0, "fy_scale": 100.0, "k1": 1e6, "k2": 1e6, "per_hour": 100.0, "strength": 100.0,
          "radiance_rgb": 1e6}  # W sr⁻¹ m⁻², as the lamp's MAX_INTENSITY
#: e.g. read noise in electrons, dark current in e⁻/s, ambient radiance: 1e12 is beyond any sensor or room
LIMIT_DEFAULT = 1e12


def make_effect(name: str, params: dict):
    """An effect from its name and parameters; ValueError names what is wrong."""
    if name not in EFFECTS:
        raise ValueError(f"unknown effect {name!r}; known effects: {', '.join(sorted(EFFECTS))}")
    cls = EFFECTS[name]
    known = {f.name: f for f in fields(cls)}
    for k in params:
        if k not in known:
            raise ValueError(f"effect {name!r} has no parameter {k!r}; its parameters: {', '.join(known) or 'none'}")
    kw = {}
    signed = {"k1", "k2", "per_hour", "tilt_azimuth_deg", "tilt_deg", "cx_shift_px", "cy_shift_px",
              "yaw", "tilt", "spin", "light", "radial_m", "along_m", "up_m"}
    for k, v in params.items():
        default = known[k].default
        if isinstance(default, tuple):
            if not (isinstance(v, list) and len(v) == len(default)
                    and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                raise ValueError(f"effect {name!r}: {k} must be a list of {len(default)} finite numbers, got {v!r}")
            limit = LIMITS.get(k, LIMIT_DEFAULT)
            if any(abs(x) > limit for x in v):
                raise ValueError(f"effect {name!r}: each of {k} must be within ±{limit:g}, got {v!r}")
            kw[k] = tuple(float(x) for x in v)
        else:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"effect {name!r}: {k} must be a finite number, got {v!r}")
            if k not in signed and v < 0:
                raise ValueError(f"effect {name!r}: {k} must be >= 0, got {v!r}")
            if k.endswith("_scale") and v < 1.0 / LIMITS[k]:  # a focal length scaled to 1e-300 divided by zero
                raise ValueError(f"effect {name!r}: {k} must be within [{1.0 / LIMITS[k]:g}, {LIMITS[k]:g}], got {v!r}")
            limit = LIMITS.get(k, LIMIT_DEFAULT)
            if abs(v) > limit:
                raise ValueError(f"effect {name!r}: {k} must be within ±{limit:g}, got {v!r}")
            if k == "period_s" and v <= 0:
                raise ValueError(f"effect {name!r}: period_s must be > 0, got {v!r}")
            if k == "fraction" and v > 1:
                raise ValueError(f"effect {name!r}: fraction must be in [0, 1], got {v!r}")
            kw[k] = float(v)
    return cls(**kw)
