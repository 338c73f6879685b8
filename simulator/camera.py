"""The simulated camera: renders the raw frame the rig's camera would see.

Per pixel (kinematics.pixel_geometry at the stage's *true* pose): the surface
point, (wi, wo) in the sample frame and the distance r to the light. The
radiance reaching the pixel, for the pixel's CFA colour c, is

    L = f_c(wi, wo) · I_c · s(t) · max(cos θi, 0) / r²

(f the material's BRDF, I the light's radiant intensity, s its output
fraction on the rig clock: a point source's irradiance, inverse square and
cosine), 0 where the ray misses the sample. The linear sensor turns it into

    DN = black_c + sensitivity_c · exposure · gain · L,

clipped to [0, white level] and rounded to integers. Effects the scene lists
act on L (optics, light) and on the signal in electrons
(electrons = (DN - black) · electrons_per_dn / gain) before clipping; an ideal
scene runs none of them. A capture advances the rig clock by its exposure and
the read-out time.

Randomness: every draw comes from ``default_rng([seed, pose_index,
exposure_index])``, with the indices taken from the capture's ``info`` (the
acquisition engine supplies them; a running count otherwise), so that a
repeated capture of the same pose and exposure is bit-identical.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from drivers.clock import Clock
from drivers.devices import Camera
from drivers.errors import CaptureError
from drivers.frame import Frame, cfa_channel_map

__all__ = ["SimCamera", "RenderContext"]


@dataclass
class RenderContext:
    """What an effect's hooks may read."""

    seed: int
    exposure_s: float
    gain: float
    rig_time_s: float
    channels: np.ndarray  # (h, w) colour index of each pixel
    world: object = None  # the World rendered: its cos_off_axis, computed when an effect first asks

    @property
    def cos_off_axis(self) -> np.ndarray:
        """(h, w) cosine of each pixel's ray to the optical axis."""
        return self.world.cos_off_axis


class SimCamera(Camera):
    """A camera rendering a :class:`~simulator.world.World` (the rig's stage, light and scene)."""

    def __init__(self, world, name: str = "camera", clock: Clock | None = None, readout_s: float = 0.05,
                 error_at_capture: int = 0, lamp_fails_at_capture: int = 0, overlapped_readout: bool = False,
                 **camera_kw):
        super().__init__(name, clock=clock, **camera_kw)
        self.world = world
        self.readout_s = float(readout_s)
        #: the sensor exposes the next frame while the last is read out: a capture returns when its exposure
        #: ends (the frame is the simulator's at once), and the next exposure may end no earlier than this
        #: one's read-out, so frames come every max(exposure, read-out)
        self.overlapped_readout = bool(overlapped_readout)
        self._readout_until = -math.inf
        self.error_at_capture = int(error_at_capture)  # fault injection: the N-th capture fails
        self.lamp_fails_at_capture = int(lamp_fails_at_capture)  # fault injection: the lamp burns out
        self._count = 0
        w, h = self.resolution
        self._channels = cfa_channel_map(self.cfa_pattern, h, w)
        self._black = np.tile(self.black_level, ((h + 1) // 2, (w + 1) // 2))[:h, :w]
        self._black_dn = None  # the black frame, DN (made at the first capture of an ideal scene)

    def expected_signal(self, exposure_s: float, gain: float = 1.0, rig_time_s: float | None = None) -> np.ndarray:
        """The noise-free signal above black (DN, float, unclipped) for the
        current true pose: the analytic prediction an ideal scene renders."""
        L = self.world.radiance(self._channels, self.clock.now() if rig_time_s is None else rig_time_s)
        return self.world.scene.sensitivity[self._channels] * exposure_s * gain * L

    def _do_capture(self, exposure_s: float, gain: float, info: dict) -> Frame:
        world = self.world
        scene = world.scene
        waited = 0.0
        if self.overlapped_readout:  # the exposure ends once the last frame's read-out has
            waited = self._readout_until - exposure_s - self.clock.now()
            waited = waited if waited > 1e-9 else 0.0  # a rounding error of the clock's sums is no wait
            if waited:
                self.clock.sleep(waited)
        t0 = self.clock.now()
        self._waited = waited
        wall = time.time()
        pose_index = int(info.get("pose_index", self._count))
        exposure_index = int(info.get("exposure_index", 0))
        self._count += 1
        if self._count == self.error_at_capture:
            raise CaptureError(self.name, "the camera did not deliver the frame (injected fault)", "idle, no frame")
        L = world.radiance_over(self._channels, t0, exposure_s, shot=pose_index)
        if self.lamp_fails_at_capture and self._count >= self.lamp_fails_at_capture:
            L = np.zeros_like(L)  # the lamp has burnt out: only what the effects add remains
        ctx = RenderContext(scene.seed, exposure_s, gain, t0, self._channels, world)
        for eff in scene.effects:
            if hasattr(eff, "radiance"):
                L = eff.radiance(ctx, L)
        noisy = [e for e in scene.effects if hasattr(e, "electrons")]
        lit = world.lit_window
        if lit is not None and not noisy and not any(hasattr(e, "radiance") for e in scene.effects):
            # nothing acts on the whole frame: outside the window of what is lit the frame is black
            if self._black_dn is None:
                self._black_dn = np.clip(np.rint(self._black + 0.0), 0, self.white_level).astype(np.uint16)
            dn = self._black_dn.copy()
            y0, y1, x0, x1 = lit
            signal = scene.sensitivity[self._channels[y0:y1, x0:x1]] * exposure_s * gain * L[y0:y1, x0:x1]
            dn[y0:y1, x0:x1] = np.clip(np.rint(self._black[y0:y1, x0:x1] + signal), 0, self.white_level).astype(np.uint16)
            return self._frame(dn, exposure_s, gain, t0, wall, info, pose_index, exposure_index)
        signal = scene.sensitivity[self._channels] * exposure_s * gain * L  # DN above black
        if noisy:
            k = scene.electrons_per_dn / gain  # electrons per DN at this gain
            rng = np.random.default_rng([scene.seed, pose_index, exposure_index])
            e = signal * k
            for eff in noisy:
                e = eff.electrons(ctx, e, rng)
            signal = e / k
        dn = np.clip(np.rint(self._black + signal), 0, self.white_level).astype(np.uint16)
        return self._frame(dn, exposure_s, gain, t0, wall, info, pose_index, exposure_index)

    def _frame(self, dn, exposure_s, gain, t0, wall, info, pose_index, exposure_index) -> Frame:
        world, scene = self.world, self.world.scene
        if self.overlapped_readout:
            self.clock.sleep(exposure_s)
            self._readout_until = t0 + exposure_s + self.readout_s
        else:
            self.clock.sleep(exposure_s + self.readout_s)
        positions = world.stage.positions() if world.stage.connected else {}
        return Frame(
            raw=dn, exposure_s=exposure_s, gain=gain, cfa_pattern=self.cfa_pattern,
            black_level=self.black_level, white_level=self.white_level, rig_time_s=t0, wall_time=wall,
            positions=positions, camera=self.name,
            info={**info, "pose_index": pose_index, "exposure_index": exposure_index, "scene_seed": scene.seed,
                  "simulated": True, "effects": [e.name for e in scene.effects],
                  **({"waited_s": self._waited} if self._waited else {})},
        )
