"""Table CSV files, isotropic and anisotropic (moved out of :mod:`.formats`, which keeps their names).

The isotropic CSV: see :mod:`.formats` (its module docstring describes the rows). The anisotropic one (issue 31): the
isotropic CSV's rows with the half vector's azimuth added.

Line 1 states the resolution, ``# gonio-aniso-brdf-table shape NHxNPHxNDxNPD`` (bins of θh, φh, θd, φd); it is
required (an isotropic CSV's resolution may be inferred from its rows; a 4D one is never guessed). Line 2 is
the header :data:`ANISO_CSV_HEADER`; then one row per bin measured in at least one channel: the four bin
indices, the bin's centre angles in degrees (:func:`gonio.physics.table.anisobins.bin_angles4`), the mean, the
standard error and the sample count per channel, an unmeasured channel's fields empty. As for the isotropic
CSV, the file holds what a table reports (mean, error, count), not its scatter statistics: read back, each bin
is a table whose error is the one written (``uncertainty`` "propagated").
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from gonio.base.errors import InputError
from gonio.base.files import atomic_write
from gonio.physics.table.anisobins import bin_angles4, check_shape4
from gonio.physics.table.bins import MERL_SHAPE, bin_angles, check_magnitude
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.core import BRDFTable

__all__ = ["ANISO_CSV_HEADER", "ANISO_CSV_SHAPE_LINE", "CSV_HEADER", "CSV_HEADER_V1", "CSV_SHAPE_LINE",
           "is_aniso_csv_line", "read_aniso_csv", "read_csv", "write_aniso_csv", "write_csv"]

ANISO_CSV_SHAPE_LINE = "# gonio-aniso-brdf-table shape {}x{}x{}x{}"
_SHAPE_RE = re.compile(r"#\s*gonio-aniso-brdf-table\s+shape\s+(\d+)\s*x\s*(\d+)\s*x\s*(\d+)\s*x\s*(\d+)\s*$")
ANISO_CSV_HEADER = ("i_theta_h,i_phi_h,i_theta_d,i_phi_d,theta_h_deg,phi_h_deg,theta_d_deg,phi_d_deg,"
                    "mean_r,mean_g,mean_b,stderr_r,stderr_g,stderr_b,count_r,count_g,count_b")
_FIELDS = 17


def is_aniso_csv_line(line: str) -> bool:
    """Whether a CSV's first line is an anisotropic table's resolution line (the isotropic reader refuses it)."""
    return line.strip().startswith("# gonio-aniso-brdf-table")


def write_aniso_csv(table, path) -> int:
    """Write an :class:`gonio.physics.table.aniso.AnisoTable` as CSV (module docstring), atomically."""
    return write_rows(table, path, bin_angles4(table.shape), ANISO_CSV_SHAPE_LINE.format(*table.shape),
                      ANISO_CSV_HEADER)


def write_rows(table, path, centres, first_line: str, header: str) -> int:
    """A table's CSV of either kind, atomically: ``first_line``, ``header``, then per bin measured in some channel
    its indices, its centre angles (``centres``: one array of radians per bin axis, written in degrees), and per
    channel the mean, the standard error and the count (repr floats: the shortest that read back the same)."""
    meas = table.measured
    rows = np.nonzero(np.any(meas, axis=-1))
    m = meas[rows]
    mean = np.where(m, table.mean[rows], np.nan).T.tolist()
    se = np.where(m, table.std_error()[rows], np.nan).T.tolist()

    def floats(xs):  # "" for an unmeasured channel (x != x: NaN)
        return ["" if x != x else repr(x) for x in xs]

    cols = [list(map(str, ix.tolist())) for ix in rows]
    cols += [list(map(repr, np.degrees(c)[ix].tolist())) for c, ix in zip(centres, rows)]
    cols += [floats(c) for c in mean] + [floats(c) for c in se]
    cols += [list(map(str, c)) for c in table.count[rows].T.tolist()]
    text = "\n".join([first_line, header] + [",".join(r) for r in zip(*cols)]) + "\n"
    atomic_write(path, lambda f: f.write(text.encode("ascii")))
    return 0


def read_aniso_csv(path, text: str | None = None):
    """Read an anisotropic table's CSV (module docstring); every malformed line is refused by its number."""
    name = str(path)
    if text is None:
        try:
            text = Path(path).read_bytes().decode("ascii", errors="replace")
        except OSError as e:
            raise InputError(name, f"cannot be read ({e.strerror})") from None
    head, _, body = text.partition("\n")
    mm = _SHAPE_RE.match(head.strip())
    if mm is None:
        raise InputError(name, "line 1: not an anisotropic table's resolution line; expected '"
                         + ANISO_CSV_SHAPE_LINE.format("NH", "NPH", "ND", "NPD") + "'")
    try:
        shape = check_shape4(tuple(int(g) for g in mm.groups()))
    except InputError as e:
        raise InputError(name, f"line 1: {e.message}") from None
    head, _, body = body.partition("\n")
    if head.strip() != ANISO_CSV_HEADER:
        raise InputError(name, "not an anisotropic table CSV: line 2 must be the header " + ANISO_CSV_HEADER)
    src = {"source": f"csv:{Path(path).name}", "uncertainty": "propagated"}
    t = AnisoTable(shape, src)
    if not body.strip():
        return t
    while ",," in body:  # an empty field (an unmeasured channel) read as NaN, checked below
        body = body.replace(",,", ",nan,")
    try:
        a = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as e:
        raise InputError(name, f"malformed CSV: {e} (rows count from 0 after the header)") from None
    if a.shape[1] != _FIELDS:
        raise InputError(name, f"{a.shape[1]} fields per line, expected {_FIELDS}")

    def line(mask):
        return int(np.argmax(mask)) + 3  # the file's line number: the rows start on line 3

    ints = a[:, [0, 1, 2, 3, 14, 15, 16]]
    bad = ~np.all(np.isfinite(ints) & (ints == np.round(ints)) & (np.abs(ints) < 2.0**53), axis=1)
    if bad.any():
        raise InputError(name, f"line {line(bad)}: bin indices and counts must be integers")
    idx = a[:, :4].astype(np.int64)
    bad = ~np.all((idx >= 0) & (idx < np.array(shape)), axis=1)
    if bad.any():
        raise InputError(name, f"line {line(bad)}: bin {tuple(idx[bad][0].tolist())} outside a {shape} table")
    want = np.stack([np.degrees(c)[idx[:, n]] for n, c in enumerate(bin_angles4(shape))], axis=1)
    bad = ~np.all(np.abs(a[:, 4:8] - want) <= 1e-9 * np.maximum(np.abs(want), 1.0), axis=1)
    if bad.any():
        raise InputError(name, f"line {line(bad)}: the angles are not those of bin {tuple(idx[bad][0].tolist())} in "
                         f"a {shape} table: the rows do not fit its resolution")
    if len(np.unique(idx, axis=0)) != len(idx):
        raise InputError(name, "a bin appears on more than one line")
    cnt, mean, se, has = _channel_values(name, a[:, 14:17], a[:, 8:11], a[:, 11:14], line)
    return _rows_into(t, idx, cnt, mean, se, has)


