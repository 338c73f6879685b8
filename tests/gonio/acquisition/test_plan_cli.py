"""gonio plan's messages (issue 14, items 12 and 13): the summary says when the
exposures assume the generic prior and how to give a better one; a command
missing an argument names only what is missing; tradeoff --quick's help says
how long it took, and where."""

import re

import pytest

from gonio.acquisition.planfile import summary
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.cli.main import main
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


def test_the_summary_warns_when_the_prior_is_the_generic_one():
    rig = load_rig(GONIO4_320)
    generic = summary(make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90))))
    warned = [x for x in generic if "generic material" in x]
    assert len(warned) == 1 and "--prior" in warned[0]
    given = summary(make_plan(rig, PlanOptions("merl-grid", stride=(45, 45, 90), prior="gold-ggx")))
    assert not any("generic" in x for x in given)


@pytest.mark.parametrize("argv, missing, given", [
    (["--rig", GONIO4_320, "--samples", "16"], "-o PLAN.json", "--rig"),
    (["-o", "PLAN", "--samples", "16"], "--rig RIG", "-o"),
    (["--samples", "16"], "--rig RIG and -o PLAN.json", None),
])
def test_plan_names_only_what_is_missing(argv, missing, given, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["plan", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"needs {missing} (" in err
    if given:
        assert f"needs {given}" not in err and f"and {given}" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_tradeoff_quick_help_says_what_it_took_and_where(capsys):
    with pytest.raises(SystemExit):
        main(["tradeoff", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    quick = help_text[help_text.index("--quick coarse"):help_text.rindex("--keep-runs")]
    assert "about a minute" not in quick
    assert re.search(r"\d+ (s|min)", quick) and "cores" in quick
