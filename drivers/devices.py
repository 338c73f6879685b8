"""Device interfaces: one abstract base class per device kind.

The pattern is python-microscope's: a public method validates and converts its
arguments, checks the device's state, then calls a ``_do_*`` hook that a back
end implements; nothing talks to hardware in ``__init__`` (``connect()`` does,
and every device is a context manager). Every wait goes through the device's
:class:`~drivers.clock.Clock` and has a finite timeout scaled to the work.

Thread safety: a device's public methods are serialised by a per-device lock,
except :meth:`Axis.stop` and :meth:`Stage.stop`, which may be called from any
thread at any time (to interrupt a move another thread waits on).

Units: angles in degrees, speeds in degrees per second, accelerations in
degrees per second², times in seconds, light level in [0, 1] of full power.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from drivers.clock import Clock, WallClock
from drivers.errors import (
    CaptureError,
    ConfigurationError,
    DeviceTimeout,
    LimitViolation,
    NotConnected,
    NotHomed,
)
from drivers.frame import CFA_PATTERNS, Frame

__all__ = ["AxisLimits", "Device", "Axis", "Stage", "Camera", "Light", "move_time_bound"]


@dataclass(frozen=True)
class AxisLimits:
    """Soft limits of an axis, degrees, inclusive."""

    min: float
    max: float

    def __post_init__(self):
        if not (math.isfinite(self.min) and math.isfinite(self.max)) or self.min > self.max:
            raise ValueError(f"axis limits need finite min <= max, got min={self.min!r}, max={self.max!r}")

    def contains(self, x: float) -> bool:
        return self.min <= x <= self.max


def move_time_bound(distance: float, max_speed: float, acceleration: float) -> float:
    """An upper bound of a rest-to-rest move's duration, |d|/v + v/a.

    It is the exact duration of a trapezoidal profile that reaches ``max_speed``
    and bounds the triangular one (2 sqrt(d/a) <= d/v + v/a); timeouts are
    scaled from it. (Predicting rig time exactly is the planner's business.)
    """
    d = abs(distance)
    return 0.0 if d == 0 else d / max_speed + max_speed / acceleration


class Device(ABC):
    """Base of every device: a name, a clock, connect/close and a lock."""

    def __init__(self, name: str, clock: Clock | None = None):
        self.name = name
        self.clock = clock or WallClock()
        self._connected = False
        self._lock = threading.RLock()

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Open the connection (a port, a camera session); idempotent."""
        with self._lock:
            if not self._connected:
                self._do_connect()
                self._connected = True

    def close(self) -> None:
        """Close the connection; idempotent, never raises for a closed device."""
        with self._lock:
            if self._connected:
                try:
                    self._do_close()
                finally:
                    self._connected = False

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnected(self.name, "not connected; call connect() first", "closed")

    def _do_connect(self) -> None:  # noqa: B027 - optional hook
        """Back-end hook: open the connection."""

    def _do_close(self) -> None:  # noqa: B027 - optional hook
        """Back-end hook: close the connection."""


class Axis(Device):
    """One motorised rotation axis, in degrees.

    Contract
    --------
    * :meth:`move_to` refuses a target outside :attr:`limits` with
      :class:`LimitViolation` *before* any motion, and a move of an axis that
      needs homing and is not homed with :class:`NotHomed`.
    * With ``wait=True`` it blocks until the axis has stopped and settled, or
      raises :class:`DeviceTimeout` after a timeout scaled to the distance
      (twice :func:`move_time_bound` plus the settle time, plus
      :attr:`timeout_margin_s`); on a timeout the axis is stopped first.
    * :meth:`position` is the position read back from the device (encoder or
      step count), not the commanded target.
    * :meth:`stop` decelerates and stops at once; it may be called from any
      thread while another waits on the move, which then returns the position
      where the axis stopped.
    """

    unit = "deg"
    timeout_margin_s = 1.0

    def __init__(
        self,
        name: str,
        limits: AxisLimits,
        max_speed: float,
        acceleration: float,
        settle_s: float = 0.0,
        requires_homing: bool = False,
        clock: Clock | None = None,
        poll_s: float = 0.05,
    ):
        super().__init__(name, clock)
        if not (max_speed > 0 and acceleration > 0 and settle_s >= 0):
            raise ConfigurationError(name, f"need max_speed > 0, acceleration > 0, settle_s >= 0; got {max_speed}, {acceleration}, {settle_s}")
        self.limits = limits
        self.max_speed = float(max_speed)
        self.acceleration = float(acceleration)
        self.settle_s = float(settle_s)
        self.requires_homing = requires_homing
        self.poll_s = poll_s

    # ---------------------------------------------------------------- public
    def position(self) -> float:
        """Position read back from the device, degrees."""
        with self._lock:
            self._require_connected()
            return float(self._do_position())

    def is_moving(self) -> bool:
        with self._lock:
            self._require_connected()
            return bool(self._do_is_moving())

    @property
    def is_homed(self) -> bool:
        return bool(self._do_is_homed())

    def check_target(self, target: float) -> float:
        """``target`` as a float, or LimitViolation/ValueError naming the limits."""
        try:
            t = float(target)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: target must be a number of degrees, got {target!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"{self.name}: target must be finite, got {target!r}")
        if not self.limits.contains(t):
            raise LimitViolation(
                self.name,
                f"target {t:.4f} deg outside the limits [{self.limits.min:g}, {self.limits.max:g}] deg; not moved",
                self._state(),
            )
        return t

    def move_to(self, target: float, wait: bool = True, timeout: float | None = None) -> float:
        """Move to ``target`` degrees; returns the read-back position (after
        the move when ``wait``, else at once)."""
        with self._lock:
            self._require_connected()
            t = self.check_target(target)
            if self.requires_homing and not self.is_homed:
                raise NotHomed(self.name, "needs homing before a move; call home()", self._state())
            if timeout is None:
                timeout = self._default_timeout(t)
            self._do_start_move(t)
            if wait:
                self.wait(timeout)
            return float(self._do_position())

    def sweep_to(self, target: float, speed: float) -> float:
        """Start a move to ``target`` whose constant-speed part runs at ``speed`` deg/s (at most
        :attr:`max_speed`; the ramps at the axis's acceleration), and return at once with the read-back
        position: a fly scan's sweep, during which frames are taken. :meth:`wait` waits for its end.
        A back end that cannot command a speed raises ConfigurationError."""
        with self._lock:
            self._require_connected()
            t = self.check_target(target)
            v = float(speed)
            if not (math.isfinite(v) and 0 < v <= self.max_speed * (1 + 1e-12)):
                raise ValueError(f"{self.name}: sweep speed must be in (0, {self.max_speed:g}] deg/s, got {speed!r}")
            if self.requires_homing and not self.is_homed:
                raise NotHomed(self.name, "needs homing before a move; call home()", self._state())
            self._do_start_sweep(t, min(v, self.max_speed))
            return float(self._do_position())

    def sweep_passes(self, position: float) -> float | None:
        """The rig time at which the sweep running now passes ``position``, from the trajectory the back end
        reports; None where it reports none (the engine then triggers on the planned schedule)."""
        return None

    def sweep_timeout(self, target: float, speed: float) -> float:
        """A finite timeout for a sweep to ``target`` at ``speed`` (twice its duration, settling and margin)."""
        d = target - float(self._do_position())
        return 2.0 * (move_time_bound(d, min(speed, self.max_speed), self.acceleration) + self.settle_s) \
            + self.timeout_margin_s

    def wait(self, timeout: float) -> None:
        """Block until the axis stops and settles, or raise DeviceTimeout (and stop it)."""
        with self._lock:
            self._require_connected()
            if not self._do_wait(float(timeout)):
                self._do_stop()
                raise DeviceTimeout(self.name, f"move did not finish within {timeout:.3g} s; stopped", self._state())

    def home(self, timeout: float | None = None) -> None:
        """Run the homing cycle; afterwards :attr:`is_homed` is True."""
        with self._lock:
            self._require_connected()
            span = self.limits.max - self.limits.min
            timeout = timeout if timeout is not None else 2.0 * (
                move_time_bound(1.5 * span, self.max_speed, self.acceleration) + self.settle_s) + self.timeout_margin_s
            self._do_home(float(timeout))

    def stop(self) -> None:
        """Stop at once (any thread)."""
        if self._connected:
            self._do_stop()

    # --------------------------------------------------------------- helpers
    def _default_timeout(self, target: float) -> float:
        d = target - float(self._do_position())
        return 2.0 * (move_time_bound(d, self.max_speed, self.acceleration) + self.settle_s) + self.timeout_margin_s

    def _state(self) -> str:
        if not self._connected:
            return "not connected"
        try:
            pos = f"at {float(self._do_position()):.4f} deg"
        except Exception:  # the state line must not mask the original error
            pos = "position unknown"
        return f"{pos}, {'homed' if self.is_homed else 'not homed'}"

    def _do_wait(self, timeout: float) -> bool:
        """Back-end hook: wait until stopped and settled; False on timeout.
        The default polls :meth:`_do_is_moving` on the clock."""
        deadline = self.clock.now() + timeout
        while self._do_is_moving():
            if self.clock.now() >= deadline:
                return False
            self.clock.sleep(self.poll_s)
        self.clock.sleep(self.settle_s)
        return True

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _do_position(self) -> float:
        """Read the position back from the device."""

    @abstractmethod
    def _do_start_move(self, target: float) -> None:
        """Start a move to a validated target; return without waiting."""

    @abstractmethod
    def _do_is_moving(self) -> bool:
        """True while the axis moves."""

    def _do_start_sweep(self, target: float, speed: float) -> None:
        """Back-end hook: start a move to ``target`` at ``speed`` (validated); return without waiting."""
        raise ConfigurationError(self.name, "this axis's back end cannot move at a commanded speed, so it cannot "
                                 "fly-scan; plan stop-and-go (without --fly)")

    @abstractmethod
    def _do_stop(self) -> None:
        """Stop the motion at once."""

    @abstractmethod
    def _do_home(self, timeout: float) -> None:
        """Run the homing cycle within ``timeout``."""

    @abstractmethod
    def _do_is_homed(self) -> bool:
        """True when the position reference is known."""


class Stage(Device):
    """Named axes moved together.

    Contract: :meth:`move` validates every axis name and every target against
    its limits before any axis moves (one bad target moves nothing), starts
    all axes, then waits for all of them within the largest of their
    timeouts.
    """

    def __init__(self, name: str, axes: Mapping[str, Axis], clock: Clock | None = None):
        super().__init__(name, clock)
        if not axes:
            raise ConfigurationError(name, "a stage needs at least one axis")
        self.axes = dict(axes)

    def _do_connect(self) -> None:
        for a in self.axes.values():
            a.connect()

    def _do_close(self) -> None:
        for a in self.axes.values():
            a.close()

    def axis(self, name: str) -> Axis:
        try:
            return self.axes[name]
        except KeyError:
            raise ConfigurationError(
                self.name, f"no axis {name!r}; this stage has: {', '.join(self.axes)}"
            ) from None

    def positions(self) -> dict[str, float]:
        with self._lock:
            self._require_connected()
            return {n: a.position() for n, a in self.axes.items()}

    def check_targets(self, targets: Mapping[str, float]) -> dict[str, float]:
        """Validated targets by axis name (unknown names and limit violations raise)."""
        return {n: self.axis(n).check_target(t) for n, t in targets.items()}

    def move(self, targets: Mapping[str, float], wait: bool = True, timeout: float | None = None) -> dict[str, float]:
        """Move the named axes to their targets together; returns all positions read back."""
        with self._lock:
            self._require_connected()
            checked = self.check_targets(targets)
            for n in checked:
                a = self.axes[n]
                if a.requires_homing and not a.is_homed:
                    raise NotHomed(a.name, "needs homing before a move; call home()", a._state())
            if timeout is None:
                timeout = max((self.axes[n]._default_timeout(t) for n, t in checked.items()), default=0.0)
            for n, t in checked.items():
                self.axes[n].move_to(t, wait=False)
            if wait:
                deadline = self.clock.now() + timeout
                for n in checked:
                    self.axes[n].wait(max(0.0, deadline - self.clock.now()))
            return self.positions()

    def home(self) -> None:
        with self._lock:
            self._require_connected()
            for a in self.axes.values():
                a.home()

    @property
    def is_homed(self) -> bool:
        return all(a.is_homed for a in self.axes.values())

    def stop(self) -> None:
        for a in self.axes.values():
            a.stop()


class Camera(Device):
    """A camera that delivers raw CFA frames.

    Contract: :meth:`capture` refuses an exposure or gain outside the ranges
    below with :class:`LimitViolation` before capturing; it blocks until the
    frame is read out and returns a :class:`Frame` whose shape, CFA pattern,
    black and white levels and exposure are this camera's (a frame that does
    not match raises :class:`CaptureError`).
    """

    def __init__(
        self,
        name: str,
        resolution: tuple[int, int],
        cfa_pattern: str,
        black_level,
        white_level: int,
        exposure_range: tuple[float, float] = (1e-5, 30.0),
        gain_range: tuple[float, float] = (1.0, 16.0),
        clock: Clock | None = None,
    ):
        super().__init__(name, clock)
        w, h = (int(x) for x in resolution)
        if w < 2 or h < 2:
            raise ConfigurationError(name, f"resolution must be at least 2×2, got {resolution}")
        if cfa_pattern not in CFA_PATTERNS:
            raise ConfigurationError(name, f"unknown CFA pattern {cfa_pattern!r}; expected one of {sorted(CFA_PATTERNS)}")
        self.resolution = (w, h)
        self.cfa_pattern = cfa_pattern
        self.black_level = np.broadcast_to(np.asarray(black_level, dtype=np.float64), (2, 2)).copy()
        self.white_level = int(white_level)
        if not (0 <= self.black_level.max() < self.white_level <= 65535):
            raise ConfigurationError(name, f"need 0 <= black level < white level <= 65535, got {self.black_level.tolist()}, {white_level}")
        lo, hi = exposure_range
        if not (0 < lo <= hi):
            raise ConfigurationError(name, f"exposure range needs 0 < min <= max, got {exposure_range}")
        self.exposure_range = (float(lo), float(hi))
        glo, ghi = gain_range
        if not (0 < glo <= ghi):
            raise ConfigurationError(name, f"gain range needs 0 < min <= max, got {gain_range}")
        self.gain_range = (float(glo), float(ghi))

    def capture(self, exposure_s: float, gain: float = 1.0, info: dict | None = None) -> Frame:
        """One raw frame at ``exposure_s`` seconds and ``gain``."""
        with self._lock:
            self._require_connected()
            e, g = float(exposure_s), float(gain)
            lo, hi = self.exposure_range
            if not (math.isfinite(e) and lo <= e <= hi):
                raise LimitViolation(self.name, f"exposure {exposure_s!r} s outside [{lo:g}, {hi:g}] s; nothing captured", "idle")
            glo, ghi = self.gain_range
            if not (math.isfinite(g) and glo <= g <= ghi):
                raise LimitViolation(self.name, f"gain {gain!r} outside [{glo:g}, {ghi:g}]; nothing captured", "idle")
            frame = self._do_capture(e, g, dict(info or {}))
            self._check_frame(frame, e)
            return frame

    def _check_frame(self, f: Frame, exposure_s: float) -> None:
        w, h = self.resolution
        problems = []
        if f.raw.shape != (h, w):
            problems.append(f"shape {f.raw.shape} instead of {(h, w)}")
        if f.cfa_pattern != self.cfa_pattern:
            problems.append(f"CFA pattern {f.cfa_pattern} instead of {self.cfa_pattern}")
        if f.white_level != self.white_level or not np.array_equal(f.black_level, self.black_level):
            problems.append("black or white level differs from the camera's")
        if abs(f.exposure_s - exposure_s) > 1e-3 * exposure_s:
            problems.append(f"exposure {f.exposure_s:g} s instead of the {exposure_s:g} s asked")
        if problems:
            raise CaptureError(self.name, "frame does not match the request: " + "; ".join(problems), "idle")

    @abstractmethod
    def _do_capture(self, exposure_s: float, gain: float, info: dict) -> Frame:
        """Expose, read out and return the frame (blocking)."""


class RawFileCamera(Camera):
    """A camera whose frames are raw files another program writes (a vendor's
    software, gphoto2): subclasses implement :meth:`_shoot`, which returns the
    decoded frame; this stamps when the capture began — on the rig clock and
    the wall clock, the camera's to say, not the file's — and returns no
    sooner than the exposure allows (a virtual clock would not know)."""

    def _do_capture(self, exposure_s: float, gain: float, info: dict) -> Frame:
        import dataclasses
        import time

        t0, wall = self.clock.now(), time.time()
        frame = dataclasses.replace(self._shoot(exposure_s, gain, info), rig_time_s=t0, wall_time=wall)
        if self.clock.now() < t0 + exposure_s:
            self.clock.sleep(t0 + exposure_s - self.clock.now())
        return frame

    @abstractmethod
    def _shoot(self, exposure_s: float, gain: float, info: dict) -> Frame:
        """Shoot and return the decoded frame."""


class Light(Device):
    """A light source: on/off and a level in [0, 1] of full power.

    Contract: :meth:`on` and :meth:`set_level` refuse a level outside [0, 1]
    with :class:`LimitViolation`; the state read back (:attr:`is_on`,
    :attr:`level`) is the device's.
    """

    def __init__(self, name: str, clock: Clock | None = None):
        super().__init__(name, clock)
        self._level = 1.0
        self._on = False

    @property
    def is_on(self) -> bool:
        return self._on

    @property
    def level(self) -> float:
        return self._level

    def _check_level(self, level: float) -> float:
        lv = float(level)
        if not (math.isfinite(lv) and 0.0 <= lv <= 1.0):
            raise LimitViolation(self.name, f"level {level!r} outside [0, 1]; unchanged", "on" if self._on else "off")
        return lv

    def on(self, level: float | None = None) -> None:
        with self._lock:
            self._require_connected()
            lv = self._level if level is None else self._check_level(level)
            self._do_set(True, lv)
            self._on, self._level = True, lv

    def off(self) -> None:
        with self._lock:
            self._require_connected()
            self._do_set(False, self._level)
            self._on = False

    def set_level(self, level: float) -> None:
        with self._lock:
            self._require_connected()
            lv = self._check_level(level)
            self._do_set(self._on, lv)
            self._level = lv

    @abstractmethod
    def _do_set(self, on: bool, level: float) -> None:
        """Switch the light and set its level."""
