"""The simulated rig: stage, light and camera around one scene, on one virtual clock.

:func:`build` is the back end behind the ``sim`` entry point of the
``gonio.backends`` group: it takes a validated rig file and scene and returns
the devices. The world keeps what only the simulator knows — the true axis
positions, a hidden sample misalignment, the lens distortion — and computes
the radiance every pixel sees.

Only the pixels that can see the sample are rendered (the rig model's
``sample_window``, and the held board's own window): the rest of the frame is
black, to which the scene's effects (ambient light, vignetting, noise) add
as they do everywhere, so the cost grows with the sample's image, not the
sensor's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from drivers.clock import VirtualClock
from drivers.devices import AxisLimits
from gonio.base.errors import InputError
from simulator.camera import SimCamera
from simulator.light import SimLight
from simulator.scene import Scene
from simulator.stage import SimAxis, SimStage

__all__ = ["World", "SimDevices", "build"]


@dataclass
class _Build:
    """Build-time settings the scene's effects may change (their configure hooks)."""

    backlash: float = 0.0
    position_sigma: float = 0.0
    distortion: tuple = (0.0, 0.0)
    intrinsics: tuple = (1.0, 1.0, 0.0, 0.0)  # fx, fy scales; cx, cy shifts (px)
    zero_offsets: dict = field(default_factory=dict)  # axis name → degrees
    light_offset: tuple | None = None  # (radial, along, up) m on the arm
    misalignment: np.ndarray = field(default_factory=lambda: np.eye(3))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ripple: tuple = (0.0, 1.0)  # a sweep's velocity ripple: (fraction, period s)


