"""Simulated motion axes and stage on a virtual clock.

A move follows a trapezoidal speed profile (or a triangular one when short)
from rest to rest with the axis's maximum speed and acceleration; the rig
clock advances by the move's duration and the settle time, the wall clock not
at all. :meth:`SimAxis.stop` decelerates from the speed the axis has at that
instant. Two optional effects act on the *true* position (what the renderer
sees) while the read-back position stays the commanded one, as with an
open-loop stepper: backlash (the mechanics trail the command by half the play
in the direction of travel, so a reversal moves the true position by the
whole ``backlash`` against the read-back) and positioning error (a seeded
Gaussian error per move).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.clock import Clock, VirtualClock
from drivers.devices import Axis, AxisLimits, Stage
from drivers.errors import DeviceError, DeviceTimeout, Disconnected

__all__ = ["SimAxis", "SimStage", "Profile"]


class Profile:
    """Position of a rest-to-rest (or decelerate-to-rest) move as a function of time."""

    def __init__(self, t0: float, p0: float, v0: float, target: float | None, vmax: float, acc: float):
        self.t0, self.p0, self.v0, self.vmax, self.acc = t0, p0, v0, vmax, acc
        if target is None:  # decelerate from v0 to rest
            self.sign = math.copysign(1.0, v0) if v0 else 1.0
            self.phases = [(abs(v0) / acc, -acc, abs(v0))]
        else:
            d = target - p0
            self.sign = math.copysign(1.0, d) if d else 1.0
            dist = abs(d)
            t_acc = vmax / acc
            if dist >= vmax * t_acc:
                self.phases = [(t_acc, acc, 0.0), (dist / vmax - t_acc, 0.0, vmax), (t_acc, -acc, vmax)]
            else:
                tp = math.sqrt(dist / acc)
                self.phases = [(tp, acc, 0.0), (tp, -acc, acc * tp)]
        self.duration = sum(p[0] for p in self.phases)
        self.end = t0 + self.duration
        self.target = target

    def state(self, t: float) -> tuple[float, float]:
        """(position, speed) at time t (clamped to the profile's span); exactly
        the target once the move is over (no rounding of the phase sums)."""
        if self.target is not None and t >= self.end:
            return self.target, 0.0
        tau = min(max(t - self.t0, 0.0), self.duration)
        s = 0.0
        v = 0.0
        for dur, a, v_start in self.phases:
            step = min(tau, dur)
            s += v_start * step + 0.5 * a * step * step
            v = v_start + a * step
            tau -= step
            if tau <= 0:
                break
        return self.p0 + self.sign * s, self.sign * v


class SimAxis(Axis):
    """A simulated axis. ``clock`` should be the rig's :class:`VirtualClock`.

    Parameters beyond :class:`Axis`'s: ``home`` (the position homing finds),
    ``hard_limits`` (where the simulated limit switches sit; default 1° past
    the soft limits), ``backlash`` (deg), ``position_sigma`` (deg, per move)
    and ``seed`` for the positioning error, ``homed`` (start homed at
    ``home``, as a rig that was homed before the session).
    """

    def __init__(
        self,
        name: str,
        limits: AxisLimits,
        max_speed: float,
        acceleration: float,
        settle_s: float = 0.0,
        clock: Clock | None = None,
        home: float = 0.0,
        hard_limits: AxisLimits | None = None,
        backlash: float = 0.0,
        position_sigma: float = 0.0,
        seed: int = 0,
        homed: bool = True,
        requires_homing: bool = True,
        stall_at_move: int = 0,
        readback_offset: float = 0.0,
        readback_at_move: int = 0,
        zero_offset: float = 0.0,
        ripple: tuple = (0.0, 1.0),
    ):
        super().__init__(name, limits, max_speed, acceleration, settle_s, requires_homing, clock or VirtualClock())
        self.home_position = float(home)
        self.hard_limits = hard_limits or AxisLimits(limits.min - 1.0, limits.max + 1.0)
        self.backlash = float(backlash)
        self.position_sigma = float(position_sigma)
        self._rng = np.random.default_rng([int(seed), 0xA515])
        self._homed = homed
        self._profile = Profile(self.clock.now(), self.home_position, 0.0, self.home_position, max_speed, acceleration)
        self._settled_at = self.clock.now()
        self._error = 0.0
        self._alive = True
        self.moves = 0
        self.stall_at_move = stall_at_move
        self.readback_offset = readback_offset
        self.readback_at_move = readback_at_move
        self.zero_offset = float(zero_offset)
        self.ripple = (float(ripple[0]), float(ripple[1]))  # (fraction, period s) of a sweep's speed

    # the device may be "unplugged" by a test (fault injection)
    def unplug(self) -> None:
        self._alive = False

    def _check_alive(self):
        if not self._alive:
            self._homed = False
            raise Disconnected(self.name, "the controller stopped answering", "position lost, not homed")

    def _do_connect(self) -> None:
        self._check_alive()

    def _do_position(self) -> float:
        self._check_alive()
        p = self._profile.state(self.clock.now())[0]
        if self.readback_at_move and self.moves >= self.readback_at_move:
            p += self.readback_offset  # fault injection: an encoder that reads off target
        return p

    def true_position(self) -> float:
        """Where the mechanics really are: the commanded profile plus backlash,
        positioning error and the axis's zero offset (its home switch is not
        where the drawing puts zero)."""
        self._check_alive()
        return self._profile.state(self.clock.now())[0] + self._error + self.zero_offset

    def _do_is_moving(self) -> bool:
        self._check_alive()
        return self.clock.now() < self._profile.end

    def true_position_at(self, t: float) -> float:
        """:meth:`true_position` at rig time ``t`` on the current move's profile (the camera integrates a
        frame's exposure over it), with the velocity ripple of a sweep where the scene has one."""
        self._check_alive()
        return self._profile.state(t)[0] + self._error + self.zero_offset + self._ripple_at(t)

    def _ripple_at(self, t: float) -> float:
        """The velocity ripple's position offset at t: ∫ fraction v sin(2π τ/T) dτ over the constant-speed part
        of a sweep (a move below the axis's maximum speed), zero outside it."""
        if not self.ripple[0]:
            return 0.0
        prof = self._profile
        if prof.target is None or len(prof.phases) != 3 or prof.vmax >= self.max_speed:
            return 0.0
        c0 = prof.t0 + prof.phases[0][0]
        c1 = c0 + prof.phases[1][0]
        if not c0 <= t <= c1:
            return 0.0
        frac, period = self.ripple
        w = 2.0 * math.pi / period
        return prof.sign * frac * prof.vmax * (1.0 - math.cos(w * (t - c0))) / w

    def moving_between(self, t0: float, t1: float) -> bool:
        """Whether the axis moves at some time in [t0, t1)."""
        return self._profile.duration > 0 and t0 < self._profile.end and t1 > self._profile.t0

    def _do_start_sweep(self, target: float, speed: float) -> None:
        self._do_start_move(target, speed)

    def _do_start_move(self, target: float, speed: float | None = None) -> None:
        vmax = self.max_speed if speed is None else float(speed)
        self._check_alive()
        now = self.clock.now()
        p, v = self._profile.state(now)
        if v != 0.0:  # a new target while moving: stop first, then go (the sim keeps it simple)
            self._profile = Profile(now, p, v, None, self.max_speed, self.acceleration)
            now = self._profile.end
            p = self._profile.state(now)[0]
        if target != p:
            # Backlash: the mechanics trail the command by half the play in
            # the direction of travel, so a reversal shifts the true position
            # by the full ``backlash`` against the read-back.
            direction = math.copysign(1.0, target - p)
            self._error = -0.5 * direction * self.backlash + self._error_random()
        self.moves += 1
        true_end = target + self._error
        if not (self.hard_limits.min <= true_end <= self.hard_limits.max):
            # The mechanics would pass a limit switch: the controller stops
            # there and, as a real one does, forgets its position.
            switch = min(max(true_end, self.hard_limits.min), self.hard_limits.max)
            self._profile = Profile(now, p, 0.0, switch - self._error, self.max_speed, self.acceleration)
            self.clock.sleep(self._profile.duration)  # the run to the switch takes its time
            self._settled_at = self.clock.now()
            self._homed = False
            raise DeviceError(
                self.name,
                f"hit the hard limit switch at {switch:.4f} deg moving to {target:.4f} deg; motion stopped",
                "stopped at the limit switch, position lost, not homed",
            )
        self._profile = Profile(now, p, 0.0, target, vmax, self.acceleration)
        self._settled_at = self._profile.end + (self.settle_s if self._profile.duration > 0 else 0.0)
        if self.stall_at_move and self.moves == self.stall_at_move:
            self._settled_at = math.inf  # fault injection: this move never arrives

    def _error_random(self) -> float:
        return float(self._rng.normal(0.0, self.position_sigma)) if self.position_sigma else 0.0

    def _do_wait(self, timeout: float) -> bool:
        # Wait until this axis's own move has ended and settled. Axes of a
        # stage started together and waited on one after the other thus end at
        # the latest of (end + settle): the coordinated move's duration.
        self._check_alive()
        now = self.clock.now()
        remaining = max(0.0, self._settled_at - now)
        if remaining > timeout:
            self.clock.sleep(timeout)
            return False
        self.clock.sleep(remaining)
        return True

    def _do_stop(self) -> None:
        now = self.clock.now()
        p, v = self._profile.state(now)
        if v != 0.0:
            self._profile = Profile(now, p, v, None, self.max_speed, self.acceleration)
        else:
            self._profile = Profile(now, p, 0.0, p, self.max_speed, self.acceleration)
        self._settled_at = min(self._settled_at, self._profile.end + self.settle_s)

    def _do_home(self, timeout: float) -> None:
        self._check_alive()
        now = self.clock.now()
        p = self._profile.state(now)[0]
        prof = Profile(now, p, 0.0, self.home_position, self.max_speed, self.acceleration)
        if prof.duration + self.settle_s > timeout:
            self.clock.sleep(timeout)
            self._profile = Profile(self.clock.now(), prof.state(self.clock.now())[0], 0.0,
                                    prof.state(self.clock.now())[0], self.max_speed, self.acceleration)
            raise DeviceTimeout(self.name, f"homing did not finish within {timeout:.3g} s", "not homed")
        self.clock.sleep(prof.duration + self.settle_s)
        self._profile = Profile(self.clock.now(), self.home_position, 0.0, self.home_position, self.max_speed, self.acceleration)
        self._settled_at = self.clock.now()
        self._error = 0.0
        self._homed = True

    def _do_is_homed(self) -> bool:
        return self._homed


class SimStage(Stage):
    """A stage of :class:`SimAxis` sharing one virtual clock."""

    def true_positions(self) -> dict[str, float]:
        self._require_connected()
        return {n: a.true_position() for n, a in self.axes.items()}

    def true_positions_at(self, t: float) -> dict[str, float]:
        self._require_connected()
        return {n: a.true_position_at(t) for n, a in self.axes.items()}

    def moving_between(self, t0: float, t1: float) -> bool:
        """Whether any axis moves at some time in [t0, t1) (a frame exposed then is blurred)."""
        return any(a.moving_between(t0, t1) for a in self.axes.values())
