"""An anisotropic table's CSV file (issue 31): the isotropic CSV's rows with the half vector's azimuth added.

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
from gonio.physics.table.bins import check_magnitude

__all__ = ["ANISO_CSV_HEADER", "ANISO_CSV_SHAPE_LINE", "is_aniso_csv_line", "read_aniso_csv", "write_aniso_csv"]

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
    from gonio.physics.table.aniso import AnisoTable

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
    cnt = a[:, 14:17].astype(np.int64)
    mean, se = a[:, 8:11], a[:, 11:14]
    has = cnt > 0
    ok = (cnt >= 0) & np.where(has, np.isfinite(mean) & np.isfinite(se) & (se >= 0), np.isnan(mean) & np.isnan(se))
    bad = ~ok.all(axis=1)
    if bad.any():
        raise InputError(name, f"line {line(bad)}: each channel needs a finite mean, a standard error >= 0 and a "
                         "count > 0, or none of them and count 0")
    check_magnitude(name, np.where(has, mean, 0.0), "line values (means)")
    check_magnitude(name, np.where(has, se, 0.0), "line values (standard errors)")
    ix = tuple(idx.T)
    w = cnt.astype(np.float64)
    t.count[ix] = cnt
    t.sum_w[ix] = w
    t.sum_w2[ix] = w
    t.mean[ix] = np.where(has, mean, 0.0)
    t.var_num[ix] = np.where(has, (se * w) ** 2, 0.0)
    return t
