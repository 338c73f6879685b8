"""Table files: MERL ``.binary``, ``.npz`` and ``.csv``, chosen by extension.

MERL ``.binary`` (Matusik et al. 2003; facts in shared/reference/merl-format.md):
three little-endian int32 (90, 90, 180), then 3 × 1,458,000 little-endian
float64, all red, then all green, then all blue, φd fastest. Stored value =
BRDF / scale with scale = (1/1500, 1.15/1500, 1.66/1500); unmeasured bins are
negative (−1). The channel scales are not powers of two, so scaling is not
exactly invertible in float64: a table read from a ``.binary`` keeps the stored
values it came from and writes them back unchanged while it still holds
exactly the values read (docs/decisions/0004-merl-round-trip.md).

A filled layer (estimates for unmeasured bins, :class:`FilledLayer`) is kept
apart from the measurement in every format that can say so
(docs/decisions/0021-one-bin-convention.md): in ``.npz`` as the arrays
``filled_mean``, ``filled_mask`` and ``filled_method``; in a ``.binary``, which
has no place for a mask, the values go into the holes and the mask into the
side file ``OUT.binary.filled.npz`` with the SHA-256 of the ``.binary`` it
belongs to. The MERL reader takes a side file it finds beside the ``.binary``
(and refuses one that belongs to another file), so the filled bins read back
as filled, not measured; a ``.binary`` without its side file cannot tell.
A ``.csv`` holds the measured bins only.

``.npz``: every statistic (count, sum_w, sum_w2, mean, m2, var_num) and a JSON
metadata record; no object arrays, read with ``allow_pickle=False``.

``.csv``: one row per bin measured in at least one channel: indices, the
angles of the bin's centre in degrees (``theta_h_deg``, ``theta_d_deg``,
``phi_d_deg``: the angles a bin stands for), per-channel mean, standard error
and count; an unmeasured channel's fields are empty. Read back, a CSV table
keeps the means, standard errors and counts (not the weights or the scatter
apart). The first line, before the header, says the table's resolution
(``# gonio-brdf-table shape 9x9x18``: θh × θd × φd bins), because the rows
alone cannot: a CSV holds only the measured bins, so the largest index seen
need not be the last bin. The reader refuses a row whose indices fall outside
that shape or whose angle columns are not the centres of its bin in it (the
file and the line named). A file without the line (written before it
existed) has its resolution inferred from the rows' angle columns, which
each fix the bin count of their axis; where a row cannot (an axis with only
bin 0 in a first-version file, or rows that disagree) the file is refused
rather than read at a guessed resolution. Files of the first version (angle
columns ``theta_h, theta_d, phi_d`` in radians, the bins' start angles) are
read too: the reader takes the indices. The CSV code of both kinds (the
anisotropic one adds φh) lives in :mod:`gonio.physics.table.csvfiles`; its
names are this module's too.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.base.files import atomic_write
from gonio.physics.table.aniso import AnisoTable
# the CSV files of both kinds, and the one reader of a file's bytes (gonio.physics.table.csvfiles)
from gonio.physics.table.csvfiles import (CSV_HEADER, CSV_HEADER_V1, CSV_SHAPE_LINE, _read_bytes,
                                          is_aniso_csv_line, read_aniso_csv, read_csv, write_csv)
from gonio.physics.table.bins import MIN_TABLE_WEIGHT
from gonio.physics.table.bins import check_magnitude as _check_magnitude
from gonio.physics.table.core import MERL_SHAPE, BRDFTable, FilledLayer

__all__ = [
    "CSV_HEADER",
    "CSV_HEADER_V1",
    "CSV_SHAPE_LINE",
    "FORMATS",
    "MERL_SCALE",
    "filled_side_file",
    "npz_format",
    "read_csv",
    "read_any_table",
    "is_anisotropic_file",
    "read_aniso_npz",
    "read_merl",
    "read_npz",
    "read_table",
    "write_csv",
    "write_merl",
    "write_npz",
    "write_table",
]

MERL_SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
_MERL_N = int(np.prod(MERL_SHAPE))
_MERL_SIZE = 12 + 3 * _MERL_N * 8
NPZ_FORMAT = "gonio-brdf-table"
#: an anisotropic table's (gonio.physics.table.aniso): the same archive, four bin counts in ``shape``
ANISO_NPZ_FORMAT = "gonio-aniso-brdf-table"
NPZ_VERSION = 1
_STAT_FIELDS = BRDFTable.STATISTICS
FORMATS = {".binary": "merl", ".npz": "npz", ".csv": "csv", ".bsdf": "rgl-bsdf"}
SIDE_FORMAT = "gonio-filled-mask"


def format_of(path) -> str:
    """The format name of a table path, from its extension."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise InputError(str(path), f"unknown table format {ext or '(no extension)'!r}; expected one of: {', '.join(FORMATS)}")
    return FORMATS[ext]


