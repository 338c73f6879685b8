"""For users checking their own GRBL board: ``pytest -m hardware --rig-port
/dev/ttyUSB0 [--rig-axes XY]``. It connects, reads the settings, homes, moves
each named axis 5 units off its switch and back, and reads the status —
nothing else. Skipped without --rig-port."""

import pytest

from drivers.clock import WallClock
from drivers.grbl import GrblAxisSpec, GrblController, GrblStage


@pytest.mark.hardware
@pytest.mark.timeout(600)
def test_a_real_grbl_board(request):
    port, letters = request.config.getoption("--rig-port"), request.config.getoption("--rig-axes")
    ctl = GrblController(port, clock=WallClock())
    specs = [GrblAxisSpec(f"axis{a}", a, -10.0, 0.0, 5.0, 10.0, 0.1, home_deg=0.0) for a in letters]
    stage = GrblStage(ctl, specs)
    stage.connect()
    try:
        assert ctl.version and ctl.settings, "no banner or no settings"
        stage.home()
        for s in specs:
            assert stage.move({s.name: -5.0})[s.name] == pytest.approx(-5.0, abs=0.01)
            assert stage.move({s.name: -0.5})[s.name] == pytest.approx(-0.5, abs=0.01)
        assert ctl.poll().state == "Idle"
    finally:
        stage.close()
