"""A line-oriented serial link on pyserial's ``serial_for_url``.

One transport for every serial controller (GRBL, Newport SMC100, a relay):
device paths (``/dev/ttyUSB0``, ``COM3``), ``socket://host:port``,
``loop://`` (tests), ``spy://…`` (a traffic log of another URL) and
``hwgrep://VID:PID`` (find a port that moved after a USB drop) — pyserial's
URL handlers, not hand-written ones. Every read has a timeout; the
terminator is explicit per device; the raw bytes of the last exchange are in
every timeout or parse error, so a user sees what the controller really said;
real ports are opened exclusively (a second program on the same port fails
at once rather than interleaving lines).
"""

from __future__ import annotations

import time

from drivers.errors import Disconnected, DeviceTimeout

__all__ = ["SerialLink"]


def _io_errors() -> tuple:
    """What a port that went away raises: pyserial's exception, the OS's, and
    on POSIX termios's (pyserial's in_waiting asks an ioctl, whose failure is
    a termios.error, not an OSError)."""
    import serial

    errs = [serial.SerialException, OSError]
    try:
        import termios

        errs.append(termios.error)
    except ImportError:  # pragma: no cover - Windows has no termios
        pass
    return tuple(errs)


class SerialLink:
    """Lines over a serial URL. ``terminator``: what ends a line in both
    directions (GRBL: LF; SMC100: CR LF)."""

    def __init__(self, url: str, baudrate: int = 115200, terminator: bytes = b"\n", timeout_s: float = 1.0,
                 name: str = "serial"):
        self.url = str(url)
        self.baudrate = int(baudrate)
        self.terminator = bytes(terminator)
        self.timeout_s = float(timeout_s)
        self.name = name
        self._port = None
        self._pending = b""
        self.last_sent = b""
        self.last_received = b""

    # ------------------------------------------------------------ open / close
    def open(self) -> None:
        import serial

        kw = {"baudrate": self.baudrate, "timeout": 0.0, "write_timeout": self.timeout_s}
        try:
            try:
                self._port = serial.serial_for_url(self.url, exclusive=True, **kw)
            except (TypeError, ValueError):  # URL handlers (loop://, socket://) have no exclusive mode
                self._port = serial.serial_for_url(self.url, **kw)
        except (serial.SerialException, OSError) as e:
            raise Disconnected(self.name, f"cannot open {self.url}: {e} (is the controller plugged in, and no "
                               "other program using the port?)", "not connected") from None
        self._pending = b""

    @property
    def is_open(self) -> bool:
        return self._port is not None and bool(getattr(self._port, "is_open", True))

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            finally:
                self._port = None

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ I/O
    def _require_open(self):
        if self._port is None:
            raise Disconnected(self.name, f"{self.url} is not open", "not connected")
        return self._port

    def write(self, data: bytes) -> None:
        """Send raw bytes (a real-time command, or a line with its terminator)."""
        port = self._require_open()
        try:
            port.write(data)
            port.flush()
        except _io_errors() as e:
            self.close()
            raise Disconnected(self.name, f"the port went away while writing {data!r}: {e}",
                               "disconnected; position unknown") from None
        self.last_sent = bytes(data)
        self.last_received = b""

    def write_line(self, text: str) -> None:
        self.write(text.encode("ascii") + self.terminator)

    def read_line(self, timeout_s: float | None = None) -> str:
        """The next line, without its terminator. DeviceTimeout (with the bytes
        received so far) when none completes within ``timeout_s``."""
        port = self._require_open()
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        deadline = time.monotonic() + timeout
        while True:
            i = self._pending.find(self.terminator)
            if i >= 0:
                line, self._pending = self._pending[:i], self._pending[i + len(self.terminator):]
                self.last_received += line + self.terminator
                return line.decode("ascii", "replace").strip("\r\n")
            try:
                chunk = port.read(max(1, getattr(port, "in_waiting", 0) or 1))
            except _io_errors() as e:
                self.close()
                raise Disconnected(self.name, f"the port went away while reading (sent {self.last_sent!r}, "
                                   f"received {self.last_received + self._pending!r}): {e}",
                                   "disconnected; position unknown") from None
            if chunk:
                self._pending += chunk
                continue
            if time.monotonic() >= deadline:
                raise DeviceTimeout(self.name, f"no complete reply within {timeout:g} s (sent {self.last_sent!r}, "
                                    f"received {self.last_received + self._pending!r})", "waiting for a reply")
            time.sleep(0.001)  # a real port: wait for bytes (never reached in the tests, which time out at 0 s)

    def exchange(self, text: str, timeout_s: float | None = None) -> str:
        """Send a line and return the next line received."""
        self.write_line(text)
        return self.read_line(timeout_s)
