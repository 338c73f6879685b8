"""Table files: MERL .binary byte for byte against a file written here from the
format description, .npz and .csv round trips, and every malformed file."""

import json
import struct
import zipfile

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.physics.brdf import GGX, Fresnel, Microfacet
from gonio.physics.table import MERL_SHAPE, BRDFTable, read_table, write_table
from gonio.physics.table.formats import read_csv, read_merl, read_npz

N = 90 * 90 * 180
SCALE = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)


def hand_written_merl(path, brdf, missing):
    """A MERL file from the format description alone: header of three LE int32,
    then all R, all G, all B as LE float64 of BRDF / scale, −1 where missing;
    flat index φd + 180 θd + 16200 θh."""
    with open(path, "wb") as f:
        f.write(struct.pack("<3i", 90, 90, 180))
        for c in range(3):
            stored = [(-1.0 if missing[n, c] else brdf[n, c] / SCALE[c]) for n in range(N)]
            f.write(struct.pack(f"<{N}d", *stored))
    return path.read_bytes()


@pytest.fixture(scope="module")
def merl_case(tmp_path_factory):
    rng = np.random.default_rng(7)
    brdf = rng.lognormal(-1.0, 2.0, (N, 3))
    missing = rng.random((N, 3)) < 0.05
    missing[::997] = True  # some bins missing in every channel
    path = tmp_path_factory.mktemp("merl") / "hand.binary"
    return path, hand_written_merl(path, brdf, missing), brdf, missing


def test_merl_reads_a_hand_written_file_identically(merl_case):
    path, data, brdf, missing = merl_case
    assert len(data) == 34_992_012
    t = read_merl(path)
    assert t.shape == MERL_SHAPE
    stored = np.frombuffer(data, "<f8", offset=12).reshape(3, N).T
    # the BRDF a reader gets is stored · scale, exactly
    expect = stored * np.array(SCALE)
    meas = t.measured.reshape(N, 3)
    assert np.array_equal(meas, ~missing)
    assert np.array_equal(t.mean.reshape(N, 3)[meas], expect[meas])
    # flat index: bin (i, j, k) is entry k + 180 j + 16200 i
    i, j, k = 37, 12, 101
    n = k + 180 * j + 16200 * i
    assert t.mean[i, j, k, 1] == stored[n, 1] * SCALE[1] or missing[n, 1]


def test_merl_writer_reproduces_the_hand_written_file(merl_case, tmp_path):
    path, data, brdf, missing = merl_case
    # from the table read from that file ...
    out = tmp_path / "again.binary"
    write_table(read_merl(path), out)
    assert out.read_bytes() == data
    # ... and from a table holding the BRDF values the file was made from
    t = BRDFTable()
    t.mean[...] = brdf.reshape(MERL_SHAPE + (3,))
    t.count[...] = ~missing.reshape(MERL_SHAPE + (3,))
    out2 = tmp_path / "fresh.binary"
    write_table(t, out2)
    assert out2.read_bytes() == data


def test_merl_after_a_change_is_written_from_the_values(merl_case, tmp_path):
    path, data, brdf, missing = merl_case
    t = read_merl(path)
    t.mean[0, 0, 0, 0] = 2.0
    t.count[0, 0, 0, 0] = 1
    out = tmp_path / "changed.binary"
    write_table(t, out)
    back = read_merl(out)
    assert back.mean[0, 0, 0, 0] == pytest.approx(2.0, rel=1e-15)
    np.testing.assert_allclose(back.mean[t.measured], t.mean[t.measured], rtol=4e-16)


def test_merl_negative_means_are_written_as_zero_and_counted(tmp_path):
    t = BRDFTable()
    t.count[...] = 1
    t.mean[...] = 0.5
    t.mean[3, 4, 5, 2] = -0.01
    out = tmp_path / "neg.binary"
    assert write_table(t, out) == 1
    back = read_merl(out)
    assert back.measured.all() and back.mean[3, 4, 5, 2] == 0.0


