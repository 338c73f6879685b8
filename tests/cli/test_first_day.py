"""The rough edges of a first day (issue 14): a pipe closed early, the Python
API taking what the command line takes."""

import os
import subprocess
import sys

import pytest

from gonio.base.errors import InputError
from gonio.physics.brdf import bundled_materials, load_material


def _closed_pipe_run(*args):
    """Run gonio with its standard output a pipe whose reader has already gone
    (``gonio … | head`` once head has read its lines)."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-P", "-m", "gonio", *args], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=120)
    finally:
        os.close(w)
    return p.returncode, p.stderr


@pytest.mark.parametrize("args", [["table", "info", "{table}"], ["--help"], ["table", "analytic", "--help"]])
def test_a_reader_that_goes_away_early_gets_no_traceback(tmp_path, args):
    table = tmp_path / "t.npz"
    if "{table}" in args:
        subprocess.run([sys.executable, "-P", "-m", "gonio", "table", "analytic", "--material", "gold-ggx",
                        "--resolution", "9,9,18", "-o", str(table)], check=True, capture_output=True, timeout=120)
    code, err = _closed_pipe_run(*[a.format(table=table) for a in args])
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err, err
    # what a process killed by SIGPIPE reports (the shell's convention); argparse's --help swallows the
    # failed write itself and exits 0, which is as quiet
    assert code == (141 if args[0] == "table" and args[1] == "info" else 0)


def test_the_api_takes_bundled_material_names_as_the_cli_does():
    for name in bundled_materials():
        m = load_material(name)
        assert m.eval([0.0, 0.6, 0.8], [0.0, -0.6, 0.8]).shape == (3,)
    with pytest.raises(InputError, match="no bundled material of that name; bundled materials: brushed-aluminium"):
        load_material("gold-gx")


def test_what_the_readme_s_commands_write_is_ignored_by_git():
    """Every output the README's commands name (-o, --out) stays out of `git status`."""
    import re
    import shutil
    from pathlib import Path

    root = Path(__file__).parents[2]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    outs = sorted(set(re.findall(r"(?:-o|--out|--output) ([A-Za-z0-9_./-]+)", (root / "README.md").read_text())))
    assert len(outs) > 10
    probe = [o.rstrip("/") + ("/manifest.json" if "." not in Path(o).name else "") for o in outs]
    r = subprocess.run(["git", "-C", str(root), "check-ignore", "--no-index", *probe], capture_output=True, text=True,
                       timeout=60)
    ignored = set(r.stdout.split())
    assert [p for p in probe if p not in ignored] == []


def test_every_file_a_readme_command_reads_is_written_by_an_earlier_one():
    """Run top to bottom, the README's commands never read a file no earlier
    command wrote (its calibration walk-through read a plan.json nothing made)."""
    import re
    import shlex
    from pathlib import Path

    text = (Path(__file__).parents[2] / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    written: set[str] = set()
    missing = []
    for block in blocks:
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line.split("#", 1)[0]) if line.strip() else []
            for cmd in " ".join(words).split("&&"):
                w = cmd.split()
                if len(w) < 2 or w[0] != "gonio":
                    continue
                for i, word in enumerate(w[:-1]):
                    nxt = w[i + 1]
                    if word in ("--plan", "--camera", "--pose", "--calibration", "--reference", "--show"):
                        if nxt not in written and not nxt.startswith("sim:"):
                            missing.append(f"{' '.join(w[:3])}: {word} {nxt}")
                    if word in ("-o", "--out", "--output"):
                        written.add(nxt)
                        written.add(nxt.rstrip("/"))
                        parent = str(Path(nxt).parent)
                        written.add(parent)
    assert missing == []
