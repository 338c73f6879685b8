"""The pseudo-terminal plumbing the firmware emulators share: a device node a
driver opens like a serial port, a thread that feeds the bytes received to
the emulator, and the faults of a serial line (no replies, a garbled reply,
the cable pulled)."""

from __future__ import annotations

import os
import select
import threading
import tty

__all__ = ["PtyDevice"]


class PtyDevice:
    """Subclasses implement :meth:`_feed` (bytes received, under the lock)
    and send with :meth:`_send`; ``eol`` ends every line sent."""

    eol = b"\r\n"
    thread_name = "pty-device"

    def __init__(self):
        self._master = self._slave = None
        self._thread = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._mute = False
        self._garble = 0

    @property
    def port(self) -> str:
        """The device node a driver opens."""
        return os.ttyname(self._slave)

    def start(self):
        self._master, self._slave = os.openpty()
        # raw at once, as a serial line is: a terminal in its default cooked mode
        # would echo the device's own output back to it and translate line ends
        tty.setraw(self._slave)
        self._on_start()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def _on_start(self) -> None:  # noqa: B027 - optional hook
        """What the device prints at power-up (before a driver opens the port)."""

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass  # already closed (unplugged)
        self._master = self._slave = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ faults
    def mute(self) -> None:
        """Stop answering (a hung controller)."""
        self._mute = True

    def garble_next(self, n: int = 1) -> None:
        """Corrupt the next ``n`` replies (noise on the line)."""
        self._garble = int(n)

    def unplug(self) -> None:
        """The USB cable is pulled: the port goes away under the driver."""
        self._stop.set()
        fd, self._master = self._master, None
        if fd is not None:
            os.close(fd)

    # ------------------------------------------------------------ I/O
    def _send(self, text: str) -> None:
        if self._master is None or self._mute:
            return
        data = text.encode() + self.eol
        if self._garble:
            self._garble -= 1
            data = b"\xff\xfe" + data[len(data) // 2 :]  # the line's start lost in noise
        try:
            os.write(self._master, data)
        except OSError:
            pass  # the driver's side has gone: a device talking to no one

    def _feed(self, chunk: bytes) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        while not self._stop.is_set():
            fd = self._master
            if fd is None:
                return
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
                if not ready:
                    continue
                chunk = os.read(fd, 1024)
            except OSError:
                return
            with self._lock:
                self._feed(chunk)
