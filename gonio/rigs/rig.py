"""A rig: a stage, a camera, a light and the kinematic model that relates them.

The application loads a rig file once per command
(:func:`gonio.rigs.rigfile.load_rig`: ``sim:gonio4``, ``sim:sphere`` or a path),
opens it here and never imports a back end: the rig file's ``backend`` names an
entry point of the ``gonio.backends`` group (``sim`` is the simulator's), whose
function builds the devices from the validated rig file and, for simulated back
ends, a scene, and returns them as (stage, camera, light, clock, extra) for
:class:`Rig` to compose.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from pathlib import Path

from drivers.errors import DeviceError
from gonio.base.errors import InputError
from gonio.rigs.rigfile import RigFile

__all__ = ["Rig", "open_rig", "backends"]


def backends() -> dict:
    """The installed back ends, by name."""
    return {ep.name: ep for ep in entry_points(group="gonio.backends")}


class Rig:
    """The devices of one rig and its kinematic model.

    Use as a context manager: connecting connects every device, closing
    switches the light off and closes them all.
    """

    def __init__(self, rigfile: RigFile, stage, camera, light, clock, extra=None):
        self.file = rigfile
        self.model = rigfile.model
        self.stage = stage
        self.camera = camera
        self.light = light
        self.clock = clock
        self.extra = extra
        self._epoch = clock.now()

    def time(self) -> float:
        """Rig time: seconds on the rig's clock since the rig was connected
        (a real rig's clock is monotonic time since the machine booted; a
        run's rig time is counted from its own start, as on the simulated rigs)."""
        return self.clock.now() - self._epoch

    def connect(self) -> None:
        self._epoch = self.clock.now()
        self.stage.connect()
        self.camera.connect()
        self.light.connect()

    def close(self) -> None:
        try:
            if self.light.connected:
                self.light.off()
        finally:
            for d in (self.light, self.camera, self.stage):
                d.close()

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()

    def capture(self, exposure_s: float, gain: float = 1.0, info: dict | None = None):
        """One frame, stamped with what the rig knows: the stage's read-back
        positions (the reducer's geometry comes from them) and the rig time
        the capture began. Both replace whatever the camera put there — a raw
        file may carry positions and times of its own (a gonio DNG copied into
        a watch folder, a camera's clock), and those never describe this pose."""
        from dataclasses import replace

        t0 = self.time()
        frame = self.camera.capture(exposure_s, gain, info=info)
        # a camera with an overlapped read-out may hold the exposure until the last frame is read out
        t0 += float(frame.info.get("waited_s", 0.0))
        return replace(frame, positions=self.stage.positions(), rig_time_s=t0)

    def capture_moving(self, exposure_s: float, gain: float = 1.0, info: dict | None = None):
        """One frame taken while the stage moves (a fly scan): stamped with the positions read back and the rig
        time at the exposure's start, and in ``info`` (``positions_end``, ``rig_time_end_s``) at its end — the
        stage's positions read after the frame is delivered, taken back along the straight line from the
        start to the exposure's end, which is exact at the constant speed a sweep exposes at."""
        from dataclasses import replace

        t0, p0 = self.time(), self.stage.positions()
        frame = self.camera.capture(exposure_s, gain, info=info)
        if frame.info.get("waited_s", 0.0) > 1e-6:  # held for the last read-out: the planner's period forbids it
            raise DeviceError(self.camera.name, f"the frame started {frame.info['waited_s']:.4g} s late, waiting for "
                              "the last read-out: the sweep is faster than the camera's frame rate", "idle")
        t1, p1 = self.time(), self.stage.positions()
        f = min(1.0, exposure_s / (t1 - t0)) if t1 > t0 else 1.0
        end = {k: p0[k] + (p1[k] - p0[k]) * f for k in p0}
        return replace(frame, positions=p0, rig_time_s=t0,
                       info={**frame.info, "positions_end": end, "rig_time_end_s": t0 + exposure_s})

    def move(self, pose: dict[str, float]) -> dict[str, float]:
        """Validate a pose against the model (limits, light–camera separation),
        then move the stage; returns the positions read back."""
        self.model.check_pose({**self.stage.positions(), **pose})
        return self.stage.move(pose)


def open_rig(rf: RigFile, scene: str | Path | None = None) -> Rig:
    """The devices of the loaded rig file ``rf``, built by its back end (not yet connected).

    ``scene`` (simulated back ends) overrides the rig file's default scene.
    """
    eps = backends()
    if rf.backend not in eps:
        raise InputError(rf.source, f"unknown back end {rf.backend!r}; installed: {', '.join(sorted(eps)) or 'none'}",
                         field="[rig].backend")
    factory = eps[rf.backend].load()
    try:
        stage, camera, light, clock, extra = factory(rf, scene)
    except DeviceError as e:  # a back end refusing the rig file's [controller] table
        raise InputError(rf.source, str(e)) from None
    return Rig(rf, stage, camera, light, clock, extra=extra)
