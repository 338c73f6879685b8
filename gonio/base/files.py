"""Durable file writes and checksums (shared/reference/raw-and-hdr.md):
write to a temporary file in the same folder, flush, fsync, rename onto the
final name, fsync the folder — a crash leaves the old file or the new one,
never a torn one."""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "fsync_dir", "sha256_file", "new_file_mode"]


def _umask() -> int:
    try:  # Linux ≥ 4.7 says it without changing it
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass  # not Linux, or an older kernel: ask the only other way there is
    old = os.umask(0o022)
    os.umask(old)
    return old


def new_file_mode() -> int:
    """The mode ``open()`` gives a new file, 0666 less the umask: what a file
    written atomically gets too (``tempfile.mkstemp`` would leave it 0600,
    unreadable to the colleagues the umask means to let read it). The drivers
    have the same few lines (drivers.filemode): they import nothing of gonio."""
    return 0o666 & ~_umask()


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path, data: bytes | Callable) -> None:
    """Write ``data`` (bytes, or a function given the open binary file) to
    ``path`` atomically and durably; on any failure no temporary file is left
    and an existing ``path`` is untouched."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, new_file_mode())  # mkstemp makes it 0600: give it the mode open() would
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(folder)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