def _channel_values(name, cnt, mean, se, line):
    """A CSV's count, mean and standard error columns checked (``line``: mask → the first bad row's line number):
    (counts, means, errors, measured) per row and channel."""
    cnt = cnt.astype(np.int64)
    has = cnt > 0
    ok = (cnt >= 0) & np.where(has, np.isfinite(mean) & np.isfinite(se) & (se >= 0), np.isnan(mean) & np.isnan(se))
    bad = ~ok.all(axis=1)
    if bad.any():
        raise InputError(name, f"line {line(bad)}: each channel needs a finite mean, a standard error >= 0 and a "
                         "count > 0, or none of them and count 0")
    check_magnitude(name, np.where(has, mean, 0.0), "line values (means)")
    check_magnitude(name, np.where(has, se, 0.0), "line values (standard errors)")
    return cnt, mean, se, has


def _rows_into(t, idx, cnt, mean, se, has):
    """The rows' bins (``idx``: one row per bin, a column per axis) into table ``t``, each a table of its count
    with the error written (weights 1 per sample: W = W2 = count, var_num = (se W)²). Returns ``t``."""
    ix = tuple(idx.T)
    w = cnt.astype(np.float64)
    t.count[ix] = cnt
    t.sum_w[ix] = w
    t.sum_w2[ix] = w
    t.mean[ix] = np.where(has, mean, 0.0)
    t.var_num[ix] = np.where(has, (se * w) ** 2, 0.0)
    return t


CSV_HEADER = (
    "i_theta_h,i_theta_d,i_phi_d,theta_h_deg,theta_d_deg,phi_d_deg,"
    "mean_r,mean_g,mean_b,stderr_r,stderr_g,stderr_b,count_r,count_g,count_b"
)
# The first version's header (angles in radians, the bins' start angles): still read.
CSV_HEADER_V1 = (
    "i_theta_h,i_theta_d,i_phi_d,theta_h,theta_d,phi_d,"
    "mean_r,mean_g,mean_b,stderr_r,stderr_g,stderr_b,count_r,count_g,count_b"
)