# ----------------------------------------------------------------------- MERL
def filled_side_file(path) -> Path:
    """The side file that flags the filled bins of a MERL ``.binary``: ``PATH.filled.npz``."""
    return Path(str(path) + ".filled.npz")


def _read_side(path, stored: np.ndarray, data: bytes) -> np.ndarray | None:
    """The filled mask (MERL_SHAPE + (3,)) of the side file beside a .binary, or None without one."""
    side = filled_side_file(path)
    if not side.is_file():
        return None
    name = str(side)
    try:
        with np.load(io.BytesIO(_read_bytes(side)), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except InputError:
        raise
    except Exception as e:  # zipfile and numpy raise many kinds for a corrupt archive
        raise InputError(name, f"not a readable side file of {Path(path).name} ({type(e).__name__}: {e})") from None
    mask = arrays.get("filled_mask")
    if mask is None or mask.dtype != bool or mask.shape != MERL_SHAPE + (3,):
        raise InputError(name, f"not a filled-bin mask of a MERL table (needs a boolean filled_mask of shape "
                         f"{MERL_SHAPE + (3,)})")
    digest = arrays.get("binary_sha256")
    if digest is not None and str(digest[()]) != hashlib.sha256(data).hexdigest():
        raise InputError(name, f"belongs to another version of {Path(path).name} (its checksum differs): the .binary "
                         "was rewritten after it; delete the side file or export the table again")
    # A side file of the first version has no checksum: it must at least mark
    # only bins that hold values (a filled bin is never negative).
    marked = mask.reshape(-1, 3).T
    if (marked & (stored < 0)).any():
        raise InputError(name, f"marks bins as filled that {Path(path).name} holds as unmeasured: it belongs to "
                         "another file; delete it or export the table again")
    return mask


def read_merl(path) -> BRDFTable:
    """Read a MERL ``.binary`` table; negative values are unmeasured bins, and
    the bins its side file (:func:`filled_side_file`) flags are a filled layer."""
    data = _read_bytes(path)
    if len(data) < 12:
        raise InputError(str(path), f"truncated: {len(data)} bytes, too short for the 12-byte MERL header")
    dims = tuple(int(x) for x in np.frombuffer(data[:12], dtype="<i4"))
    if dims != MERL_SHAPE:
        raise InputError(
            str(path), f"header dimensions {dims}, expected {MERL_SHAPE} (n_theta_h, n_theta_d, n_phi_d) of a MERL table"
        )
    if len(data) != _MERL_SIZE:
        what = "truncated" if len(data) < _MERL_SIZE else "oversized"
        raise InputError(str(path), f"{what}: {len(data):,} bytes, expected {_MERL_SIZE:,} for a 90×90×180 MERL table")
    stored = np.frombuffer(data, dtype="<f8", offset=12).astype(np.float64).reshape(3, _MERL_N)
    bad = ~np.isfinite(stored)
    if bad.any():
        raise InputError(str(path), f"{int(bad.sum())} stored values are NaN or infinite; a MERL table holds finite numbers")
    _check_magnitude(str(path), stored, "holds values")
    filled = _read_side(path, stored, data)
    t = BRDFTable(MERL_SHAPE, {"source": f"merl:{Path(path).name}", "uncertainty": "unknown"})
    ok = stored >= 0
    values = np.where(ok, stored * MERL_SCALE[:, None], 0.0).T.reshape(MERL_SHAPE + (3,))
    meas = ok.T.reshape(MERL_SHAPE + (3,))
    if filled is not None:
        meas = meas & ~filled
        t.filled = FilledLayer(np.where(filled, values, 0.0), filled, "nearest")
    t.mean[...] = np.where(meas, values, 0.0)
    t.count[...] = meas
    t.sum_w[...] = meas
    t.sum_w2[...] = meas
    t._merl_stored = stored
    return t


def _merl_layers(table: BRDFTable) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(values, holds a value, measured, filled), each (3, N): the measured
    means and, in the holes, the filled layer's values."""
    mean = table.mean.reshape(-1, 3).T
    meas = table.measured.reshape(-1, 3).T
    fill = np.zeros_like(meas)
    vals = mean
    if table.filled is not None:
        fill = table.filled.mask.reshape(-1, 3).T & ~meas
        vals = np.where(fill, table.filled.values.reshape(-1, 3).T, mean)
    return vals, meas | fill, meas, fill


def _merl_body(table: BRDFTable) -> tuple[np.ndarray, int]:
    """Stored values (3, N) for a table, and the number of negative measured means written as 0."""
    if table.shape != MERL_SHAPE:
        raise InputError(
            "<table>", f"a MERL .binary holds a {MERL_SHAPE} table, this one is {table.shape}; write .npz or .csv instead"
        )
    vals, has, meas, _ = _merl_layers(table)
    src = table._merl_stored
    if src is not None:
        # Written back verbatim while the table holds exactly what was read.
        same = np.array_equal(has, src >= 0) and np.array_equal(np.where(has, vals, 0.0),
                                                                np.where(has, src * MERL_SCALE[:, None], 0.0))
        if same:
            return src, 0
    negative = meas & (vals < 0)
    # MERL reserves negative values for missing bins: a measured mean below 0
    # (noise around a zero BRDF) is written as 0 and counted, never as "missing".
    body = np.where(has, np.maximum(vals, 0.0) / MERL_SCALE[:, None], -1.0)
    return body, int(negative.sum())


def write_merl(table: BRDFTable, path) -> int:
    """Write a MERL ``.binary`` atomically; returns the number of negative means clipped to 0.

    A table with a filled layer: the filled values go into the holes and the
    mask into :func:`filled_side_file` with the ``.binary``'s SHA-256. A table
    without one removes a side file left from an earlier write of that path,
    which would otherwise flag bins of a file it no longer describes."""
    body, clipped = _merl_body(table)
    header = np.array(MERL_SHAPE, dtype="<i4").tobytes()
    payload = np.ascontiguousarray(body, dtype="<f8").tobytes()
    atomic_write(path, lambda f: (f.write(header), f.write(payload)))
    side = filled_side_file(path)
    _, _, _, fill = _merl_layers(table)
    if fill.any():
        buf = io.BytesIO()
        savez(
            buf,
            format=np.array(SIDE_FORMAT),
            version=np.array(1),
            binary=np.array(Path(path).name),
            binary_sha256=np.array(hashlib.sha256(header + payload).hexdigest()),
            method=np.array(table.filled.method),
            filled_mask=np.ascontiguousarray(fill.T.reshape(MERL_SHAPE + (3,))),
        )
        atomic_write(side, lambda f: f.write(buf.getvalue()))
    elif side.is_file():
        side.unlink()
    return clipped


# ------------------------------------------------------------------------ NPZ
#: zlib level of a table's arrays: level 1 writes a 90×90×180 table 2.8 times and reads it 4 times faster than
#: numpy's savez_compressed (level 6: 2.0 s → 0.7 s, 1.1 s → 0.3 s on the CI machine), for a file twice the size
#: (1.4 MB for 0.7 MB of a sparse table; a full one's floats hardly compress at any level). A table is written
#: at each adaptive round and live reduction step, where the rig waits on it (decision 0040).
NPZ_ZLIB_LEVEL = 1


def savez(buf, **arrays) -> None:
    """``np.savez_compressed`` at :data:`NPZ_ZLIB_LEVEL`: the same archive (``NAME.npy`` members, zip64),
    which ``np.load`` reads; no pickle."""
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=NPZ_ZLIB_LEVEL) as zf:
        for name, a in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)


