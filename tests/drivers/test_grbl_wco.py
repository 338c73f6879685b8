"""A GRBL status report's own work coordinate offset (WCO) wins over an older one
cached from an earlier report, in the parser and in the controller that caches it
(GRBL 1.1 interface: WCO is sent every 10–30 reports, and whenever it changes)."""

from __future__ import annotations

import pytest

from drivers.grbl import GrblController
from drivers.grbl_protocol import parse_status


def test_a_report_s_own_wco_wins_over_the_cached_one():
    old = (1.0, 0.5, 0.0)
    s = parse_status("<Idle|MPos:10.000,-2.500,0.000|FS:0,0|WCO:3.000,-1.000,2.000>", wco=old)
    assert s.wco == (3.0, -1.0, 2.0)
    assert s.wpos == pytest.approx((7.0, -1.5, -2.0))  # MPos - its own WCO, not the cached one
    t = parse_status("<Run|WPos:4.000,1.000,2.000|FS:500,0|WCO:0.000,0.000,1.000>", wco=old)
    assert t.mpos == pytest.approx((4.0, 1.0, 3.0))  # WPos + its own WCO


def test_the_controller_caches_the_newest_wco():
    c = GrblController("loop://")  # nothing is opened before connect()
    c._handle_pushed("status", "<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:1.000,0.500,0.000>", "")
    assert c.status.wco == (1.0, 0.5, 0.0)
    # the offset changes (G10 L20 / G92 by another program): the report says so
    c._handle_pushed("status", "<Idle|MPos:10.000,-2.500,0.000|FS:0,0|WCO:3.000,-1.000,2.000>", "")
    assert c.status.wpos == pytest.approx((7.0, -1.5, -2.0))
    # a later report without WCO uses the newest offset seen
    c._handle_pushed("status", "<Run|WPos:4.000,1.000,2.000|FS:500,0>", "")
    assert c.status.wco == (3.0, -1.0, 2.0)
    assert c.status.mpos == pytest.approx((7.0, 0.0, 4.0))
