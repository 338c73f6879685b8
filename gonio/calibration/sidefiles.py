"""The files a calibration keeps beside its document: one naming rule for
every kind (issue 14, decision 0020).

A calibration document ``OUT`` (e.g. ``cal/pose.json``, stem ``pose``) keeps

- ``<stem>.frames/``: every frame it captured (DNG; each with its sha256 in
  the document), and
- ``<stem>-scene.toml``: on a simulated rig, the scene it rendered (the rig's
  scene with the target — board, mirror or white reference — as its material),

both beside it. Every path a document records (its frames, its scene, the
calibrations it was made from, rejected images) is relative to the
document's own folder, so that the folder can be moved or copied whole;
:func:`resolve` reads one back.

Nothing is left behind by a refused calibration: the side files are written
into a staging folder ``.<name>.partial/`` beside ``OUT`` and moved onto
their names only when the document is written (:meth:`SideFiles.commit`); on
any error (or an interrupt) the staging folder is removed, and so are the
folders made for ``OUT``, so the output folder is exactly as it was.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Self

from gonio.base.files import atomic_write

__all__ = ["SideFiles", "relative_to_document", "resolve"]


def _abs(p) -> Path:
    return Path(os.path.abspath(p))


def relative_to_document(path, document) -> str:
    """``path`` as a document at ``document`` records it: relative to the
    document's folder (POSIX separators)."""
    return Path(os.path.relpath(_abs(path), _abs(document).parent)).as_posix()


def resolve(document, recorded) -> Path:
    """A path a calibration document recorded, as a path from here: relative
    to the document's folder (an absolute one, as older files wrote some, is
    kept)."""
    p = Path(str(recorded))
    return p if p.is_absolute() else Path(document).parent / p


class SideFiles:
    """Staging of a calibration's side files (a context manager)::

        with SideFiles(out) as side:
            write_dng(frame, side.frames / "spot-00.dng")   # staged
            ...                                              # an error here leaves nothing
            side.commit(doc)                                 # side files into place, then the document

    ``frames`` and ``scene`` are the staging paths to write to; :meth:`rel`
    gives the path a document records for any file (staged or not)."""

    def __init__(self, out):
        self.out = Path(out)
        self.folder = _abs(self.out).parent
        self.stem = self.out.stem
        self.root = self.folder / f".{self.out.name}.partial"
        self._made: list[Path] = []
        self._committed = False

    # names after commit
    @property
    def frames_name(self) -> str:
        return f"{self.stem}.frames"

    @property
    def scene_name(self) -> str:
        return f"{self.stem}-scene.toml"

    def __enter__(self) -> Self:
        p = self.folder
        while not p.exists():  # the folders this calibration makes for OUT, deepest first
            self._made.append(p)
            p = p.parent
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.root.exists():  # a crashed calibration's staging: nothing of it was committed
            shutil.rmtree(self.root)
        return self

    @property
    def frames(self) -> Path:
        """The staging folder for frames (made on first use)."""
        f = self.root / self.frames_name
        f.mkdir(parents=True, exist_ok=True)
        return f

    @property
    def scene(self) -> Path:
        """The staging path of the scene a simulated rig renders."""
        self.root.mkdir(parents=True, exist_ok=True)
        return self.root / self.scene_name

    def rel(self, path) -> str:
        """The path the document records for ``path``: a staged file by the
        name it will have beside the document, any other file relative to
        the document's folder."""
        p = _abs(path)
        if p.is_relative_to(self.root):
            return p.relative_to(self.root).as_posix()
        return relative_to_document(p, self.out)

    def commit(self, doc: dict) -> None:
        """Move the staged side files onto their names (replacing those of an
        earlier calibration to the same ``OUT``), then write the document
        atomically."""
        if self.root.exists():
            for staged in sorted(self.root.iterdir()):
                final = self.folder / staged.name
                old = self.root / f".old-{staged.name}"
                if final.is_dir() and not final.is_symlink():
                    os.replace(final, old)
                os.replace(staged, final)
                if old.exists():
                    shutil.rmtree(old)
            shutil.rmtree(self.root)
        atomic_write(self.out, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
        self._committed = True

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._committed:
            return
        shutil.rmtree(self.root, ignore_errors=True)
        for d in self._made:  # only if still empty: never a file someone else put there
            try:
                d.rmdir()
            except OSError:
                break
