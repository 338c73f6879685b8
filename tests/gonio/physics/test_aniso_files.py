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
    # a command that reads isotropic tables says so in one line (the .bsdf export, isotropic in this version)
    write_npz(BRDFTable((6, 5, 10)), tmp_path / "i.npz")
    assert main(["export", str(tmp_path / "a.npz"), "--format", "rgl-bsdf", "-o", str(tmp_path / "a.bsdf")]) == 2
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


def test_an_anisotropic_csv_keeps_what_a_table_reports_and_the_isotropic_reader_refuses_it(tmp_path, capsys):
    """Means, standard errors and counts back exactly (repr floats), the resolution from line 1; fails with the φh
    column dropped or swapped with θd (bins moved), or an aniso file read as three axes."""
    from gonio.physics.table.csvfiles import read_aniso_csv
    from gonio.physics.table.formats import read_any_table, write_csv

    t = _table(np.random.default_rng(4))
    write_csv(t, tmp_path / "a.csv")
    r = read_any_table(tmp_path / "a.csv")
    assert type(r) is AnisoTable and r.shape == SHAPE
    np.testing.assert_array_equal(r.count, t.count)
    m = t.measured
    np.testing.assert_array_equal(r.mean[m], t.mean[m])
    np.testing.assert_allclose(r.std_error()[m], t.std_error()[m], rtol=1e-15)
    with pytest.raises(InputError, match="anisotropic table"):
        read_table(tmp_path / "a.csv")
    lines = (tmp_path / "a.csv").read_text().splitlines()
    row = lines[2].split(",")
    row[5] = repr(float(row[5]) + 45.0)  # φh of the next bin: the row does not fit its bin
    (tmp_path / "b.csv").write_text("\n".join(lines[:2] + [",".join(row)] + lines[3:]) + "\n")
    with pytest.raises(InputError, match="line 3: the angles"):
        read_aniso_csv(tmp_path / "b.csv")
    assert main(["table", "info", str(tmp_path / "a.csv")]) == 0
    assert "anisotropic: 6 θh × 8 φh × 5 θd × 10 φd" in capsys.readouterr().out


def test_the_average_over_a_4d_bin_is_the_isotropic_average_for_an_isotropic_material_and_a_quadrature_else():
    """from_material(samples=n): for an isotropic plastic the isotropic table's bin averages (bins.bin_values, its
    own code) at every φh; for brushed aluminium one bin's value against a plain Monte Carlo average over the bin by
    the pair measure. Fails with φh's nodes left out (the centre's φh) or the measure's sin θh dropped."""
    from gonio.base.tomlfile import read_toml
    from gonio.physics.brdf import load_material, resolve_material
    from gonio.physics.geometry import from_half_diff
    from gonio.physics.table.anisobins import bin_edges4
    from gonio.physics.table.bins import bin_values

    def mat(name):
        return load_material(read_toml(resolve_material(name), "material"), name=name)

    shape = (6, 5, 6, 8)
    a = AnisoTable.from_material(mat("plastic-beckmann"), shape, samples=3)
    iso = bin_values(mat("plastic-beckmann"), (6, 6, 8), samples=3)
    np.testing.assert_allclose(a.mean, np.broadcast_to(iso[:, None], a.mean.shape), rtol=1e-12, atol=1e-15)
    shape = (4, 4, 4, 4)
    b = AnisoTable.from_material(mat("brushed-aluminium"), shape, samples=6)
    eh, ep, ed, epd = bin_edges4(shape)
    i, l, j, k = 1, 1, 1, 2
    rng = np.random.default_rng(0)
    n = 400_000
    th = rng.uniform(eh[i], eh[i + 1], n)
    ph, td, pd = rng.uniform(ep[l], ep[l + 1], n), rng.uniform(ed[j], ed[j + 1], n), rng.uniform(epd[k], epd[k + 1], n)
    w = np.sin(th) * np.sin(td) * np.cos(td)
    f = mat("brushed-aluminium").eval(*from_half_diff(th, td, pd, ph))
    mc = (w[:, None] * f).sum(axis=0) / w.sum()
    np.testing.assert_allclose(b.mean[i, l, j, k], mc, rtol=0.01)
    centre = AnisoTable.from_material(mat("brushed-aluminium"), shape).mean[i, l, j, k]
    assert np.all(np.abs(centre / mc - 1) > 0.03)  # the bin is wide enough that its centre is not its average


def test_compare_reads_an_anisotropic_table_and_compares_it_in_4d(tmp_path, capsys):
    """An analytic 4D table against its own material: every bin compared, errors 0; against another material not.
    Fails where compare folds φh away (bins compared with the isotropic table's values)."""
    from gonio.base.tomlfile import read_toml
    from gonio.physics.brdf import load_material, resolve_material

    mat = load_material(read_toml(resolve_material("brushed-aluminium"), "material"), name="b")
    t = AnisoTable.from_material(mat, (5, 8, 5, 6))
    write_npz(t, tmp_path / "t.npz")
    assert main(["compare", str(tmp_path / "t.npz"), "--material", "brushed-aluminium", "--json",
                 str(tmp_path / "m.json")]) == 0
    out = capsys.readouterr().out
    assert "log error (Löw 2012): 0\n" in out and f"{int(above_horizon4((5, 8, 5, 6)).sum()):,} bins compared" in out
    assert main(["compare", str(tmp_path / "t.npz"), "--material", "gold-ggx"]) == 0
    assert "log error (Löw 2012): 0\n" not in capsys.readouterr().out
