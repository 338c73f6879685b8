"""A serial relay board on a pseudo-terminal: it records every line and
answers each with one reply (``OK`` by default) — what drivers.relay meets."""

from __future__ import annotations

from simulator.pty_device import PtyDevice

__all__ = ["RelayEmulator"]


class RelayEmulator(PtyDevice):
    eol = b"\n"
    thread_name = "relay-emulator"

    def __init__(self, answer: str = "OK"):
        super().__init__()
        self.answer = answer
        self.lines: list[str] = []
        self._buf = b""

    def _feed(self, chunk: bytes) -> None:
        self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            self.lines.append(line.decode("ascii", "replace"))
            self._send(self.answer)