def write_npz(table: BRDFTable | AnisoTable, path, extra: dict | None = None) -> int:
    """Write every statistic and the metadata; ``extra`` arrays (e.g. a flagged
    filled layer) are stored beside them under their own names. An anisotropic
    table is written as :data:`ANISO_NPZ_FORMAT` (read by :func:`read_aniso_npz`)."""
    arrays = {f: getattr(table, f) for f in _STAT_FIELDS}
    if table.filled is not None:
        fill = table.filled.mask & ~table.measured
        arrays.update(filled_mean=np.where(fill, table.filled.values, 0.0), filled_mask=fill,
                      filled_method=np.array(table.filled.method))
    for k in extra or {}:
        if k in arrays or k in ("format", "version", "shape", "metadata"):
            raise ValueError(f"extra array {k!r} would overwrite a table field")
    arrays.update(extra or {})
    meta = json.dumps(table.metadata, sort_keys=True)
    buf = io.BytesIO()
    savez(
        buf,
        format=np.array(ANISO_NPZ_FORMAT if isinstance(table, AnisoTable) else NPZ_FORMAT),
        version=np.array(NPZ_VERSION),
        shape=np.array(table.shape, dtype=np.int64),
        metadata=np.array(meta),
        **arrays,
    )
    atomic_write(path, lambda f: f.write(buf.getvalue()))
    return 0


