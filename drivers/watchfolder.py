"""A watch-folder camera: any vendor software that saves raw files into a
folder (issue 8).

``capture`` optionally asks the vendor software to shoot (``trigger``: a
command as an argument list, with ``{exposure}`` and ``{gain}`` filled in, run
without a shell; or a Python callable), then waits for a raw file newer than
the request to appear and to be complete — its size unchanged over one poll
and LibRaw able to read it — and decodes it through the same path as every
other raw file (drivers.raw.read_raw). A file that never completes, or no
file at all, is a clear CaptureError naming the folder or the file, after
``timeout_s`` on the rig clock. The Camera contract then checks the frame's
shape, CFA, levels and the exposure it reports against the request.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from drivers.clock import Clock
from drivers.devices import RawFileCamera
from drivers.errors import CaptureError, ConfigurationError
from drivers.frame import Frame
from drivers.raw import RAW_SUFFIXES, read_raw

__all__ = ["WatchFolderCamera"]


class WatchFolderCamera(RawFileCamera):
    def __init__(self, folder, *, trigger=None, timeout_s: float = 30.0, poll_s: float = 0.1,
                 clock: Clock | None = None, name: str = "camera", **camera_kw):
        super().__init__(name, clock=clock, **camera_kw)
        self.folder = Path(folder)
        self.trigger = trigger
        self.timeout_s = float(timeout_s)
        self.poll_s = float(poll_s)
        self._seen: set[str] = set()

    def _do_connect(self) -> None:
        if not self.folder.is_dir():
            raise ConfigurationError(self.name, f"the watch folder {self.folder} does not exist (create it, or point "
                                     "the vendor software and the rig file at the same folder)")
        self._seen = {p.name for p in self.folder.iterdir()}  # what was there before is not a new frame

    def _new_files(self) -> list[Path]:
        return sorted((p for p in self.folder.iterdir()
                       if p.suffix.lower() in RAW_SUFFIXES and p.name not in self._seen),
                      key=lambda p: p.stat().st_mtime_ns)

    def _fire(self, exposure_s: float, gain: float) -> None:
        if self.trigger is None:
            return
        if callable(self.trigger):
            self.trigger(exposure_s, gain)
            return
        args = [str(a).format(exposure=exposure_s, gain=gain) for a in self.trigger]
        try:
            done = subprocess.run(args, capture_output=True, text=True, timeout=self.timeout_s)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise CaptureError(self.name, f"the trigger command {args[0]!r} failed: {e}", "idle, no frame") from None
        if done.returncode != 0:
            raise CaptureError(self.name, f"the trigger command exited {done.returncode}: "
                               f"{(done.stderr or done.stdout).strip()[:200]}", "idle, no frame")

    def _shoot(self, exposure_s: float, gain: float, info: dict) -> Frame:
        self._fire(exposure_s, gain)
        deadline = self.clock.now() + self.timeout_s
        sizes: dict[str, int] = {}
        last_error = ""
        while True:
            for p in self._new_files():
                size = p.stat().st_size
                if sizes.get(p.name) == size and size > 0:
                    try:
                        frame = read_raw(p)
                    except ValueError as e:
                        last_error = f"{p.name}: {e}"
                    else:
                        self._seen.add(p.name)
                        frame.info.update(info, source_file=str(p))
                        return frame
                sizes[p.name] = size
            if self.clock.now() >= deadline:
                if sizes:
                    raise CaptureError(self.name, f"the new file in {self.folder} never became a readable raw "
                                       f"file within {self.timeout_s:g} s ({last_error or 'still growing'})",
                                       "idle, no frame")
                raise CaptureError(self.name, f"no new raw file appeared in {self.folder} within {self.timeout_s:g} s "
                                   "(is the vendor software saving there, and shooting?)", "idle, no frame")
            self.clock.sleep(self.poll_s)
