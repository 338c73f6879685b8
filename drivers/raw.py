"""Raw files: frames to DNG (PiDNG) and any raw file LibRaw reads back to a Frame.

One decoding path for everything: a simulated frame written here as DNG and a
real camera's CR2/NEF/ARW/DNG are both read by :func:`read_raw` through rawpy
(LibRaw), which returns the visible CFA data, its pattern, the black level per
CFA site and the white level. Facts that bite (shared/reference/raw-and-hdr.md):
``raw_image_visible`` is a view that dies with the RawPy object, so it is
copied; ``postprocess`` rescales, so it is never used.

gonio's own metadata (exposure and gain exactly, rig clock, axis positions,
capture info) travels in the DNG's ImageDescription tag as JSON, prefixed by
``gonio-frame:``; a raw file without it gets its exposure from LibRaw and
empty positions.
"""

from __future__ import annotations

import json
import os
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np

from drivers.filemode import new_file_mode
from drivers.frame import CFA_PATTERNS, Frame

__all__ = ["write_dng", "read_raw", "MAGIC"]

MAGIC = "gonio-frame:"
_CFA_CODES = {0: "R", 1: "G", 2: "B", 3: "G"}


def _rational(x: float, max_den: int = 1_000_000) -> list[int]:
    f = Fraction(x).limit_denominator(max_den)
    return [f.numerator, f.denominator]


def write_dng(frame: Frame, path: str | os.PathLike) -> Path:
    """Write ``frame`` as an uncompressed DNG atomically (temporary file,
    fsync, rename, fsync of the folder); returns the path written."""
    from pidng.core import RAW2DNG, DNGTags, Tag
    from pidng.defs import CalibrationIlluminant, CFAPattern, DNGVersion, Orientation, PhotometricInterpretation

    path = Path(path)
    h, w = frame.raw.shape
    t = DNGTags()
    t.set(Tag.ImageWidth, w)
    t.set(Tag.ImageLength, h)
    # PiDNG writes the image as one tile; TileWidth/TileLength describe it.
    t.set(Tag.TileWidth, w)
    t.set(Tag.TileLength, h)
    t.set(Tag.Orientation, Orientation.Horizontal)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.BitsPerSample, 16)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, getattr(CFAPattern, frame.cfa_pattern))
    t.set(Tag.BlackLevelRepeatDim, [2, 2])
    t.set(Tag.BlackLevel, [int(round(x)) for x in frame.black_level.reshape(-1)])
    t.set(Tag.WhiteLevel, int(frame.white_level))
    t.set(Tag.ColorMatrix1, [[1, 1], [0, 1], [0, 1], [0, 1], [1, 1], [0, 1], [0, 1], [0, 1], [1, 1]])
    t.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    t.set(Tag.AsShotNeutral, [[1, 1], [1, 1], [1, 1]])
    t.set(Tag.ExposureTime, [_rational(frame.exposure_s)])
    t.set(Tag.DNGVersion, DNGVersion.V1_4)
    t.set(Tag.DNGBackwardVersion, DNGVersion.V1_2)
    t.set(Tag.Make, "gonio")
    t.set(Tag.Model, frame.camera)
    meta = {
        "exposure_s": frame.exposure_s,
        "gain": frame.gain,
        "rig_time_s": frame.rig_time_s,
        "wall_time": frame.wall_time,
        "positions": frame.positions,
        "camera": frame.camera,
        "info": frame.info,
    }
    t.set(Tag.ImageDescription, MAGIC + json.dumps(meta, sort_keys=True))
    # The recipe of gonio.base.files.atomic_write, which drivers may not import.
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.stem}.", suffix=".dng")
    os.fchmod(fd, new_file_mode())  # mkstemp makes it 0600: give it the mode open() would
    os.close(fd)
    try:
        conv = RAW2DNG()
        conv.options(t, path="", compress=False)
        conv.convert(np.ascontiguousarray(frame.raw), filename=tmp[: -len(".dng")])
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


#: file suffixes of the raw formats gonio looks for in a folder (LibRaw reads more)
RAW_SUFFIXES = frozenset({".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".pef", ".srw", ".iiq",
                          ".3fr"})


def read_raw(path: str | os.PathLike) -> Frame:
    """A Frame from any raw file LibRaw reads (DNG, CR2, NEF, ARW, …).

    Raises ``ValueError`` naming the file when LibRaw cannot read it or the
    CFA is not a 2×2 Bayer pattern.
    """
    import rawpy

    path = Path(path)
    try:
        with rawpy.imread(str(path)) as r:
            raw = np.array(r.raw_image_visible, dtype=np.uint16, copy=True)
            pattern = np.array(r.raw_pattern)
            desc = r.color_desc.decode("ascii", "replace")
            black_per_channel = list(r.black_level_per_channel)
            white = int(r.white_level)
            shutter = float(getattr(getattr(r, "other", None), "shutter_speed", 0.0) or 0.0)
    except (rawpy.LibRawError, OSError) as e:
        raise ValueError(f"{path}: not a raw file LibRaw can read ({type(e).__name__}: {e})") from None
    if pattern.shape != (2, 2):
        raise ValueError(f"{path}: CFA pattern of shape {pattern.shape}; gonio reads 2×2 Bayer sensors")
    letters = "".join(desc[int(c)] if int(c) < len(desc) else "?" for c in pattern.reshape(-1))
    if letters not in CFA_PATTERNS:
        raise ValueError(f"{path}: CFA pattern {letters!r} is not a Bayer pattern gonio knows")
    black = np.array([black_per_channel[int(c)] for c in pattern.reshape(-1)], dtype=np.float64).reshape(2, 2)
    meta = _gonio_metadata(path)
    return Frame(
        raw=raw,
        exposure_s=float(meta.get("exposure_s", shutter)) if (meta or shutter > 0) else 1.0,
        gain=float(meta.get("gain", 1.0)),
        cfa_pattern=letters,
        black_level=black,
        white_level=white,
        rig_time_s=float(meta.get("rig_time_s", 0.0)),
        wall_time=float(meta.get("wall_time", path.stat().st_mtime)),
        positions={k: float(v) for k, v in meta.get("positions", {}).items()},
        camera=str(meta.get("camera", "camera")),
        info=dict(meta.get("info", {})),
    )


def _gonio_metadata(path: Path) -> dict:
    """gonio's JSON record from the ImageDescription tag (270) of a TIFF/DNG's
    first directory, if it is there; {} for any other raw file."""
    import struct

    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) < 8 or head[:2] not in (b"II", b"MM"):
            return {}
        end = "<" if head[:2] == b"II" else ">"
        if struct.unpack(end + "H", head[2:4])[0] != 42:
            return {}
        f.seek(struct.unpack(end + "I", head[4:8])[0])
        raw_n = f.read(2)
        if len(raw_n) < 2:
            return {}
        entries = f.read(12 * struct.unpack(end + "H", raw_n)[0])
        for k in range(0, len(entries) - 11, 12):
            tag, typ, count, value = struct.unpack(end + "HHII", entries[k : k + 12])
            if tag == 270 and typ == 2:
                if count <= 4:
                    text = entries[k + 8 : k + 8 + count]
                else:
                    f.seek(value)
                    text = f.read(count)
                text = text.rstrip(b"\0").decode("utf-8", "replace")
                if text.startswith(MAGIC):
                    try:
                        return json.loads(text[len(MAGIC) :])
                    except ValueError:
                        return {}
    return {}