def npz_format(path) -> str | None:
    """The ``format`` field of a gonio NPZ file, read alone (a MERL-size table need not be read to know its
    kind); None where the file is not a readable archive holding one (the reader says what is wrong)."""
    try:
        with zipfile.ZipFile(path) as z:
            with z.open("format.npy") as f:
                a = np.lib.format.read_array(f, allow_pickle=False)
        return str(a[()]) if a.dtype.kind == "U" and a.ndim == 0 else None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, zlib.error, EOFError):
        return None


def read_npz(path) -> BRDFTable:
    """An isotropic table's NPZ file; an anisotropic one is refused by name (the commands that read tables
    read isotropic ones: :func:`read_aniso_npz` reads it)."""
    return _read_npz(path, BRDFTable)


def read_aniso_npz(path) -> AnisoTable:
    """An anisotropic table's NPZ file (:data:`ANISO_NPZ_FORMAT`), checked as :func:`read_npz` checks one."""
    return _read_npz(path, AnisoTable)


def _read_npz(path, kind):
    data = _read_bytes(path)
    name = str(path)
    try:
        z = np.load(io.BytesIO(data), allow_pickle=False)
        files = set(z.files)
    except Exception as e:  # zipfile and numpy raise many kinds for a corrupt archive
        raise InputError(name, f"not a readable .npz archive ({type(e).__name__}: {e})") from None
    need = {"format", "version", "shape", "metadata", *_STAT_FIELDS}
    missing = sorted(need - files)
    if missing:
        raise InputError(name, f"not a gonio table: missing arrays {missing}")
    malformed = (ValueError, TypeError, json.JSONDecodeError, zipfile.BadZipFile, zlib.error, OSError, EOFError)
    try:
        fmt = str(z["format"][()])
    except malformed as e:
        raise InputError(name, f"malformed gonio table ({e})") from None
    # the kind first: an anisotropic table is refused before its arrays are decompressed
    want, axes = (ANISO_NPZ_FORMAT, 4) if kind is AnisoTable else (NPZ_FORMAT, 3)
    if fmt == ANISO_NPZ_FORMAT and kind is BRDFTable:
        raise InputError(name, "an anisotropic table (four bin axes): this command reads isotropic tables "
                         "(gonio table info reads it; read_aniso_npz in Python)", field="format")
    if fmt != want:
        raise InputError(name, f"format {fmt!r}, expected {want!r}", field="format")
    try:
        for key in ("version", "shape"):  # integers: int() of a complex or float array casts with a warning or not at all
            if z[key].dtype.kind not in "iu":
                raise ValueError(f"{key} holds {z[key].dtype} values, expected integers")
        version = int(z["version"][()])
        shape = tuple(int(x) for x in z["shape"])
        meta = json.loads(str(z["metadata"][()]))
        arrays = {f: z[f] for f in _STAT_FIELDS}
        layer = {k: z[k] for k in ("filled_mean", "filled_mask", "filled_method") if k in files}
    except malformed as e:
        # an archive whose index reads but one of whose members is damaged (its header or its compressed data)
        raise InputError(name, f"malformed gonio table ({e})") from None
    if version != NPZ_VERSION:
        raise InputError(name, f"version {version}, this gonio reads version {NPZ_VERSION}", field="version")
    words = {3: "three", 4: "four"}[axes]
    if len(shape) != axes or min(shape) < 1 or not isinstance(meta, dict):
        raise InputError(name, f"shape {shape} is not {words} positive bin counts", field="shape")
    # Every check on the arrays comes before the table is allocated: the stored
    # arrays must already have the stated shape, so a damaged ``shape`` (10^13
    # bins) is refused here rather than by a MemoryError.
    for f, a in arrays.items():
        if a.shape != shape + (3,):
            raise InputError(name, f"has shape {a.shape}, expected {shape + (3,)} (the table's shape field)", field=f)
        # Real numbers only: a complex or string array would be cast (and a
        # complex one lose its imaginary part) without a word.
        if a.dtype.kind not in "biuf":
            raise InputError(name, f"holds {a.dtype} values; a table statistic is a real number", field=f)
        if not np.all(np.isfinite(a)):
            raise InputError(name, "holds NaN or infinite values", field=f)
        _check_magnitude(name, a, "holds values", field=f)
    count = arrays["count"]
    # Counts are whole numbers of samples: a float count is refused unless
    # every value is an integer (an int64 cast would truncate 0.5 to 0 and
    # leave a bin that holds a mean and weights unmeasured).
    if count.dtype.kind == "f" and not (np.all(count == np.round(count)) and np.all(np.abs(count) < 2.0**53)):
        raise InputError(name, "holds counts that are not whole numbers", field="count")
    if (count < 0).any() or (arrays["sum_w"] < 0).any() or (arrays["m2"] < 0).any() or (arrays["var_num"] < 0).any():
        raise InputError(name, "negative counts, weights or variances", field="count")
    # A measured bin has a positive weight: its mean is a weighted average and
    # its standard error divides by the weight.
    if ((count > 0) & (arrays["sum_w"] <= 0)).any():
        n = int(((count > 0) & (arrays["sum_w"] <= 0)).sum())
        raise InputError(name, f"{n} bins have a count > 0 but a total weight 0: a measured bin has a positive weight",
                         field="sum_w")
    w, w2 = arrays["sum_w"].astype(np.float64), arrays["sum_w2"].astype(np.float64)
    if ((w > 0) & (w < MIN_TABLE_WEIGHT)).any():
        raise InputError(name, f"holds total weights between 0 and {MIN_TABLE_WEIGHT:g}: a standard error divides by "
                         "their square", field="sum_w")
    # Σw² ≤ (Σw)² for any non-negative weights (and any merge of such sums); the scatter error relies on it
    if (w2 > w * w * (1 + 1e-9) + MIN_TABLE_WEIGHT**2).any() or (w2 < 0).any():
        raise InputError(name, "holds a sum of squared weights above the squared sum of weights (or below 0): not the "
                         "sums of one set of non-negative weights", field="sum_w2")
    t = kind(shape, meta)
    for f, a in arrays.items():
        getattr(t, f)[...] = a
    if layer and kind is AnisoTable:
        raise InputError(name, "an anisotropic table with a filled layer: gonio writes none", field="filled_mask")
    if layer:
        mask, vals = layer.get("filled_mask"), layer.get("filled_mean")
        if mask is None or vals is None:
            raise InputError(name, "a filled layer needs both filled_mean and filled_mask", field="filled_mask")
        if mask.dtype != bool or mask.shape != shape + (3,) or vals.shape != shape + (3,) or vals.dtype.kind not in "biuf":
            raise InputError(name, f"the filled layer must be a boolean mask and real values of shape {shape + (3,)}",
                             field="filled_mask")
        if not np.all(np.isfinite(vals)):
            raise InputError(name, "holds NaN or infinite values", field="filled_mean")
        _check_magnitude(name, vals, "holds values", field="filled_mean")
        if (mask & t.measured).any():
            raise InputError(name, "marks measured bins as filled: a filled bin is one nothing was measured in",
                             field="filled_mask")
        method = str(layer["filled_method"][()]) if "filled_method" in layer else "nearest"
        t.filled = FilledLayer(vals, mask, method)
    return t


