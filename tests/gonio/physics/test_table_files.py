"""Table files keep their resolution and refuse what is not a table (issue 15, items 10 and 11)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.physics.table import MERL_SHAPE, BRDFTable
from gonio.physics.table.formats import CSV_HEADER, read_csv, read_npz, read_table, write_table


def _table(shape, seed=0, frac=0.3):
    rng = np.random.default_rng(seed)
    t = BRDFTable(shape, {"source": "test"})
    meas = rng.random(shape + (3,)) < frac
    n = rng.integers(1, 9, size=shape + (3,))
    t.count[...] = np.where(meas, n, 0)
    t.sum_w[...] = t.count
    t.sum_w2[...] = t.count
    t.mean[...] = np.where(meas, rng.random(shape + (3,)), 0.0)
    t.var_num[...] = np.where(meas, rng.random(shape + (3,)) * 0.01, 0.0)
    return t


# ------------------------------------------------------------------ CSV (10)
@pytest.mark.parametrize("shape", [(9, 9, 18), MERL_SHAPE])
def test_csv_round_trip_keeps_the_resolution(tmp_path, shape):
    t = _table(shape, frac=0.3 if shape != MERL_SHAPE else 0.002)
    p = tmp_path / "t.csv"
    write_table(t, p)
    back = read_table(p)  # no shape given: the file says it
    assert back.shape == shape
    assert np.array_equal(back.count, t.count)
    assert np.array_equal(back.mean, t.mean)
    np.testing.assert_allclose(back.std_error(), t.std_error(), rtol=1e-14)


def _csv_lines(t):
    """Independent rows of a CSV without a resolution line (the writer before it had one)."""
    nh, nd, nphi = t.shape
    lines = [CSV_HEADER]
    for i, j, k in zip(*(a.tolist() for a in np.nonzero(t.measured.any(axis=-1)))):
        ang = (((i + 0.5) / nh) ** 2 * 90.0, (j + 0.5) * 90.0 / nd, (k + 0.5) * 180.0 / nphi)
        m, se, c = t.mean[i, j, k], t.std_error()[i, j, k], t.count[i, j, k]
        f = [str(i), str(j), str(k), *map(repr, ang)]
        f += ["" if c[ch] == 0 else repr(float(m[ch])) for ch in range(3)]
        f += ["" if c[ch] == 0 else repr(float(se[ch])) for ch in range(3)]
        f += [str(int(x)) for x in c]
        lines.append(",".join(f))
    return lines


def test_old_csv_without_the_line_is_read_at_its_own_resolution(tmp_path):
    t = _table((9, 9, 18))
    p = tmp_path / "old.csv"
    p.write_text("\n".join(_csv_lines(t)) + "\n")
    back = read_table(p)
    assert back.shape == (9, 9, 18)
    assert np.array_equal(back.mean, t.mean)


def test_old_first_version_csv_with_only_bin_zero_is_refused_not_guessed(tmp_path):
    # first version: radians, the bins' start angles; bin 0 starts at 0 at every resolution
    head = CSV_HEADER.replace("theta_h_deg,theta_d_deg,phi_d_deg", "theta_h,theta_d,phi_d")
    p = tmp_path / "v1.csv"
    p.write_text(head + "\n0,0,0,0.0,0.0,0.0,1.0,1.0,1.0,0.0,0.0,0.0,1,1,1\n")
    with pytest.raises(InputError, match="cannot tell") as e:
        read_table(p)
    assert "v1.csv" in str(e.value)


def test_old_csv_whose_rows_disagree_is_refused(tmp_path):
    t = _table((9, 9, 18))
    lines = _csv_lines(t)
    other = BRDFTable((10, 9, 18))
    other.count[9, 0, 0] = 1
    other.sum_w[9, 0, 0] = other.sum_w2[9, 0, 0] = 1.0
    lines += _csv_lines(other)[1:]  # one row of a table of 10 θh bins
    p = tmp_path / "mixed.csv"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="fit no single bin count"):
        read_table(p)


def test_csv_whose_rows_do_not_fit_its_stated_resolution_is_refused_with_the_line(tmp_path):
    t = _table((9, 9, 18))
    p = tmp_path / "t.csv"
    write_table(t, p)
    lines = p.read_text().splitlines()
    assert lines[0] == "# gonio-brdf-table shape 9x9x18"
    # the stated resolution edited to MERL's: the indices fit, the angles do not
    p.write_text("\n".join(["# gonio-brdf-table shape 90x90x180"] + lines[1:]) + "\n")
    with pytest.raises(InputError, match=r"line 3: .* do not fit") as e:
        read_table(p)
    assert str(p) in str(e.value)
    # an index beyond the stated resolution
    p.write_text("\n".join(["# gonio-brdf-table shape 4x9x18"] + lines[1:]) + "\n")
    with pytest.raises(InputError, match=r"line \d+: bin .* outside a \(4, 9, 18\) table"):
        read_table(p)
    # a caller's resolution that contradicts the file's
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="not the"):
        read_csv(p, shape=MERL_SHAPE)


@pytest.mark.parametrize("line", ["# gonio-brdf-table shape 9x9", "# something else",
                                  "# gonio-brdf-table shape 0x9x18", "# gonio-brdf-table shape 10000000000000x1x1"])
def test_csv_bad_resolution_line(tmp_path, line):
    p = tmp_path / "t.csv"
    p.write_text(line + "\n" + CSV_HEADER + "\n")
    with pytest.raises(InputError, match="line 1"):
        read_table(p)


# ------------------------------------------------------------------ NPZ (11)
def _npz(tmp_path, **change):
    t = _table((3, 3, 6))
    write_table(t, tmp_path / "t.npz")
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    p = tmp_path / "bad.npz"
    p.write_bytes(buf.getvalue())
    return t, p


def test_npz_huge_shape_is_refused_without_allocating(tmp_path):
    _, p = _npz(tmp_path, shape=np.array([10_000_000_000_000, 3, 6]))
    with pytest.raises(InputError, match="expected") as e:
        read_npz(p)
    assert "bad.npz" in str(e.value)


def test_npz_count_without_weight_is_refused(tmp_path):
    t = _table((3, 3, 6))
    _, p = _npz(tmp_path, sum_w=np.zeros_like(t.sum_w))
    with pytest.raises(InputError, match="weight"):
        read_npz(p)


def test_npz_float_counts_are_refused_not_truncated(tmp_path):
    t = _table((3, 3, 6))
    _, p = _npz(tmp_path, count=np.where(t.count > 0, 0.5, 0.0))
    with pytest.raises(InputError, match="whole numbers"):
        read_npz(p)
    # whole-number floats are counts still
    t2, p2 = _npz(tmp_path, count=t.count.astype(np.float64))
    assert np.array_equal(read_npz(p2).count, t2.count)


@pytest.mark.parametrize("field", ["mean", "count", "sum_w"])
def test_npz_complex_arrays_are_refused(tmp_path, field):
    t = _table((3, 3, 6))
    _, p = _npz(tmp_path, **{field: getattr(t, field).astype(np.complex128) + 1j})
    with pytest.raises(InputError, match="complex"):
        read_npz(p)


def test_npz_good_table_still_reads(tmp_path):
    t, p = _npz(tmp_path, metadata=np.array(json.dumps({"source": "x"})))
    back = read_npz(p)
    assert np.array_equal(back.count, t.count) and np.array_equal(back.mean, t.mean)
