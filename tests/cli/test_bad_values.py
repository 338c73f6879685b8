"""Sizes bounded before anything is allocated, numbers that make no sense, options that do nothing for the
chosen format, and damage the new modes accepted (issue 30, items 3–6 and 8a): each refused in one line
naming the option or the file, exit 2, nothing written, before the work."""

from __future__ import annotations

import json
import shutil

import pytest

from gonio.cli.main import main
from tests.helpers import GONIO4_320

pytestmark = pytest.mark.timeout(60)


def listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def refused(capsys, argv, *words):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage error (one line: gonio.cli.main._Parser)
        code = e.code
    out, err = capsys.readouterr()
    assert code == 2, (argv, out, err)
    assert err.count("\n") == 1 and err.startswith("gonio") and ": error: " in err and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("values")
    assert main(["table", "analytic", "-m", "gold-ggx", "--resolution", "8,8,16", "-o", str(d / "t.npz")]) == 0
    assert main(["plan", "--rig", GONIO4_320, "--stride", "45,45,90", "-o", str(d / "p.json")]) == 0
    assert main(["calibrate", "white-reference", "--rig", GONIO4_320, "-o", str(d / "w.json")]) == 0
    assert main(["acquire", "--rig", GONIO4_320, "--plan", str(d / "p.json"), "--out", str(d / "run"),
                 "--calibration", str(d / "w.json"), "--quiet"]) == 0
    return d


# ------------------------------------------------------------------ item 3: sizes
def test_a_table_resolution_beyond_the_limit_is_refused_before_allocating(tmp_path, capsys):
    """100000,100000,100000 asked numpy for 10^15 bins (MemoryError); the limit is named."""
    err = refused(capsys, ["table", "analytic", "-m", "gold-ggx", "--resolution", "100000,100000,100000", "-o",
                           tmp_path / "t.npz"], "--resolution", "1,000,000,000,000,000 bins", "33,554,432")
    assert "MemoryError" not in err and list(tmp_path.iterdir()) == []


def test_the_table_limit_holds_for_every_table_maker():
    """The limit is the table's own (a CSV's declared resolution, a table made in code), not only the CLI's."""
    from gonio.base.errors import InputError
    from gonio.physics.table import MAX_TABLE_BINS, BRDFTable

    with pytest.raises(InputError, match="a table holds at most"):
        BRDFTable((MAX_TABLE_BINS, 1, 2))
    assert BRDFTable((4, 4, 8)).count.shape == (4, 4, 8, 3)


def test_a_csv_declaring_a_huge_resolution_is_refused(tmp_path, capsys):
    p = tmp_path / "big.csv"
    from gonio.physics.table.formats import CSV_HEADER, CSV_SHAPE_LINE

    p.write_text(CSV_SHAPE_LINE.format(10**7, 10**7, 10**7) + "\n" + CSV_HEADER + "\n")
    refused(capsys, ["table", "info", p], "a table holds at most")


@pytest.mark.parametrize("kind", ["camera", "pose"])
def test_a_board_with_more_markers_than_its_dictionary_is_refused_before_the_capture(tmp_path, capsys, kind):
    """--board-squares 100000,100000 ran the whole capture, then cv2 raised SystemError."""
    refused(capsys, ["calibrate", kind, "--rig", GONIO4_320, "--board-squares", "100000,100000", "-o",
                     tmp_path / "c.json"], "--board-squares", "5,000,000,000 markers", "DICT_4X4_50 has 50")
    refused(capsys, ["calibrate", kind, "--rig", GONIO4_320, "--board-squares", "11,11", "-o",
                     tmp_path / "c.json"], "60 markers")  # just past the 50 of the default dictionary
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ item 4: numbers that make no sense
@pytest.mark.parametrize("scale", ["nan", "inf", "0", "-1"])
def test_render_scale_must_be_a_finite_positive_factor(tmp_path, capsys, scale):
    refused(capsys, ["render", "gold-ggx", "--renderer", "preview", "--size", "16", "--scale", scale, "-o",
                     tmp_path / "s.png"], "--scale")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option,value", [("--warmup-timeout", "-1"), ("--warmup-timeout", "nan"),
                                          ("--warmup-timeout", "inf"), ("--warmup-timeout", "10"),
                                          ("--warmup-tolerance", "nan"), ("--warmup-tolerance", "-1"),
                                          ("--warmup-tolerance", "0")])