def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError(str(path), "no such file") from None
    except IsADirectoryError:
        raise InputError(str(path), "is a directory, not a table file") from None
    except OSError as e:
        raise InputError(str(path), f"cannot be read ({e.strerror})") from None


# ------------------------------------------------------------------------ the isotropic CSV
CSV_SHAPE_LINE = "# gonio-brdf-table shape {}x{}x{}"
_CSV_SHAPE_RE = re.compile(r"#\s*gonio-brdf-table\s+shape\s+(\d+)\s*x\s*(\d+)\s*x\s*(\d+)\s*$")
# Bins per axis a CSV may declare: beyond this a table of float64 statistics
# would not fit in memory (MERL's 90x90x180 is 1.5 M bins; 10^9 bins is 72 GB
# per statistic), so a larger number is a damaged line, not a table.
_CSV_MAX_BINS = 10**8


def write_csv(table: BRDFTable | AnisoTable, path) -> int:
    if isinstance(table, AnisoTable):  # its own rows and resolution line (write_aniso_csv)
        return write_aniso_csv(table, path)
    return write_rows(table, path, bin_angles(table.shape), CSV_SHAPE_LINE.format(*table.shape), CSV_HEADER)


def _csv_angles(idx: np.ndarray, shape, v1: bool) -> np.ndarray:
    """The angle columns (N, 3) a row of bin ``idx`` holds in a table of ``shape``:
    the bin centres in degrees, or (first version) the bins' start angles in radians."""
    n = np.asarray(shape, dtype=np.float64)
    x = idx + (0.0 if v1 else 0.5)
    th = (x[:, 0] / n[0]) ** 2 * 90.0
    td = x[:, 1] * 90.0 / n[1]
    pd = x[:, 2] * 180.0 / n[2]
    out = np.stack([th, td, pd], axis=1)
    return np.radians(out) if v1 else out


def _csv_infer_shape(name: str, idx: np.ndarray, ang: np.ndarray, v1: bool) -> tuple[int, int, int]:
    """The resolution of a CSV without a shape line, from its rows' angle columns.

    Each row's angle and index fix its axis' bin count (θh = ((i + o)/n)²·90°,
    θd = (j + o)·90°/n, φd = (k + o)·180°/n with o = ½ for centres, 0 for the
    first version's start angles). An axis no row fixes, or rows that fix
    different counts, leave the resolution ambiguous: refused, never guessed."""
    deg = np.degrees(ang) if v1 else ang
    off = 0.0 if v1 else 0.5
    x = idx + off
    with np.errstate(divide="ignore", invalid="ignore"):
        est = np.stack([x[:, 0] * np.sqrt(90.0 / deg[:, 0]), x[:, 1] * 90.0 / deg[:, 1],
                        x[:, 2] * 180.0 / deg[:, 2]], axis=1)
    informative = (x > 0) & (deg > 0) & np.isfinite(est)
    fix = "; add the line '" + CSV_SHAPE_LINE.format("NH", "ND", "NPHI") + "' before the header"
    shape = []
    for axis, label in enumerate(("theta_h", "theta_d", "phi_d")):
        e = est[informative[:, axis], axis]
        if e.size == 0:
            raise InputError(name, f"no resolution line and the rows cannot tell how many {label} bins the "
                             f"table has (every row is in bin 0 of that axis){fix}")
        n = np.round(e)
        if not np.all(np.abs(e - n) <= 1e-6 * n) or not np.all(n == n[0]) or n[0] < 1:
            raise InputError(name, f"no resolution line and the rows' {label} angles fit no single bin "
                             f"count{fix}")
        shape.append(int(n[0]))
    return tuple(shape)


