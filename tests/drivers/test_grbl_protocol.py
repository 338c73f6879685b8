"""GRBL 1.1 protocol, byte-exact examples from its interface document."""

import csv
from pathlib import Path

import pytest

from drivers.grbl_protocol import (
    ALARMS,
    CRITICAL,
    ERRORS,
    POSITION_LOST,
    REALTIME,
    RESETS_ITSELF,
    alarm_message,
    classify,
    error_message,
    move_line,
    parse_build_info,
    parse_settings,
    parse_status,
)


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
    assert parse_settings(["$100=88.889", "$450=lab-gonio"]) == {100: 88.889}  # grblHAL's text settings
    with pytest.raises(ValueError, match="malformed setting"):
        parse_settings(["$x100=1"])


def test_every_line_kind_is_recognised():
    assert classify("ok") == ("ok", None)
    assert classify("error:15") == ("error", 15)
    assert classify("ALARM:1") == ("alarm", 1)
    assert classify("Grbl 1.1h ['$' for help]") == ("banner", "1.1h")
    assert classify("[MSG:'$H'|'$X' to unlock]") == ("msg", "'$H'|'$X' to unlock")
    assert classify("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]")[0] == "feedback"
    assert classify("<Idle|MPos:0.000,0.000,0.000|FS:0,0>")[0] == "status"
    assert classify("$100=250.000") == ("setting", "$100=250.000")
    assert classify("") == ("blank", None) and classify("\r") == ("blank", None)  # before every banner
    assert parse_build_info(["[VER:1.1h.20190825:lab-gonio-2]", "[OPT:V,15,128]", "ok"]) == "1.1h.20190825:lab-gonio-2"
    assert classify("error:x") == ("unknown", "error:x") and classify("garbled\x07") [0] == "unknown"


def _table(name):
    with open(Path(__file__).with_name("data") / name, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return {int(r[0]): (r[1].strip(), r[2].strip()) for r in rows[1:] if r}


def test_every_error_and_alarm_is_grbl_s_own_words():
    """Row by row against GRBL 1.1's published tables (tests/drivers/data):
    a paraphrase, a missing code or a swapped entry fails here."""
    assert ERRORS == _table("grbl-1.1-error_codes_en_US.csv")
    assert ALARMS == _table("grbl-1.1-alarm_codes_en_US.csv")
    for code, (name, text) in ERRORS.items():
        assert error_message(code) == f"error:{code} ({name}): {text}"
    for code, (name, text) in ALARMS.items():
        assert alarm_message(code) == f"ALARM:{code} ({name}): {text}"
    assert error_message(99).startswith("error:99: unknown") and alarm_message(42).startswith("ALARM:42: unknown")


def test_which_alarms_lose_the_position_and_which_wait_for_a_reset():
    """From the table's words and GRBL's source: "position is likely lost" (1,
    3) and every failed homing (6-10: the cycle zeroes the position before it
    searches) lose it; soft limit and probe failures keep it. Hard and soft
    limits are critical (protocol.c: nothing but a reset is heard)."""
    table = _table("grbl-1.1-alarm_codes_en_US.csv")
    assert {c for c, (_, text) in table.items() if "position is likely lost" in text} == {1, 3}
    assert "position retained" in table[2][1]
    assert POSITION_LOST == {1, 3} | {c for c, (name, _) in table.items() if name == "Homing fail"}
    assert CRITICAL == {1, 2}
    assert RESETS_ITSELF == {3, 6, 7, 8, 9, 10}


def test_move_lines_and_real_time_bytes():
    assert move_line({"yaw": 12.5, "light": -3.0}, {"yaw": "X", "light": "Y"}, 600.0) == \
        "G90 G53 G1 X12.500 Y-3.000 F600.0"
    with pytest.raises(ValueError, match="not mapped"):
        move_line({"spin": 1.0}, {"yaw": "X"}, 100.0)
    with pytest.raises(ValueError, match="not finite"):
        move_line({"yaw": float("inf")}, {"yaw": "X"}, 100.0)
    with pytest.raises(ValueError, match="feed rate"):
        move_line({"yaw": 1.0}, {"yaw": "X"}, 0.0)
    assert REALTIME == {"status": b"?", "hold": b"!", "resume": b"~", "reset": b"\x18", "jog_cancel": b"\x85"}