# ----------------------------------------------------------------- dispatch
def read_rgl_bsdf(path) -> BRDFTable:
    """An RGL ``.bsdf`` file (Mitsuba's and pbrt-v4's measured BSDFs) sampled at a MERL table's bin centres, as
    Mitsuba's ``measured`` plugin evaluates it (:mod:`gonio.physics.table.rgl`): a reference, not a
    measurement (no errors, one value per bin)."""
    from gonio.physics.table.rgl import read_bsdf

    _read_bytes(path)  # a missing file or a folder: the reader's one message
    try:
        return read_bsdf(path)
    except ValueError as e:
        raise InputError(str(path), str(e)) from None


def write_rgl_bsdf(table: BRDFTable, path) -> int:
    raise InputError(str(path), "a .bsdf is written by gonio export TABLE --format rgl-bsdf (its grid and how the "
                     "table's holes are filled are that command's options)")


_READERS = {"merl": read_merl, "npz": read_npz, "csv": read_csv, "rgl-bsdf": read_rgl_bsdf}
_WRITERS = {"merl": write_merl, "npz": write_npz, "csv": write_csv, "rgl-bsdf": write_rgl_bsdf}


def read_table(path) -> BRDFTable:
    """Read a table file, format by extension (.binary, .npz, .csv; .bsdf sampled at the bins' centres)."""
    return _READERS[format_of(path)](path)


