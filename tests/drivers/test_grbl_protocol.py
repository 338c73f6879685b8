"""GRBL 1.1 protocol, byte-exact examples from its interface document."""

import pytest

from drivers.grbl_protocol import (ALARMS, ERRORS, REALTIME, alarm_message, classify, error_message, move_line,
                                   parse_settings, parse_status)


def test_status_reports_with_machine_and_work_positions():
    s = parse_status("<Idle|MPos:10.000,-2.500,0.000|FS:0,0|WCO:1.000,0.500,0.000>")
    assert s.state == "Idle" and s.mpos == (10.0, -2.5, 0.0) and s.wco == (1.0, 0.5, 0.0)
    assert s.wpos == (9.0, -3.0, 0.0) and s.feed == 0.0
    # a later report without WCO, in work coordinates: the last offset applies
    t = parse_status("<Run|WPos:4.000,1.000,2.000|FS:500,0|Pn:XZ>", wco=s.wco)
    assert t.state == "Run" and t.mpos == (5.0, 1.5, 2.0) and t.pins == "XZ" and t.feed == 500.0
    h = parse_status("<Hold:1|MPos:0.000,0.000,0.000|FS:0,0>")
    assert h.state == "Hold" and h.substate == 1
    assert parse_status("<Alarm|MPos:0.000,0.000,0.000>").state == "Alarm"
    # WPos and no offset known yet: the machine position cannot be known
    assert parse_status("<Idle|WPos:1.000,2.000,3.000>").mpos is None


@pytest.mark.parametrize("line, words", [
    ("Idle|MPos:0,0,0", "no <"),
    ("<Flying|MPos:0,0,0>", "unknown machine state"),
    ("<Idle|MPos:1.0,abc,0>", "not a list of numbers"),
    ("<Idle|MPos:1.0,nan,0>", "non-finite"),
    ("<Idle|MPos>", "has no ':'"),
    ("<Hold:x|MPos:0,0,0>", "sub-state"),
])
def test_malformed_status_reports_say_what(line, words):
    with pytest.raises(ValueError, match=words):
        parse_status(line)


def test_settings_from_a_dollar_dollar_reply():
    reply = ["$0=10", "$20=1", "$22=1", "$100=88.889", "$110=1800.000", "$130=360.000 (x max travel, mm)", "ok"]
    s = parse_settings(reply)
    assert s == {0: 10.0, 20: 1.0, 22: 1.0, 100: 88.889, 110: 1800.0, 130: 360.0}
    with pytest.raises(ValueError, match="malformed setting"):
        parse_settings(["$100=fast"])


def test_every_line_kind_is_recognised():
    assert classify("ok") == ("ok", None)
    assert classify("error:15") == ("error", 15)
    assert classify("ALARM:1") == ("alarm", 1)
    assert classify("Grbl 1.1h ['$' for help]") == ("banner", "1.1h")
    assert classify("[MSG:'$H'|'$X' to unlock]") == ("msg", "'$H'|'$X' to unlock")
    assert classify("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]")[0] == "feedback"
    assert classify("<Idle|MPos:0.000,0.000,0.000|FS:0,0>")[0] == "status"
    assert classify("$100=250.000") == ("setting", "$100=250.000")
    assert classify("error:x") == ("unknown", "error:x") and classify("garbled\x07") [0] == "unknown"


def test_error_and_alarm_messages():
    assert error_message(15) == "error:15: Jog target exceeds machine travel. Command ignored."
    assert error_message(99).startswith("error:99: unknown")
    assert "home again" in alarm_message(1) and "home again" not in alarm_message(2)
    assert set(ERRORS) >= set(range(1, 18)) | set(range(20, 39)) and set(ALARMS) == set(range(1, 10))


def test_move_lines_and_real_time_bytes():
    assert move_line({"yaw": 12.5, "light": -3.0}, {"yaw": "X", "light": "Y"}, 600.0) == "G90 G1 X12.500 Y-3.000 F600.0"
    with pytest.raises(ValueError, match="not mapped"):
        move_line({"spin": 1.0}, {"yaw": "X"}, 100.0)
    with pytest.raises(ValueError, match="not finite"):
        move_line({"yaw": float("inf")}, {"yaw": "X"}, 100.0)
    with pytest.raises(ValueError, match="feed rate"):
        move_line({"yaw": 1.0}, {"yaw": "X"}, 0.0)
    assert REALTIME == {"status": b"?", "hold": b"!", "resume": b"~", "reset": b"\x18", "jog_cancel": b"\x85"}