def read_csv(path, shape=None) -> BRDFTable:
    """Read a gonio CSV table at the resolution its first line states.

    A file without that line has its resolution inferred from the rows where
    they fix it unambiguously, else it is refused (see the module docstring).
    ``shape``, where given, must agree with the file's line; for a file
    without one it is taken as the resolution."""
    name = str(path)
    text = _read_bytes(path).decode("ascii", errors="replace")
    head, _, body = text.partition("\n")
    if is_aniso_csv_line(head):  # refused by name, as an anisotropic NPZ is
        raise InputError(name, "an anisotropic table (four bin axes): this command reads isotropic tables (gonio "
                         "table info and gonio compare read it)")
    lineno = 1  # the file's line number of ``head``
    declared = None
    if head.lstrip().startswith("#"):
        mm = _CSV_SHAPE_RE.match(head.strip())
        if mm is None:
            raise InputError(name, "line 1: not a resolution line; expected '"
                             + CSV_SHAPE_LINE.format("NH", "ND", "NPHI") + "' (bins of theta_h, theta_d, phi_d)")
        declared = tuple(int(g) for g in mm.groups())
        if min(declared) < 1 or max(declared) > _CSV_MAX_BINS:
            raise InputError(name, f"line 1: resolution {declared} must be 1 to {_CSV_MAX_BINS:,} bins per axis")
        if shape is not None and tuple(int(n) for n in shape) != declared:
            raise InputError(name, f"line 1: the file holds a {declared} table, not the {tuple(shape)} asked for")
        head, _, body = body.partition("\n")
        lineno = 2
    first_row = lineno + 1  # the file's line number of the first data row
    if head.strip() not in (CSV_HEADER, CSV_HEADER_V1):
        raise InputError(name, f"not a gonio table CSV: line {lineno} must be the header " + CSV_HEADER)
    v1 = head.strip() == CSV_HEADER_V1
    src = {"source": f"csv:{Path(path).name}", "uncertainty": "propagated"}
    if not body.strip():
        if declared is None and shape is None:
            # a valid empty table (the header alone, as a table with no measured bin is written without a
            # resolution line): no bin holds a value, so no resolution can be wrong; MERL's, the format's
            # default, is taken and the metadata says so
            src["resolution"] = "not recorded (no resolution line, no rows): MERL's 90x90x180 taken"
            return BRDFTable(MERL_SHAPE, src)
        return BRDFTable(declared or tuple(shape), src)
    # An empty field (an unmeasured channel) becomes NaN for numpy's C parser;
    # a NaN where a value is required is caught by the checks below.
    while ",," in body:
        body = body.replace(",,", ",nan,")
    try:
        a = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as e:
        raise InputError(name, f"malformed CSV: {e} (rows count from 0 after the header)") from None
    if a.shape[1] != 15:
        raise InputError(name, f"{a.shape[1]} fields per line, expected 15")

    def first_bad(mask):
        return int(np.argmax(mask)) + first_row  # line number in the file

    ints = a[:, [0, 1, 2, 12, 13, 14]]
    # below 2**53 every integer is exact in float64 and fits an int64
    bad = ~np.all(np.isfinite(ints) & (ints == np.round(ints)) & (np.abs(ints) < 2.0**53), axis=1)
    if bad.any():
        raise InputError(name, f"line {first_bad(bad)}: bin indices and counts must be integers")
    idx = a[:, :3].astype(np.int64)
    ang = a[:, 3:6]
    bad = ~np.all(np.isfinite(ang), axis=1)
    if bad.any():
        raise InputError(name, f"line {first_bad(bad)}: the angle columns must be numbers")
    if (idx < 0).any():
        bad = (idx < 0).any(axis=1)
        raise InputError(name, f"line {first_bad(bad)}: bin indices must be >= 0")
    cnt, mean, se, has = _channel_values(name, a[:, 12:15], a[:, 6:9], a[:, 9:12], first_bad)
    if len(np.unique(idx, axis=0)) != len(idx):
        raise InputError(name, "a bin appears on more than one line")
    if declared is not None:
        res = declared
    elif shape is not None:
        res = tuple(int(n) for n in shape)
    else:
        res = _csv_infer_shape(name, idx, ang, v1)
    nh, nd, nphi = res
    bad = ~(idx < np.array([nh, nd, nphi])).all(axis=1)
    if bad.any():
        n = int(np.argmax(bad))
        raise InputError(name, f"line {n + first_row}: bin {tuple(idx[n].tolist())} outside a {res} table")
    # The angle columns must be the ones of the row's bin at this resolution:
    # a row that fits the indices but not the angles belongs to another table.
    # (A first-version file read at a resolution the caller gives is placed by
    # its indices alone, as it always was.)
    want = _csv_angles(idx, res, v1)
    bad = (declared is not None or shape is None or not v1) & ~np.all(np.abs(ang - want) <= 1e-9 * np.maximum(np.abs(want), 1.0), axis=1)
    if bad.any():
        n = int(np.argmax(bad))
        raise InputError(name, f"line {n + first_row}: angles {tuple(ang[n].tolist())} are not those of bin "
                         f"{tuple(idx[n].tolist())} in a {res} table: the rows do not fit its resolution")
    return _rows_into(BRDFTable(res, src), idx, cnt, mean, se, has)


