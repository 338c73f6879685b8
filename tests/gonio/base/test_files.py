"""Atomic writes: a crash leaves the old file or the new one — and the new one
has the mode any other file would get (a run on a shared machine must be
readable by the colleagues the umask lets read it; mkstemp's 0600 was not)."""

import os
import stat

import numpy as np
import pytest

from drivers.frame import Frame
from drivers.raw import write_dng
from drivers.statefile import write_state
from gonio.base.files import atomic_write


@pytest.fixture(params=[0o022, 0o002, 0o077])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_atomic_writes_keep_the_umask_s_mode(tmp_path, umask):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what open() gives: the reference
    atomic_write(tmp_path / "table.npz", b"data")
    write_state(tmp_path / "rig.state.json", {"valid": False})
    frame = Frame(raw=np.full((4, 6), 300, np.uint16), exposure_s=0.01, gain=1.0, cfa_pattern="RGGB",
                  black_level=np.full((2, 2), 256.0), white_level=4095, rig_time_s=0.0,
                  wall_time="2026-12-16T00:00:00Z")
    write_dng(frame, tmp_path / "p00000_e00.dng")
    want = 0o666 & ~umask
    assert _mode(plain) == want
    for name in ("table.npz", "rig.state.json", "p00000_e00.dng"):
        assert _mode(tmp_path / name) == want, name
