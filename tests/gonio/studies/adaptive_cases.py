"""What the adaptive stop, resume and repair tests share (issue 30; decisions 0036, 0037): the gold-ggx settings
whose uninterrupted acquisition is the reference (the ``adaptive_reference`` fixture in conftest.py), running
``gonio acquire --adaptive`` in process and as a subprocess, and the comparisons. Not a test module."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from gonio.physics.table import read_table
from gonio.studies.adaptiverun import AdaptiveOptions
from tests.helpers import GONIO4_320

#: gold-ggx on the 320 × 240 gonio4: the pilot (21 poses, 40 frames, 38 s) and one round of 2 poses in the 5 s
#: its 43 s budget leaves — about 17 s of compute
OPT = AdaptiveOptions(0.08, budget_s=43.0, model="ggx-conductor")
SETTINGS = ("--target-error", "0.08", "--budget", "43", "--model", "ggx-conductor")


def events(out):
    return [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines() if x.strip()]


def main(*args):
    from gonio.cli.main import main as gonio_main

    return gonio_main(["acquire", "--adaptive", "--rig", GONIO4_320, "--quiet", *args])


def cli(out, *extra, env=None, popen=False):
    """gonio acquire --adaptive in a subprocess (what kill -9, Ctrl+C and SIGSTOP need: nothing else stops a
    process there)."""
    cmd = [sys.executable, "-P", "-m", "gonio", "acquire", "--adaptive", "--rig", GONIO4_320, "--out", str(out),
           "--quiet", *extra]
    env = {**os.environ, "PYTHONPATH": os.getcwd(), **(env or {})}
    if popen:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)


def snapshot(out):
    """Every file's bytes (a lock file's name only: a refused command may rewrite who last held it, 0024)."""
    return {str(p.relative_to(out)): (b"" if p.name == ".lock" else p.read_bytes())
            for p in sorted(out.rglob("*")) if p.is_file()}


def one_line(text):
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def resume_command(out):
    return f"gonio acquire --adaptive --rig {GONIO4_320} --out {out} --resume"


def assert_same_choices(whole, out):
    """The resumed acquisition's every decision, and what it measured, equal the uninterrupted one's."""
    a, b = events(whole), events(out)
    for kind in ("planned", "measured", "fitted"):
        ea, eb = [e for e in a if e["event"] == kind], [e for e in b if e["event"] == kind]
        assert len(ea) == len(eb), kind
        for x, y in zip(ea, eb):
            for key in ("poses", "estimate_s", "budget_s", "predicted_after", "chosen", "counted_s", "table_digest",
                        "family", "x", "predicted", "material_sha256"):
                assert x.get(key) == y.get(key), (kind, x["round"], key)
    sa, sb = [e for e in a if e["event"] == "stopped"], [e for e in b if e["event"] == "stopped"]
    assert [e["why"] for e in sa] == [e["why"] for e in sb] and len(sb) == 1
    for k in range(len([e for e in a if e["event"] == "planned"])):
        pa, pb = (json.loads((d / f"round-{k:02d}" / "plan.json").read_bytes()) for d in (whole, out))
        assert pa["poses"] == pb["poses"] and pa["order"] == pb["order"]
        assert (whole / f"round-{k:02d}" / "material.toml").read_bytes() == \
            (out / f"round-{k:02d}" / "material.toml").read_bytes()
    ta, tb = read_table(whole / "table.npz"), read_table(out / "table.npz")
    assert np.array_equal(ta.count, tb.count) and np.array_equal(ta.mean, tb.mean)
