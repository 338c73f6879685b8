"""A controller's state between commands: a small JSON file written
atomically (a temporary file in the same folder, flushed to disk, then
renamed over the old one, the folder flushed), so that a crash leaves the old state or the new,
never half of one.

The drivers are a layer of their own (they import nothing of gonio), so this
is their own few lines rather than gonio.base.files.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from drivers.filemode import new_file_mode

__all__ = ["read_state", "write_state"]


def read_state(path: Path) -> tuple[dict | None, str | None]:
    """(the state, None), (None, None) when there is no file, or (None, why)
    when the file cannot be read or is not a JSON object."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None, None
    except OSError as e:
        return None, f"cannot read {path}: {e.strerror or e}"
    try:
        doc = json.loads(text)
    except ValueError as e:
        return None, f"{path} is not JSON ({e})"
    if not isinstance(doc, dict):
        return None, f"{path} does not hold a JSON object"
    return doc, None


def write_state(path: Path, doc: dict) -> None:
    """Replace ``path`` with ``doc`` atomically; OSError on failure (the old
    file is then untouched)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, new_file_mode())  # mkstemp makes it 0600: give it the mode open() would
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)  # the rename itself made durable
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass  # already renamed or never written
        raise
