"""Where a command reads and writes, checked before it starts the work (issue 30).

Every command that writes names each of its outputs here first, so that a path it
cannot write — a read-only or missing folder, a folder where a file goes, a file
where a folder goes, the input itself — is refused in one line naming the option and
the path, before an 11 s fit or a whole reduction is spent, and before any other
output has been written. One rule for every command:

* a file output's folder must exist (nothing makes it: a typo in a folder name is
  refused, not silently created); the file itself may exist and is then replaced;
* a folder output (``--out DIR``) may not exist yet: the command makes it, with its
  parents, under the nearest folder that does exist, which must be writable;
* an input file must exist and be a file, not a folder.

Writability is asked of the operating system (``os.access``), which also answers
for a read-only file system, the one case where it refuses root as well.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> output_file(d / "t.npz", "-o") == d / "t.npz"
True
>>> output_file(d / "missing" / "t.npz", "-o")
Traceback (most recent call last):
...
gonio.base.errors.InputError: ...missing/t.npz: -o: the folder ... does not exist; make it first or choose another output path
"""

from __future__ import annotations

import os
from pathlib import Path

from gonio.base.errors import InputError

__all__ = ["output_file", "output_folder", "input_file", "input_folder"]


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def _nearest_existing(p: Path) -> Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _same(a, b) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError):  # a symlink loop: not the same as anything we read
        return False


def output_file(path, option: str | None = None, *, inputs=(), suffixes: tuple[str, ...] | None = None) -> Path:
    """Check that ``path`` can be written as a file: not a folder, in a folder that exists and is
    writable, and none of ``inputs``. ``suffixes``: the extensions the command writes (refused otherwise).
    Returns the path. Raises :class:`InputError` naming ``option`` and the path."""
    p = Path(path)
    src = str(path)
    if not src:
        raise InputError("<empty path>", "an output needs a path", field=option)
    if p.is_dir():
        raise InputError(src, "is a folder; give the path of the file to write in it", field=option)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(src, f"the file written here ends in {' or '.join(suffixes)}", field=option)
    folder = p.parent
    if not folder.exists():
        raise InputError(src, f"the folder {str(folder)!r} does not exist; make it first or choose another "
                         "output path", field=option)
    if not folder.is_dir():
        raise InputError(src, f"{str(folder)!r} is a file, not a folder; choose another output path", field=option)
    if not _writable(folder):
        raise InputError(src, f"cannot be written: the folder {str(folder)!r} is not writable (or is on a "
                         "read-only file system); choose another output path", field=option)
    if p.exists() and not p.is_file():
        raise InputError(src, "is not a regular file; choose another output path", field=option)
    for i in inputs:
        if i is not None and _same(p, i):
            raise InputError(src, f"is the input {str(i)!r}; give a different output path", field=option)
    return p


def output_folder(path, option: str | None = None, *, inputs=()) -> Path:
    """Check that ``path`` can be written as a folder: an existing writable folder, or a path whose nearest
    existing ancestor is a writable folder (the command makes the rest); not one of ``inputs`` nor inside one
    of them. Returns the path."""
    p = Path(path)
    src = str(path)
    if not src:
        raise InputError("<empty path>", "an output folder needs a path", field=option)
    if p.exists() and not p.is_dir():
        raise InputError(src, f"is a file; {option or 'this option'} names a folder to write in", field=option)
    anc = _nearest_existing(p)
    if not anc.is_dir():
        raise InputError(src, f"{str(anc)!r} is a file, not a folder; choose another output folder", field=option)
    if not _writable(anc):
        raise InputError(src, f"cannot be written: the folder {str(anc)!r} is not writable (or is on a read-only "
                         "file system); choose another output folder", field=option)
    for i in inputs:
        if i is None:
            continue
        if _same(p, i) or (Path(i).is_dir() and Path(i).resolve() in p.resolve().parents):
            raise InputError(src, f"is (or lies in) the input {str(i)!r}; choose another output folder",
                             field=option)
    return p


def input_file(path, option: str | None = None, what: str = "file") -> Path:
    """Check that ``path`` is an existing file (not a folder). ``what`` names it in the message."""
    p = Path(path)
    src = str(path)
    if p.is_dir():
        raise InputError(src, f"is a folder; give the {what} file itself", field=option)
    if not p.exists():
        raise InputError(src, f"no such file (the {what} to read); check the path", field=option)
    return p


def input_folder(path, option: str | None = None, what: str = "folder") -> Path:
    """Check that ``path`` is an existing folder (a run, say), not a file."""
    p = Path(path)
    src = str(path)
    if not p.exists():
        raise InputError(src, f"no such {what}", field=option)
    if not p.is_dir():
        raise InputError(src, f"is a file; give the {what} (a folder)", field=option)
    return p