def _merl_bytes(dims=(90, 90, 180), n=N, value=0.5):
    return struct.pack("<3i", *dims) + np.full(3 * n, value, "<f8").tobytes()


@pytest.mark.parametrize(
    "data, words",
    [
        (_merl_bytes()[:-8], "truncated: 34,992,004 bytes, expected 34,992,012"),
        (_merl_bytes() + b"\0" * 8, "oversized"),
        (_merl_bytes()[:5], "too short for the 12-byte MERL header"),
        (_merl_bytes(dims=(180, 90, 90)), "header dimensions (180, 90, 90), expected (90, 90, 180)"),
        (_merl_bytes(value=np.nan), "NaN or infinite"),
        (b"", "too short"),
    ],
)
def test_malformed_merl_files(tmp_path, data, words):
    p = tmp_path / "bad.binary"
    p.write_bytes(data)
    with pytest.raises(InputError) as e:
        read_table(p)
    assert words in str(e.value) and str(p) in str(e.value)


def _measured_table(shape=(12, 10, 8)):
    m = Microfacet(GGX(0.3, 0.3), Fresnel("dielectric", eta=np.full(3, 1.5)))
    t = BRDFTable.from_material(m, shape, metadata={"material": {"name": "glass"}})
    rng = np.random.default_rng(3)
    t.add(tuple(rng.integers(0, s, 500) for s in shape), rng.normal(0.2, 0.05, (500, 3)), rng.uniform(0.5, 2, (500, 3)),
          rng.uniform(0, 1e-3, (500, 3)))
    t.count[0, 0, 0, 1] = 0  # one unmeasured channel of one bin
    t.sum_w[0, 0, 0, 1] = t.sum_w2[0, 0, 0, 1] = t.mean[0, 0, 0, 1] = t.m2[0, 0, 0, 1] = t.var_num[0, 0, 0, 1] = 0
    return t


def test_npz_round_trip_keeps_every_statistic(tmp_path):
    t = _measured_table()
    write_table(t, tmp_path / "t.npz")
    back = read_table(tmp_path / "t.npz")
    assert back.shape == t.shape and back.metadata == t.metadata
    for f in ("count", "sum_w", "sum_w2", "mean", "m2", "var_num"):
        assert np.array_equal(getattr(back, f), getattr(t, f)), f
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_csv_round_trip_keeps_means_errors_and_counts(tmp_path):
    t = _measured_table()
    write_table(t, tmp_path / "t.csv")
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "# gonio-brdf-table shape {}x{}x{}".format(*t.shape)  # the resolution, before the header
    lines = lines[1:]
    # the angle columns say their unit, and hold the bin's centre in it
    assert lines[0].startswith("i_theta_h,i_theta_d,i_phi_d,theta_h_deg,theta_d_deg,phi_d_deg,mean_r")
    assert len(lines) - 1 == int(np.any(t.measured, axis=-1).sum())
    first = lines[1].split(",")
    assert first[:3] == ["0", "0", "0"] and first[7] == "" and first[10] == "" and first[13] == "0"
    nh, nd, nphi = t.shape
    for line in lines[1::37]:
        f = line.split(",")
        i, j, k = (int(x) for x in f[:3])
        want = (((i + 0.5) / nh) ** 2 * 90.0, (j + 0.5) * 90.0 / nd, (k + 0.5) * 180.0 / nphi)
        np.testing.assert_allclose([float(x) for x in f[3:6]], want, rtol=1e-13)
    back = read_csv(tmp_path / "t.csv", shape=t.shape)
    assert np.array_equal(back.count, t.count)
    assert np.array_equal(back.mean, t.mean)  # 17 significant digits: exact
    np.testing.assert_allclose(back.std_error(), t.std_error(), rtol=1e-14)
    # a CSV of the first version (angles in radians, unnamed unit) still reads: the indices place the bins
    old = "i_theta_h,i_theta_d,i_phi_d,theta_h,theta_d,phi_d," + lines[0].split(",", 6)[6]
    (tmp_path / "v1.csv").write_text("\n".join([old] + lines[1:]) + "\n")
    assert np.array_equal(read_csv(tmp_path / "v1.csv", shape=t.shape).mean, t.mean)


