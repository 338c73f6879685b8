"""A tethered camera through the ``gphoto2`` program (libgphoto2's command
line; DSLRs and mirrorless bodies over USB) — issue 8.

Each capture sets the shutter speed and ISO (``--set-config``), captures and
downloads the raw file into a scratch folder, and decodes it through
drivers.raw.read_raw like every other raw file; the Camera contract then
checks the exposure the file reports against the request. Shutter speeds are
discrete: the camera's list (``--get-config shutterspeed``) is read on
connect, and an exposure that is not on it (within 1 %) is refused before
anything is shot, naming the nearest ones — the planner must ask for speeds
the body has. ``gphoto2`` that hangs (a busy or vanished camera) is killed
after ``timeout_s`` and reported.

The program is run with argument lists, never through a shell; ``program``
names it (a test substitutes a fake that writes simulated DNGs).
"""

from __future__ import annotations

import math
import re
import subprocess
import tempfile
from fractions import Fraction
from pathlib import Path

from drivers.clock import Clock
from drivers.devices import RawFileCamera
from drivers.errors import CaptureError, ConfigurationError, Disconnected, LimitViolation
from drivers.frame import Frame
from drivers.raw import read_raw

__all__ = ["Gphoto2Camera", "parse_choices", "shutter_seconds"]


def shutter_seconds(text: str) -> float | None:
    """'1/250' → 0.004, '2.5' → 2.5, '30s' → 30; None for 'bulb' and the like."""
    t = text.strip().rstrip("s").strip()
    try:
        return float(Fraction(t))
    except (ValueError, ZeroDivisionError):
        return None


def parse_choices(out: str) -> list[str]:
    """The ``Choice: N value`` lines of ``gphoto2 --get-config``."""
    return [m.group(1).strip() for m in re.finditer(r"^Choice:\s*\d+\s+(.*)$", out, flags=re.M)]


class Gphoto2Camera(RawFileCamera):
    def __init__(self, *, program: str | list = "gphoto2", port: str | None = None, iso_per_gain: float = 100.0,
                 timeout_s: float = 60.0, clock: Clock | None = None, name: str = "camera", **camera_kw):
        super().__init__(name, clock=clock, **camera_kw)
        self.program = [program] if isinstance(program, str) else list(program)
        self.port = port
        self.iso_per_gain = float(iso_per_gain)
        self.timeout_s = float(timeout_s)
        self.speeds: dict[str, float] = {}
        self._scratch = None

    def _run(self, *args, what: str) -> str:
        cmd = self.program + (["--port", self.port] if self.port else []) + list(args)
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=self.timeout_s)
        except FileNotFoundError:
            raise ConfigurationError(self.name, f"{self.program[0]!r} is not installed (apt install gphoto2)") \
                from None
        except subprocess.TimeoutExpired:
            raise CaptureError(self.name, f"gphoto2 did not finish {what} within {self.timeout_s:g} s (a busy or "
                               "sleeping camera? it was stopped)", "unknown") from None
        if done.returncode != 0:
            msg = (done.stderr or done.stdout).strip().splitlines()
            text = msg[-1] if msg else f"exit status {done.returncode}"
            if "Could not detect any camera" in (done.stderr or "") or "No camera found" in (done.stderr or ""):
                raise Disconnected(self.name, f"no camera answers ({text}); is it on, and not mounted by another "
                                   "program?", "disconnected")
            raise CaptureError(self.name, f"gphoto2 failed {what}: {text}", "idle")
        return done.stdout

    def _do_connect(self) -> None:
        out = self._run("--get-config", "shutterspeed", what="reading the shutter speeds")
        self.speeds = {c: s for c in parse_choices(out) if (s := shutter_seconds(c)) is not None}
        if not self.speeds:
            raise ConfigurationError(self.name, "the camera lists no shutter speeds (is it in manual mode?)")
        self._run("--set-config", "imageformat=RAW", what="choosing raw files")
        self._scratch = tempfile.TemporaryDirectory(prefix="gonio-gphoto2-")

    def _do_close(self) -> None:
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None

    def speed_for(self, exposure_s: float) -> str:
        best = min(self.speeds, key=lambda c: abs(math.log(self.speeds[c] / exposure_s)))
        if abs(self.speeds[best] / exposure_s - 1) > 0.01:
            near = sorted(self.speeds.values(), key=lambda s: abs(math.log(s / exposure_s)))[:2]
            raise LimitViolation(self.name, f"exposure {exposure_s:g} s is not a shutter speed of this camera; the "
                                 f"nearest are {', '.join(f'{s:g} s' for s in sorted(near))}", "idle")
        return best

    def _shoot(self, exposure_s: float, gain: float, info: dict) -> Frame:
        speed = self.speed_for(exposure_s)
        iso = int(round(gain * self.iso_per_gain))
        target = Path(self._scratch.name) / f"shot-{len(list(Path(self._scratch.name).iterdir())):05d}.%C"
        self._run("--set-config", f"shutterspeed={speed}", "--set-config", f"iso={iso}",
                  "--capture-image-and-download", "--filename", str(target), "--force-overwrite",
                  what="capturing")
        files = sorted(Path(self._scratch.name).iterdir(), key=lambda p: p.stat().st_mtime_ns)
        if not files:
            raise CaptureError(self.name, "gphoto2 reported a capture but downloaded no file", "idle")
        try:
            frame = read_raw(files[-1])
        except ValueError as e:
            raise CaptureError(self.name, str(e), "idle") from None
        frame.info.update(info, shutterspeed=speed, iso=iso)
        return frame
