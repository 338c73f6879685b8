"""For users checking their own GRBL board: ``pytest -m hardware --rig-port
/dev/ttyUSB0 [--rig-axes XYZ]``. It connects, reads the settings and the
axes, homes, moves each named axis 5 units off its switch and back, reads the
status, and then checks that a second process finds the board homed (the
state file, and the board's position kept through that process's soft
reset) and moves without homing again — nothing else. Skipped without
--rig-port. On a board that resets when its port opens (an Arduino's DTR
auto-reset) the second process finds it locked and homes: the test says so."""

import json
import subprocess
import sys

import pytest

from drivers.clock import WallClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage

SECOND = """
import json, sys
from drivers.clock import WallClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage
port, letters, state = sys.argv[1:4]
specs = [GrblAxisSpec(f"axis{a}", a, -10.0, 0.0, 5.0, 10.0, 0.1, home_deg=0.0) for a in letters]
stage = GrblStage(GrblController(port, clock=WallClock()), specs, state_file=state)
stage.connect()
try:
    homed = stage.is_homed
    moved = stage.move({specs[0].name: -2.0})[specs[0].name] if homed else None
    print(json.dumps({"homed": homed, "moved": moved, "warnings": stage.warnings}))
finally:
    stage.close()
"""


@pytest.mark.hardware
@pytest.mark.timeout(600)
def test_a_real_grbl_board(request, tmp_path):
    port, letters = request.config.getoption("--rig-port"), request.config.getoption("--rig-axes")
    state = tmp_path / "board.state.json"
    ctl = GrblController(port, clock=WallClock())
    specs = [GrblAxisSpec(f"axis{a}", a, -10.0, 0.0, 5.0, 10.0, 0.1, home_deg=0.0) for a in letters]
    stage = GrblStage(ctl, specs, state_file=state)
    stage.connect()
    try:
        assert ctl.version and ctl.settings, "no banner or no settings"
        assert set(letters) <= set(ctl.axes), f"the board has axes {ctl.axes}, not {letters}"
        stage.home()
        for s in specs:
            assert stage.move({s.name: -5.0})[s.name] == pytest.approx(-5.0, abs=0.01)
            assert stage.move({s.name: -0.5})[s.name] == pytest.approx(-0.5, abs=0.01)
        assert ctl.poll().state == "Idle"
    finally:
        stage.close()
    assert json.loads(state.read_text())["valid"]
    r = subprocess.run([sys.executable, "-P", "-c", SECOND, port, letters, str(state)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    second = json.loads(r.stdout.strip().splitlines()[-1])
    assert second["homed"], ("the second process found the board not homed: " + "; ".join(second["warnings"])
                             + " (a board that resets on opening its port — DTR auto-reset — loses its position "
                             "each time; disable the auto-reset to keep it between commands)")
    assert second["moved"] == pytest.approx(-2.0, abs=0.01)
