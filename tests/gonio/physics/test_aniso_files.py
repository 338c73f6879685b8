"""An anisotropic table's NPZ file (issue 31): a bit-for-bit round trip, `gonio table info` of it, and the
isotropic readers (the commands' read_table) refusing it by name rather than misreading four axes as three."""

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
    # a command that reads isotropic tables says so in one line (compare, with a table beside it)
    write_npz(BRDFTable((6, 5, 10)), tmp_path / "i.npz")
    assert main(["compare", str(tmp_path / "a.npz"), "--reference", str(tmp_path / "i.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "anisotropic table" in err and "Traceback" not in err
    with pytest.raises(InputError, match="expected 'gonio-aniso-brdf-table'"):
        read_aniso_npz(tmp_path / "i.npz")


def test_an_anisotropic_file_whose_shape_is_damaged_is_refused_naming_the_shape(tmp_path, capsys):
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
        # table info: one line on stderr, nothing on stdout (its first line was printed before the read)
        assert main(["table", "info", str(tmp_path / "b.npz")]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1 and what.split()[0] in err


def _noisy(material, rng, shape=(8, 8, 6, 12), k=5, sigma=0.05):
    truth = AnisoTable.from_material(material, shape)
    idx = np.nonzero(above_horizon4(shape))
    f = truth.mean[idx]
    t = AnisoTable(shape, {"source": "simulated", "uncertainty": "propagated"})
    for _ in range(k):
        t.add(idx, f * (1 + sigma * rng.standard_normal(f.shape)), variances=(sigma * f) ** 2)
    return t


def test_table_info_describes_an_anisotropic_table_and_judges_its_isotropy(tmp_path, capsys):
    """The figures printed are the table's own (coverage by measure, samples, isotropy), and the verdict
    follows the p-value: an isotropic material's noisy table is consistent with isotropy, brushed GGX's not."""
    from gonio.physics.brdf.microfacet import GGX
    from gonio.physics.brdf.models import Fresnel, Microfacet

    gold = Fresnel("conductor", eta=np.array([0.18, 0.42, 1.37]), k=np.array([3.42, 2.35, 1.77]))
    rng = np.random.default_rng(9)
    for name, alphas, verdict in (("iso", (0.3, 0.3), "consistent with an isotropic material"),
                                  ("aniso", (0.1, 0.45), "anisotropic beyond its standard errors")):
        t = _noisy(Microfacet(GGX(*alphas), gold), rng)
        write_npz(t, tmp_path / f"{name}.npz")
        assert main(["table", "info", str(tmp_path / f"{name}.npz")]) == 0
        out = capsys.readouterr().out
        iso = t.isotropy()
        assert "anisotropic: 8 θh × 8 φh × 6 θd × 12 φd bins (4,608" in out
        assert f"samples: {int(t.count.sum()):,}" in out
        cov = t.coverage_weighted()
        assert f"R {100 * cov[0]:.2f} %, G {100 * cov[1]:.2f} %, B {100 * cov[2]:.2f} %" in out
        assert f"χ²/dof {iso['chi2_per_dof']:.3g} over {iso['rows']:,} rows" in out and verdict in out