def test_radiometric_warmup_settings_must_make_sense(tmp_path, capsys, option, value):
    """-1 was an IndexError, NaN wrote the file, a NaN or negative tolerance blamed the lamp."""
    err = refused(capsys, ["calibrate", "radiometric", "--rig", GONIO4_320, option, value, "-o", tmp_path / "r.json"],
                  option)
    assert "lamp" not in err and list(tmp_path.iterdir()) == []


def test_camera_distance_tolerance_inf_is_refused_naming_the_option(tmp_path, capsys):
    """inf was taken, and then the output was blamed as edited or damaged with c.frames/ left behind."""
    err = refused(capsys, ["calibrate", "camera", "--rig", GONIO4_320, "--distance-tolerance-mm", "inf", "-o",
                           tmp_path / "c.json"], "--distance-tolerance-mm")
    assert "damaged" not in err and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ item 6: options that do nothing
@pytest.mark.parametrize("argv,option", [
    (["export", "{t}", "--format", "merl", "--grid", "4,8", "-o", "{ws}/t.binary"], "--grid"),
    (["export", "{t}", "--format", "npz", "--rgb", "-o", "{ws}/u.npz"], "--rgb"),
    (["export", "gold-ggx", "--format", "pbrt", "--rgb", "-o", "{ws}/m.pbrt"], "--rgb"),
    (["export", "gold-ggx", "--format", "mitsuba", "--grid", "4,8", "-o", "{ws}/m.xml"], "--grid"),
], ids=["merl --grid", "npz --rgb", "pbrt --rgb", "mitsuba --grid"])
def test_an_option_that_does_nothing_for_the_format_is_refused(assets, tmp_path, capsys, argv, option):
    refused(capsys, [a.format(t=assets / "t.npz", ws=tmp_path) for a in argv], option, "rgl-bsdf only")
    assert list(tmp_path.iterdir()) == []


def test_grid_and_rgb_still_shape_a_bsdf(assets, tmp_path, capsys):
    assert main(["export", "gold-ggx", "--format", "rgl-bsdf", "--grid", "2,4", "--rgb", "-o",
                 str(tmp_path / "m.bsdf")]) == 0
    assert "2 incident elevations, 4x4 warped grid" in capsys.readouterr().out


def test_a_run_given_twice_is_refused(assets, tmp_path, capsys):
    refused(capsys, ["reduce", assets / "run", assets / "run", "--calibration", assets / "w.json", "-o",
                     tmp_path / "lib"], "given twice")
    refused(capsys, ["reduce", assets / "run", str(assets / "run") + "/", "--calibration", assets / "w.json", "-o",
                     tmp_path / "lib"], "given twice")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ item 8a
def test_a_calibration_with_a_vanishing_k_is_refused_not_a_traceback(assets, tmp_path, capsys):
    """k = 1e-308 passed the check (> 0) and the reduction overflowed."""
    doc = json.loads((assets / "w.json").read_text())
    doc["k_rgb"][1] = 1e-308
    (tmp_path / "k.json").write_text(json.dumps(doc))
    refused(capsys, ["reduce", assets / "run", "--calibration", tmp_path / "k.json", "-o", tmp_path / "t.npz"],
            "k_rgb[1]", "1e-100")
    refused(capsys, ["calibrate", "show", tmp_path / "k.json"], "k_rgb[1]")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.json"]


def test_a_run_whose_rig_file_is_gone_or_changed_is_refused_naming_it(assets, tmp_path, capsys):
    """A manifest naming a rig file that no longer exists, or a different file now at its path, was reduced
    without a word (with whatever rig the path then held)."""
    run = tmp_path / "run"
    shutil.copytree(assets / "run", run)
    rig = tmp_path / "myrig.toml"
    shutil.copy(GONIO4_320, rig)
    man = json.loads((run / "manifest.json").read_text())
    man["rig"]["spec"] = str(rig)  # measured with that file (the same bytes as the test rig: its sha256)
    (run / "manifest.json").write_text(json.dumps(man))
    capsys.readouterr()
    rig.write_text(rig.read_text() + "\n# edited after the run\n")
    refused(capsys, ["reduce", run, "-o", tmp_path / "t.npz"], "not the one the run was measured with", "--rig")
    rig.unlink()
    refused(capsys, ["reduce", run, "-o", tmp_path / "t.npz"], "cannot be read", "--rig")
    assert not (tmp_path / "t.npz").exists()
    assert main(["reduce", str(run), "--rig", GONIO4_320, "-o", str(tmp_path / "t.npz"), "--quiet"]) == 0  # the fix