class World:
    """What the simulated camera looks at."""

    def __init__(self, model, camera_model, scene: Scene, stage: SimStage, light: SimLight, build: _Build):
        self.model = model
        self.camera_model = camera_model
        self.scene = scene
        self.stage = stage
        self.light = light
        self.misalignment = build.misalignment
        self.offset = build.offset
        self.light_offset = build.light_offset
        #: True: geometry and BRDF inside the sample's window only; None: over the whole frame (the reference path
        #: the tests compare with; the frames are bit for bit the same)
        self.window = True
        #: (y0, y1, x0, x1) holding every pixel the last radiance lit (the sample's window and the held board's);
        #: None: the whole frame
        self.lit_window: tuple | None = None
        self._cache: tuple | None = None
        #: the largest step (deg, of any axis) between the sub-exposures a moving frame is rendered at
        #: (:meth:`radiance_over`); the scene's ``[motion] substep_deg``
        self.substep_deg = float(getattr(scene, "substep_deg", 0.25))
        self.last_substeps = 1
        self.board = scene.board
        if self.board is not None:
            if not self.board.poses and not hasattr(model, "sample_rotation"):
                raise InputError(scene.source, "a calibration board needs a flat sample holder (a gonio4-type rig)",
                                 field="[board]")
            self._texture = self.board.texture()

    @cached_property
    def cos_off_axis(self) -> np.ndarray:
        """(h, w) cosine of each pixel's ray to the optical axis (the vignetting effect's), computed a few rows
        at a time when first asked for: the whole image's rays (770 MB at 24 MP) are never held."""
        cam = self.camera_model
        out = np.empty((cam.height, cam.width))
        step = max(1, (1 << 18) // max(cam.width, 1))
        for y0 in range(0, cam.height, step):
            v, u = np.mgrid[y0 : min(y0 + step, cam.height), 0 : cam.width].astype(np.float64)
            rays, _ = cam.rays(u, v)
            out[y0 : y0 + step] = np.einsum("...i,i->...", rays, cam.forward)
        return out

    def true_pose(self) -> dict[str, float]:
        return self.stage.true_positions()

    def geometry(self, pose=None):
        """Pixel geometry at the true pose (cached while the pose is unchanged), of the sample's window
        (``g.window``; the whole frame where :attr:`window` is None)."""
        return self._geometry(pose)[0]

    def _geometry(self, pose=None):
        pose = self.true_pose() if pose is None else pose
        key = tuple(sorted(pose.items()))
        if self._cache is None or self._cache[0] != key:
            rotation = None
            if hasattr(self.model, "sample_rotation"):
                rotation = self.misalignment @ self.model.sample_rotation(pose)
            elif not np.array_equal(self.misalignment, np.eye(3)):
                rotation = self.misalignment
            g = self.model.pixel_geometry(pose, self.camera_model, rotation=rotation, offset=self.offset,
                                          light_offset=self.light_offset, window=self.window)
            self._cache = (key, g, rotation)
        return self._cache[1], self._cache[2]

    def radiance_over(self, channels: np.ndarray, t0: float, exposure_s: float, shot: int = 0) -> np.ndarray:
        """Radiance per pixel averaged over an exposure [t0, t0 + exposure_s] on the rig clock: at rest, the
        radiance at t0 (exactly :meth:`radiance`); while the stage moves (a fly scan), the mean of the
        radiance at the true pose at the midpoints of n equal parts of the exposure — the midpoint rule,
        n = ⌈travel / :attr:`substep_deg`⌉ for the farthest any axis travels in the exposure, so that the blur,
        not a constant, sets the work (an error O((travel/n)²) of the BRDF's second derivative along the
        path). The sub-step poses are rounded to 1e-6 deg (the mechanics' step, far below any encoder's), so
        that a sweep restarted from another run-up renders the same frames bit for bit."""
        t1 = t0 + exposure_s
        # the SMC100 emulator's stage reports where it stands, not its trajectory: its frames are rendered at the
        # exposure's start (that back end does not fly-scan); sim and sim-grbl give the trajectory
        moving = getattr(self.stage, "moving_between", None)
        if moving is None or not moving(t0, t1):
            return self.radiance(channels, t0, shot)
        a, b = self.stage.true_positions_at(t0), self.stage.true_positions_at(t1)
        # the farthest an axis travels (a sweep's axis at constant speed; a ramp's travel is less than this)
        travel = max(abs(b[k] - a[k]) for k in a)
        n = max(1, math.ceil(travel / self.substep_deg - 1e-9))
        total, lit = None, None
        for j in range(n):
            tj = t0 + (j + 0.5) * exposure_s / n
            pose = {k: round(v, 6) for k, v in self.stage.true_positions_at(tj).items()}
            L = self.radiance(channels, tj, shot, pose=pose)
            w = self.lit_window
            total = L if total is None else total + L
            lit = w if j == 0 else None if w is None or lit is None else (
                min(w[0], lit[0]), max(w[1], lit[1]), min(w[2], lit[2]), max(w[3], lit[3]))
        self.lit_window = lit
        self.last_substeps = n
        return total / n

    def radiance(self, channels: np.ndarray, t: float, shot: int = 0, pose=None) -> np.ndarray:
        """Radiance per pixel for its CFA colour, at rig time t (no effects);
        ``shot``: the capture's index, which held board pose is in view; ``pose``: the true pose
        (default: the stage's now)."""
        g, rotation = self._geometry(pose)
        hit = g.hit
        out = np.zeros(channels.shape)
        y0, y1, x0, x1 = g.window or (0, channels.shape[0], 0, channels.shape[1])
        inside = out[y0:y1, x0:x1]  # a view: the sample's window, where every hit lies
        ch = channels[y0:y1, x0:x1][hit].astype(np.intp)
        wi = g.wi[hit]
        if self.board is not None and not self.board.poses:
            # a Lambertian print: albedo / π, the same in every channel
            local = (g.point[hit] - self.offset) @ rotation
            fc = self.board.albedo(local[:, 0], local[:, 1], self._texture) / np.pi
        else:
            # Only pixels that see the sample are evaluated; each for its own colour.
            f = self.scene.material.eval(wi, g.wo[hit])  # (n, 3)
            fc = f[np.arange(len(ch)), ch]
        intensity = self.scene.intensity[ch] * self.light.output(t)
        cos_i = np.maximum(wi[:, 2], 0.0)
        inside[hit] = fc * intensity * cos_i / g.light_distance[hit] ** 2
        self.lit_window = g.window
        if self.board is not None and self.board.poses:
            b = self._held_board(out, channels, t, shot)
            w = self.lit_window
            self.lit_window = None if b is None or w is None else b if w[0] == w[1] else w if b[0] == b[1] else (
                min(w[0], b[0]), max(w[1], b[1]), min(w[2], b[2]), max(w[3], b[3]))
        return out

    def _held_board(self, out: np.ndarray, channels: np.ndarray, t: float, shot: int):
        """Overwrite the pixels that see the held board with its radiance: a
        Lambertian print, albedo/π · I cos θi / r², seen in front of the rest.
        Returns the board's window (None: the whole frame)."""
        R, tb = self.board.held(shot)
        cam = self.camera_model
        lx, ly = self.board.size_m
        win = None
        if self.window is not None:
            s = np.linspace(0.0, 1.0, self.model.OUTLINE_POINTS)
            z, one = np.zeros_like(s), np.ones_like(s)
            edge = np.concatenate([np.stack(c, axis=-1) for c in ((s, z), (s, one), (z, s), (one, s))])
            win = cam.outline_window(tb + (edge * [lx, ly]) @ R[:, :2].T)
        y0, y1, x0, x1 = win or (0, cam.height, 0, cam.width)
        out, channels = out[y0:y1, x0:x1], channels[y0:y1, x0:x1]  # views: the board's window
        d, _ = cam.rays(window=win)
        C = np.asarray(cam.position, dtype=np.float64)
        n = R[:, 2]
        den = d @ n
        ok = np.abs(den) > 1e-12
        s = np.where(ok, ((tb - C) @ n) / np.where(ok, den, 1.0), -1.0)
        p = C + s[..., None] * d
        pb = (p - tb) @ R  # board coordinates
        on = ok & (s > 0) & (pb[..., 0] >= 0) & (pb[..., 0] < lx) & (pb[..., 1] >= 0) & (pb[..., 1] < ly)
        lp = self.model.light_position(self.true_pose(), self.light_offset)
        to_l = lp - p[on]
        r = np.sqrt(np.einsum("ij,ij->i", to_l, to_l))
        cos_i = np.maximum(-(to_l @ n) / r, 0.0)  # lit on its front (board z points into the board)
        # the board coordinates as simulator.board's sample-local ones: (X - Lx/2, Ly/2 - Y)
        alb = self.board.albedo(pb[on][:, 0] - lx / 2, ly / 2 - pb[on][:, 1], self._texture)
        ch = channels[on].astype(np.intp)
        out[on] = alb / np.pi * self.scene.intensity[ch] * self.light.output(t) * cos_i / r**2
        return win


@dataclass
class SimDevices:
    stage: SimStage
    camera: SimCamera
    light: SimLight
    clock: VirtualClock
    world: World


def build(rig, scene: Scene, clock: VirtualClock | None = None) -> SimDevices:
    """The simulated devices of a rig file and a scene (not connected yet)."""
    clock = clock or VirtualClock()
    b = _Build()
    for eff in scene.effects:
        eff.configure(b)
    axes = {}
    faults = scene.faults
    for key in ("stall_axis", "readback_axis"):
        if key in faults and faults[key] not in rig.model.axes:
            raise InputError(scene.source, f"no axis {faults[key]!r} on rig {rig.name!r}; its axes: "
                             f"{', '.join(rig.model.axes)}", field=f"[faults].{key}")
    for i, (name, spec) in enumerate(rig.model.axes.items()):
        axes[name] = SimAxis(
            f"stage.{name}", AxisLimits(spec.min, spec.max), spec.max_speed, spec.acceleration, spec.settle_s,
            clock=clock, home=spec.home, backlash=b.backlash, position_sigma=b.position_sigma,
            seed=scene.seed * 1000 + i,
            stall_at_move=faults.get("stall_at_move", 0) if faults.get("stall_axis") == name else 0,
            readback_offset=faults.get("readback_offset_deg", 0.0) if faults.get("readback_axis") == name else 0.0,
            readback_at_move=faults.get("readback_at_move", 0) if faults.get("readback_axis") == name else 0,
            zero_offset=b.zero_offsets.get(name, 0.0), ripple=b.ripple,
        )
    stage = SimStage("stage", axes, clock=clock)
    light = SimLight("light", clock=clock, warmup_s=scene.warmup_s)
    cam_model = rig.camera
    if b.intrinsics != (1.0, 1.0, 0.0, 0.0):
        sx, sy, dx, dy = b.intrinsics
        cam_model = replace(cam_model, fx=cam_model.fx * sx, fy=cam_model.fy * sy, cx=cam_model.cx + dx,
                            cy=cam_model.cy + dy)
    if b.distortion != (0.0, 0.0):
        cam_model = replace(cam_model, k1=b.distortion[0], k2=b.distortion[1])
    world = World(rig.model, cam_model, scene, stage, light, b)
    camera = SimCamera(
        world, name="camera", clock=clock, resolution=(rig.camera.width, rig.camera.height), cfa_pattern=rig.cfa,
        black_level=rig.black_level, white_level=rig.white_level, exposure_range=rig.exposure_range,
        gain_range=rig.gain_range, readout_s=rig.readout_s, error_at_capture=faults.get("camera_error_at_capture", 0),
        lamp_fails_at_capture=faults.get("lamp_fails_at_capture", 0), overlapped_readout=rig.overlapped_readout,
    )
    return SimDevices(stage, camera, light, clock, world)
