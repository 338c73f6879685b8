"""The mode a new file gets: what ``open()`` would give it, 0666 less the
process's umask. ``tempfile.mkstemp`` creates 0600 files, so a file written
atomically through one would be unreadable to the colleagues a shared machine's
umask (typically 022 or 002) means to let read it."""

from __future__ import annotations

import os

__all__ = ["new_file_mode"]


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
    """0666 & ~umask."""
    return 0o666 & ~_umask()