def test_calibrate_show_refuses_changed_frames_and_another_rigs_file(assets, tmp_path, capsys):
    shutil.copy(assets / "w.json", tmp_path / "w.json")
    shutil.copytree(assets / "w.frames", tmp_path / "w.frames")
    assert main(["calibrate", "show", str(tmp_path / "w.json"), "--rig", GONIO4_320]) == 0
    assert "note:" not in capsys.readouterr().out
    refused(capsys, ["calibrate", "show", tmp_path / "w.json", "--rig", "sim:sphere"], "rig", "'gonio4'", "'sphere'")
    frame = next((tmp_path / "w.frames").iterdir())
    b = bytearray(frame.read_bytes())
    b[-100] ^= 1
    frame.write_bytes(bytes(b))
    refused(capsys, ["calibrate", "show", tmp_path / "w.json"], str(frame), "checksum")
    frame.unlink()  # moved without its frames: the estimates stand, a note says where the evidence is not
    assert main(["calibrate", "show", str(tmp_path / "w.json")]) == 0
    assert "note: 1 of the 1 frames it records are not beside it" in capsys.readouterr().out


def test_a_header_only_csv_is_a_valid_empty_table(tmp_path, capsys):
    from gonio.physics.table import read_table
    from gonio.physics.table.formats import CSV_HEADER

    p = tmp_path / "empty.csv"
    p.write_text(CSV_HEADER + "\n")
    t = read_table(p)
    assert t.shape == (90, 90, 180) and not t.measured.any() and "not recorded" in t.metadata["resolution"]
    assert main(["table", "info", str(p)]) == 0
    assert "R: no measured bins" in capsys.readouterr().out


def test_a_bsdf_grid_without_a_node_in_the_lobe_is_refused_not_nan(tmp_path, capsys):
    """The fuzz module's find: `--grid 2,2` (the parser's smallest) put every node where the visible normals
    have no density, and the warp's normalisation divided by zero (a RuntimeWarning traceback; with warnings
    off, a file of NaN). N ≥ 3 now, and a grid whose nodes all miss a lobe is refused by name."""
    refused(capsys, ["export", "gold-ggx", "--format", "rgl-bsdf", "--grid", "2,2", "-o", tmp_path / "g.bsdf"],
            "--grid", "3 to 512")
    assert list(tmp_path.iterdir()) == []


def test_a_density_without_mass_at_the_nodes_is_refused_by_name(monkeypatch):
    """The guard behind the parser's N ≥ 3: should the visible normals miss every node (forced here), the
    export names --grid instead of dividing by zero."""
    import numpy as np

    from gonio.base.errors import InputError
    from gonio.physics.table import rgl

    monkeypatch.setattr(rgl, "vndf_density", lambda D, u, ti, s, n: (np.zeros((n, n)), None))
    with pytest.raises(InputError, match="--grid: the 3 × 3 grid at θi = 0.0° has no node"):
        rgl.build_bsdf(lambda wi, wo: np.full(np.broadcast_shapes(np.shape(wi), np.shape(wo)), 0.3), "x",
                       n_theta_i=2, n=3)


@pytest.mark.parametrize("argv,option", [
    (["render", "{t}", "--renderer", "preview", "--sampled", "--fill", "nearest"], "--sampled"),
    (["render", "gold-ggx", "--renderer", "preview", "--sampled"], "--sampled"),
    (["render", "gold-ggx", "--renderer", "preview", "--spp", "8"], "--spp"),
    (["plan", "--show", "{p}", "--fly"], "--fly"),
    (["plan", "--show", "{p}", "--rig", GONIO4_320], "--rig"),
], ids=["render --sampled a table", "render --sampled preview", "render --spp preview", "plan --show --fly",
        "plan --show --rig"])
def test_more_options_that_do_nothing_are_refused(assets, tmp_path, capsys, argv, option):
    """The fault campaign's finds: each was accepted (exit 0) and ignored."""
    out = ["-o", str(tmp_path / "x.png")] if argv[0] == "render" else []
    refused(capsys, [a.format(t=assets / "t.npz", p=assets / "p.json") for a in argv] + out, option)
    assert list(tmp_path.iterdir()) == []


def test_a_calibration_named_like_its_own_frames_folder_is_refused(tmp_path, capsys):
    """`-o DIR/adir.frames` staged its frames into adir.frames/, then an IsADirectoryError traceback when the
    document was moved onto that name, and left the frames and the scene behind."""
    refused(capsys, ["calibrate", "white-reference", "--rig", GONIO4_320, "-o", tmp_path / "adir.frames"],
            "ends in .json")
    assert list(tmp_path.iterdir()) == []