def is_anisotropic_file(path) -> bool:
    """Whether a table file holds an anisotropic table (an NPZ of :data:`ANISO_NPZ_FORMAT`, a CSV whose first line
    is an anisotropic resolution line); False for every other file, readable or not (its reader says why)."""
    fmt = format_of(path)
    if fmt == "npz":
        return npz_format(path) == ANISO_NPZ_FORMAT
    if fmt == "csv":
        try:
            with open(path, "rb") as f:
                return is_aniso_csv_line(f.readline(200).decode("ascii", errors="replace"))
        except OSError:
            return False
    return False


def read_any_table(path) -> BRDFTable | AnisoTable:
    """Read a table file of either kind: an anisotropic NPZ or CSV as an :class:`AnisoTable`, any other as
    :func:`read_table` reads it (the commands that take both: ``table info``, ``compare``)."""
    if is_anisotropic_file(path):
        return read_aniso_npz(path) if format_of(path) == "npz" else read_aniso_csv(path)
    return read_table(path)


def write_table(table: BRDFTable, path) -> int:
    """Write a table, format by extension, atomically. Returns the number of
    values the format could not hold as they were (negative means in MERL)."""
    fmt = format_of(path)
    parent = Path(path).parent
    if not parent.is_dir():
        raise InputError(str(path), f"the folder {str(parent)!r} does not exist")
    try:
        return _WRITERS[fmt](table, path)
    except InputError as e:
        if e.source == "<table>":
            raise InputError(str(path), e.message) from None
        raise