@pytest.mark.parametrize(
    "text, words",
    [
        ("a,b,c\n", "header"),
        ("{h}\n0,0,0,0,0,0,1,1,1,0,0,0,1,1\n", "fields per line, expected 15"),
        ("{h}\n0,0,0,0,0,0,1,1,1,0,0,0,1,1,1\n0,0,1,0,0,0,1,1,1,0,0,0,1,1\n", "malformed CSV"),
        ("{h}\n0,0,x,0,0,0,1,1,1,0,0,0,1,1,1\n", "malformed CSV"),
        ("{h}\n0,0,0.5,0,0,0,1,1,1,0,0,0,1,1,1\n", "line 2: bin indices and counts must be integers"),
        ("{h}\n0,0,0,0,0,0,1,,1,0,0,0,1,1,1\n", "line 2: each channel"),
        ("{h}\n0,0,0,0,0,0,1,1,1,0,-1,0,1,1,1\n", "line 2: each channel"),
        ("{h}\n0,0,0,0,0,0,1,1,1,0,0,0,1,1,1\n0,0,0,0,0,0,1,1,1,0,0,0,1,1,1\n", "more than one line"),
        ("# gonio-brdf-table shape 90x90x180\n{h}\n95,0,0,0,0,0,1,1,1,0,0,0,1,1,1\n", "line 3: bin .* outside"),
    ],
)
def test_malformed_csv(tmp_path, text, words):
    from gonio.physics.table.formats import CSV_HEADER

    p = tmp_path / "bad.csv"
    p.write_text(text.format(h=CSV_HEADER))
    with pytest.raises(InputError, match=words):
        read_table(p)


def test_malformed_npz(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"not a zip file at all")
    with pytest.raises(InputError, match="not a readable .npz"):
        read_npz(p)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="missing arrays"):
        read_npz(tmp_path / "other.npz")
    # an object array (pickle) is refused, never unpickled
    t = _measured_table()
    write_table(t, tmp_path / "t.npz")
    with zipfile.ZipFile(tmp_path / "t.npz") as z:
        members = {n: z.read(n) for n in z.namelist()}
    import io

    buf = io.BytesIO()
    np.save(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    members["metadata.npy"] = buf.getvalue()
    with zipfile.ZipFile(tmp_path / "pickled.npz", "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(InputError, match="malformed"):
        read_npz(tmp_path / "pickled.npz")
    # wrong shape of one statistic
    z = dict(np.load(tmp_path / "t.npz", allow_pickle=False))
    z["m2"] = z["m2"][:-1]
    np.savez(tmp_path / "shape.npz", **z)
    with pytest.raises(InputError, match="m2: has shape"):
        read_npz(tmp_path / "shape.npz")
    z = dict(np.load(tmp_path / "t.npz", allow_pickle=False))
    z["metadata"] = np.array(json.dumps([1, 2]))
    np.savez(tmp_path / "meta.npz", **z)
    with pytest.raises(InputError):
        read_npz(tmp_path / "meta.npz")


def test_missing_files_and_unknown_formats(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_table(tmp_path / "none.binary")
    with pytest.raises(InputError, match="unknown table format '.txt'"):
        read_table(tmp_path / "x.txt")
    with pytest.raises(InputError, match="does not exist"):
        write_table(BRDFTable(), tmp_path / "no" / "dir" / "t.npz")


def test_merl_refuses_other_resolutions_and_writes_nothing(tmp_path):
    out = tmp_path / "small.binary"
    with pytest.raises(InputError, match=r"holds a \(90, 90, 180\) table"):
        write_table(BRDFTable((10, 10, 10)), out)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    out = tmp_path / "t.npz"
    out.write_bytes(b"old")

    def boom(*a, **k):
        raise OSError("disk full")

    # fail after the temporary file has been written, before the rename
    monkeypatch.setattr("gonio.base.files.os.fsync", boom)
    with pytest.raises(OSError):
        write_table(_measured_table(), out)
    assert out.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.npz"]
