"""An anisotropic table's NPZ file (issue 31): a bit-for-bit round trip, and the isotropic readers (the commands'
read_table) refusing it by name rather than misreading four axes as three."""

import io
import zipfile

import numpy as np
import pytest

from gonio.base.errors import InputError
from gonio.cli.main import main
from gonio.physics.table import BRDFTable
from gonio.physics.table.aniso import AnisoTable
from gonio.physics.table.anisobins import above_horizon4
from gonio.physics.table.formats import read_aniso_npz, read_npz, read_table, savez, write_npz

SHAPE = (6, 8, 5, 10)


def _table(rng):
    t = AnisoTable(SHAPE, {"source": "test", "material": "brushed"})
    idx = np.nonzero(above_horizon4(SHAPE))
    for _ in range(3):
        keep = rng.random(idx[0].size) < 0.6
        sel = tuple(a[keep] for a in idx)
        t.add(sel, rng.uniform(0.1, 5.0, (keep.sum(), 3)), weights=rng.uniform(0.5, 2.0, (keep.sum(), 3)),
              variances=rng.uniform(0, 1e-2, (keep.sum(), 3)))
    return t


def test_an_anisotropic_table_comes_back_bit_for_bit(tmp_path):
    t = _table(np.random.default_rng(2))
    write_npz(t, tmp_path / "a.npz")
    r = read_aniso_npz(tmp_path / "a.npz")
    assert type(r) is AnisoTable and r.shape == SHAPE and r.metadata == t.metadata
    for f in AnisoTable.STATISTICS:
        assert np.array_equal(getattr(r, f), getattr(t, f)) and getattr(r, f).dtype == getattr(t, f).dtype, f
    assert r.isotropy() == t.isotropy()


def test_the_isotropic_readers_refuse_it_by_name_and_the_anisotropic_reader_refuses_an_isotropic_file(
        tmp_path, capsys):
    """Without the format check a reader of three axes would refuse the shape as damage (or, worse, a
    reader that reshaped would fold φh into θh); the command says what the file is."""
    write_npz(_table(np.random.default_rng(3)), tmp_path / "a.npz")
    for read in (read_npz, read_table):
        with pytest.raises(InputError, match="anisotropic table"):
            read(tmp_path / "a.npz")
    assert main(["table", "info", str(tmp_path / "a.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "anisotropic table" in err and "Traceback" not in err
    write_npz(BRDFTable((6, 5, 10)), tmp_path / "i.npz")
    with pytest.raises(InputError, match="expected 'gonio-aniso-brdf-table'"):
        read_aniso_npz(tmp_path / "i.npz")


def test_an_anisotropic_file_whose_shape_is_damaged_is_refused_naming_the_shape(tmp_path):
    t = _table(np.random.default_rng(4))
    write_npz(t, tmp_path / "a.npz")
    with zipfile.ZipFile(tmp_path / "a.npz") as z:
        arrays = {n[:-4]: np.load(io.BytesIO(z.read(n)), allow_pickle=False) for n in z.namelist()}
    for shape, what in (((6, 8, 50), "not four positive bin counts"), ((8, 6, 5, 10), "expected")):
        buf = io.BytesIO()
        savez(buf, **{**arrays, "shape": np.array(shape, dtype=np.int64)})
        (tmp_path / "b.npz").write_bytes(buf.getvalue())
        with pytest.raises(InputError, match=what):
            read_aniso_npz(tmp_path / "b.npz")
