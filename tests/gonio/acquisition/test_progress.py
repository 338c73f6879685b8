"""Progress (issue 14, item 6): the acquire bar counts poses, so its fraction
never goes back when adaptive exposures add frames; every phase prints one
line when stderr is not a terminal, and draws a bar (and no line) when it is."""

import io
import itertools
from typing import ClassVar

import pytest

from gonio.acquisition.engine import AcquireOptions, acquire
from gonio.acquisition.planfile import write_plan
from gonio.acquisition.planner import PlanOptions, make_plan
from gonio.acquisition.rundir import Journal
from gonio.base.progress import Phase
from gonio.rigs.rigfile import load_rig
from tests.helpers import GONIO4_320


class FakeBar:
    """Stands in for tqdm.tqdm: records (n, total) after every call that can change them."""

    made: ClassVar[list] = []

    def __init__(self, iterable=None, total=None, initial=0, disable=None, desc=None, **kw):
        self.total, self.n, self.desc, self.disable = total, initial, desc, False
        self.history = [(self.n, self.total)]
        self.postfix = None
        FakeBar.made.append(self)

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
        if name in ("n", "total") and "history" in self.__dict__:
            self.history.append((self.n, self.total))

    def update(self, n=1):
        self.n += n

    def refresh(self):
        self.history.append((self.n, self.total))

    def set_postfix_str(self, s="", refresh=True):
        self.postfix = s

    def close(self):
        self.closed = True


@pytest.fixture(scope="module")
def adaptive_plan(tmp_path_factory):
    """A gonio4 plan whose generic prior underexposes the gold sample: the
    engine adds an exposure at every pose (6 planned frames, 12 taken)."""
    d = tmp_path_factory.mktemp("prog")
    plan = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(45, 45, 90)))
    write_plan(plan, d / "plan.json")
    return d, plan


def test_the_acquire_bar_never_goes_back(adaptive_plan, tmp_path, monkeypatch):
    d, plan = adaptive_plan
    import tqdm

    FakeBar.made = []
    monkeypatch.setattr(tqdm, "tqdm", FakeBar)
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(tmp_path / "run")))
    (bar,) = [b for b in FakeBar.made if b.desc == "acquire"]
    frames = sum(e["type"] == "frame" for e in Journal(tmp_path / "run" / "journal.jsonl").read())
    assert frames > plan["estimate"]["frames"]  # adaptive exposures were added (else this tests nothing)
    fractions = [n / t for n, t in bar.history if t]
    assert fractions[-1] == 1.0 and bar.closed
    assert all(b >= a for a, b in itertools.pairwise(fractions)), fractions
    assert all(n <= t for n, t in bar.history if t is not None)  # never past 100 %
    assert "adaptive" in bar.postfix


def test_acquire_prints_its_line_off_a_terminal(adaptive_plan, tmp_path, capsys):
    d, plan = adaptive_plan
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(tmp_path / "run")))
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"acquire: {len(plan['poses'])} poses, ") and "adaptive" in err[0]
    assert err[0].endswith(" s") and "\r" not in err[0]  # no bar drawn into a log
    acquire(AcquireOptions(load_rig(GONIO4_320), str(d / "plan.json"), str(tmp_path / "run2"), quiet=True))
    assert capsys.readouterr().err == ""  # --quiet: neither bar nor line


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_phase_draws_a_bar_on_a_terminal_and_a_line_elsewhere():
    log, tty = io.StringIO(), _Terminal()
    for stream in (log, tty):
        with Phase("plan", unit="pose", file=stream) as ph:
            step = ph.start(3)
            for _ in range(3):
                step(1)
            ph.done("3 poses")
    assert log.getvalue().startswith("plan: 3 poses in ") and log.getvalue().count("\n") == 1
    assert "3/3" in tty.getvalue() and "plan: 3 poses in" not in tty.getvalue()
    # a phase cut short prints no line saying it finished
    log = io.StringIO()
    with pytest.raises(KeyboardInterrupt), Phase("reduce", total=2, file=log) as ph:
        ph.done("2 poses")
        raise KeyboardInterrupt
    assert log.getvalue() == ""


def test_plan_reports_progress_per_pose():
    calls = []

    def progress(total):
        calls.append(("total", total))
        return lambda n: calls.append(("step", n))

    plan = make_plan(load_rig(GONIO4_320), PlanOptions("merl-grid", stride=(45, 45, 90)), progress=progress)
    assert calls[0] == ("total", len(plan["poses"])) and calls[1:] == [("step", 1)] * len(plan["poses"])
