"""GRBL 1.1's serial protocol, as pure functions (no I/O): parse what the
board sends, format what the host sends. The driver (issue 8) and the
firmware emulator build on these; the tests hold them to byte-exact examples
written from the GRBL 1.1 interface, commands and settings documents
(shared/reference/grbl-protocol.md).

Messages are those of GRBL 1.1's ``doc/csv/error_codes_en_US.csv`` and
``alarm_codes_en_US.csv``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

__all__ = [
    "ERRORS", "ALARMS", "POSITION_LOST", "CRITICAL", "RESETS_ITSELF", "Status", "parse_status", "parse_settings",
    "parse_build_info", "classify", "error_message", "alarm_message", "move_line", "REALTIME", "AXIS_LETTERS",
]

#: GRBL's axis letters in the order of the status report's coordinates and of
#: the per-axis settings ($100 X, $101 Y, …); stock GRBL has the first three
AXIS_LETTERS = "XYZABC"

#: real-time single-byte commands: acted on at once, never followed by a newline
REALTIME = {"status": b"?", "hold": b"!", "resume": b"~", "reset": b"\x18", "jog_cancel": b"\x85"}

#: error:N → (the short name GRBL 1.0 printed, the description) — GRBL 1.1's
#: doc/csv/error_codes_en_US.csv, word for word (the tests hold it to that table)
ERRORS = {
    1: ("Expected command letter", "G-code words consist of a letter and a value. Letter was not found."),
    2: ("Bad number format", "Missing the expected G-code word value or numeric value format is not valid."),
    3: ("Invalid statement", "Grbl '$' system command was not recognized or supported."),
    4: ("Value < 0", "Negative value received for an expected positive value."),
    5: ("Setting disabled", "Homing cycle failure. Homing is not enabled via settings."),
    6: ("Value < 3 usec", "Minimum step pulse time must be greater than 3usec."),
    7: ("EEPROM read fail. Using defaults", "An EEPROM read failed. Auto-restoring affected EEPROM to default values."),
    8: ("Not idle", "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job."),
    9: ("G-code lock", "G-code commands are locked out during alarm or jog state."),
    10: ("Homing not enabled", "Soft limits cannot be enabled without homing also enabled."),
    11: ("Line overflow", "Max characters per line exceeded. Received command line was not executed."),
    12: ("Step rate > 30kHz", "Grbl '$' setting value cause the step rate to exceed the maximum supported."),
    13: ("Check Door", "Safety door detected as opened and door state initiated."),
    14: ("Line length exceeded", "Build info or startup line exceeded EEPROM line length limit. Line not stored."),
    15: ("Travel exceeded", "Jog target exceeds machine travel. Jog command has been ignored."),
    16: ("Invalid jog command", "Jog command has no '=' or contains prohibited g-code."),
    17: ("Setting disabled", "Laser mode requires PWM output."),
    20: ("Unsupported command", "Unsupported or invalid g-code command found in block."),
    21: ("Modal group violation", "More than one g-code command from same modal group found in block."),
    22: ("Undefined feed rate", "Feed rate has not yet been set or is undefined."),
    23: ("Invalid gcode ID:23", "G-code command in block requires an integer value."),
    24: ("Invalid gcode ID:24", "More than one g-code command that requires axis words found in block."),
    25: ("Invalid gcode ID:25", "Repeated g-code word found in block."),
    26: ("Invalid gcode ID:26", "No axis words found in block for g-code command or current modal state which "
                                "requires them."),
    27: ("Invalid gcode ID:27", "Line number value is invalid."),
    28: ("Invalid gcode ID:28", "G-code command is missing a required value word."),
    29: ("Invalid gcode ID:29", "G59.x work coordinate systems are not supported."),
    30: ("Invalid gcode ID:30", "G53 only allowed with G0 and G1 motion modes."),
    31: ("Invalid gcode ID:31", "Axis words found in block when no command or current modal state uses them."),
    32: ("Invalid gcode ID:32", "G2 and G3 arcs require at least one in-plane axis word."),
    33: ("Invalid gcode ID:33", "Motion command target is invalid."),
    34: ("Invalid gcode ID:34", "Arc radius value is invalid."),
    35: ("Invalid gcode ID:35", "G2 and G3 arcs require at least one in-plane offset word."),
    36: ("Invalid gcode ID:36", "Unused value words found in block."),
    37: ("Invalid gcode ID:37", "G43.1 dynamic tool length offset is not assigned to configured tool length axis."),
    38: ("Invalid gcode ID:38", "Tool number greater than max supported value."),
}

#: ALARM:N → (short name, description) — GRBL 1.1's doc/csv/alarm_codes_en_US.csv
#: (1.1h: ALARM:10 came with dual-axis homing)
ALARMS = {
    1: ("Hard limit", "Hard limit has been triggered. Machine position is likely lost due to sudden halt. "
                      "Re-homing is highly recommended."),
    2: ("Soft limit", "Soft limit alarm. G-code motion target exceeds machine travel. Machine position retained. "
                      "Alarm may be safely unlocked."),
    3: ("Abort during cycle", "Reset while in motion. Machine position is likely lost due to sudden halt. "
                              "Re-homing is highly recommended."),
    4: ("Probe fail", "Probe fail. Probe is not in the expected initial state before starting probe cycle when "
                      "G38.2 and G38.3 is not triggered and G38.4 and G38.5 is triggered."),
    5: ("Probe fail", "Probe fail. Probe did not contact the workpiece within the programmed travel for G38.2 and "
                      "G38.4."),
    6: ("Homing fail", "Homing fail. The active homing cycle was reset."),
    7: ("Homing fail", "Homing fail. Safety door was opened during homing cycle."),
    8: ("Homing fail", "Homing fail. Pull off travel failed to clear limit switch. Try increasing pull-off setting "
                       "or check wiring."),
    9: ("Homing fail", "Homing fail. Could not find limit switch within search distances. Try increasing max "
                       "travel, decreasing pull-off distance, or check wiring."),
    10: ("Homing fail", "Homing fail. Second dual axis limit switch failed to trigger within configured search "
                        "distance after first. Try increasing trigger fail distance or check wiring."),
}

#: alarms after which the machine position is lost and the rig must home again
#: (the table's "position is likely lost", and every failed homing: the cycle
#: zeroes the position before it searches)
POSITION_LOST = {1, 3, 6, 7, 8, 9, 10}

#: the critical alarms: the board then prints [MSG:Reset to continue] and
#: answers nothing, not even ``?``, until it gets a soft reset (protocol.c,
#: protocol_exec_rt_system: hard and soft limits)
CRITICAL = {1, 2}

#: alarms raised by a reset or followed by one the board makes itself
#: (mc_reset): the banner follows the alarm line
RESETS_ITSELF = {3, 6, 7, 8, 9, 10}

STATES = {"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"}


def error_message(code: int) -> str:
    """``error:N (name): description``, in GRBL 1.1's own words."""
    if code not in ERRORS:
        return f"error:{code}: unknown error code (not in GRBL 1.1's table)"
    name, text = ERRORS[code]
    return f"error:{code} ({name}): {text}"


def alarm_message(code: int) -> str:
    """``ALARM:N (name): description``, in GRBL 1.1's own words."""
    if code not in ALARMS:
        return f"ALARM:{code}: unknown alarm code (not in GRBL 1.1's table)"
    name, text = ALARMS[code]
    return f"ALARM:{code} ({name}): {text}"


@dataclass(frozen=True)
class Status:
    """A parsed status report. ``mpos`` is the machine position (from MPos, or
    WPos + WCO when the board reports work positions and the offset is
    known); ``wpos`` likewise; None where it cannot be known."""

    state: str
    substate: int | None = None
    mpos: tuple | None = None
    wpos: tuple | None = None
    wco: tuple | None = None
    pins: str = ""
    feed: float | None = None
    fields: dict = field(default_factory=dict)


def _floats(text: str, where: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{where}: {text!r} is not a list of numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{where}: {text!r} holds a non-finite number")
    return vals


def parse_status(line: str, wco: tuple | None = None) -> Status:
    """Parse ``<State|MPos:…|…>``. ``wco`` is the last work coordinate offset
    seen (GRBL sends WCO only every so often); a report carrying its own WCO
    uses that. ValueError names what is malformed."""
    s = line.strip()
    if not (s.startswith("<") and s.endswith(">")):
        raise ValueError(f"not a status report (no <…>): {line!r}")
    parts = s[1:-1].split("|")
    head = parts[0]
    name, _, sub = head.partition(":")
    if name not in STATES:
        raise ValueError(f"unknown machine state {head!r} in {line!r}")
    substate = None
    if sub:
        if not sub.isdigit():
            raise ValueError(f"state {head!r}: its sub-state is not a number")
        substate = int(sub)
    fields = {}
    for p in parts[1:]:
        k, sep, v = p.partition(":")
        if not sep:
            raise ValueError(f"field {p!r} has no ':' in {line!r}")
        fields[k] = v
    mpos = _floats(fields["MPos"], "MPos") if "MPos" in fields else None
    wpos = _floats(fields["WPos"], "WPos") if "WPos" in fields else None
    if "WCO" in fields:
        wco = _floats(fields["WCO"], "WCO")
    if mpos is None and wpos is not None and wco is not None and len(wco) == len(wpos):
        mpos = tuple(w + o for w, o in zip(wpos, wco))
    if wpos is None and mpos is not None and wco is not None and len(wco) == len(mpos):
        wpos = tuple(m - o for m, o in zip(mpos, wco))
    feed = None
    for key in ("FS", "F"):
        if key in fields:
            feed = _floats(fields[key], key)[0]
    return Status(name, substate, mpos, wpos, wco, fields.get("Pn", ""), feed, fields)


_SETTING = re.compile(r"^\$(\d+)=(-?\d+(?:\.\d*)?)\s*(?:\(.*\))?$")


_TEXT_SETTING = re.compile(r"^\$(\d+)=.*$")


def parse_settings(lines) -> dict[int, float]:
    """The numeric ``$N=value`` lines of a ``$$`` reply (other lines, such as
    ``ok``, are skipped; so are settings whose value is text, which grblHAL
    has, e.g. a board name); ValueError names a malformed setting line."""
    out = {}
    for line in lines:
        s = line.strip()
        if not s.startswith("$"):
            continue
        m = _SETTING.match(s)
        if not m:
            if _TEXT_SETTING.match(s):
                continue
            raise ValueError(f"malformed setting line {line!r}")
        out[int(m.group(1))] = float(m.group(2))
    return out


def parse_build_info(lines) -> str:
    """The ``[VER:…]`` line of a ``$I`` reply (the version, its build date and
    the user's build-info string, which ``$I=…`` sets): what names a board."""
    for line in lines:
        s = line.strip()
        if s.startswith("[VER:") and s.endswith("]"):
            return s[5:-1]
    return ""


def classify(line: str) -> tuple[str, object]:
    """What a received line is: ("ok", None), ("error", N), ("alarm", N),
    ("status", Status-less text), ("banner", version), ("msg", text),
    ("feedback", text) for other bracketed messages, ("setting", text),
    ("startup", text) for the echo of a ``$N`` startup block (``>G21:ok``),
    ("blank", None) for an empty line (GRBL's banner starts with one:
    report.c prints "\\r\\nGrbl …" after every reset), or ("unknown", text)."""
    s = line.strip()
    if s == "":
        return "blank", None
    if s == "ok":
        return "ok", None
    if s.startswith("error:"):
        code = s[6:]
        return ("error", int(code)) if code.isdigit() else ("unknown", s)
    if s.startswith("ALARM:"):
        code = s[6:]
        return ("alarm", int(code)) if code.isdigit() else ("unknown", s)
    if s.startswith("<") and s.endswith(">"):
        return "status", s
    if s.startswith(("Grbl ", "GrblHAL ")):  # grblHAL's own banner unless built for GRBL compatibility
        return "banner", s.split()[1]
    if s.startswith(">") and ":" in s:
        return "startup", s[1:]  # a $N startup block run after a reset or homing, and its result
    if s.startswith("[MSG:") and s.endswith("]"):
        return "msg", s[5:-1]
    if s.startswith("[") and s.endswith("]"):
        return "feedback", s[1:-1]
    if s.startswith("$") and "=" in s:
        return "setting", s
    return "unknown", s


def move_line(targets: dict[str, float], letters: dict[str, str], feed: float) -> str:
    """A G1 feed move in absolute machine coordinates, e.g. ``G90 G53 G1
    X12.500 Y-3.000 F600.0``: G53 (non-modal, allowed with G0/G1) makes the
    targets machine positions whatever work offset a board carries from its
    last use (a G54 set with G10, kept in EEPROM, or a G92), so that they are
    what the status report's MPos will show (axis → GRBL letter by ``letters``; units are whatever the
    board's steps per unit make them, degrees for a gonio axis; three
    decimals: a thousandth of a degree, below any stepper's resolution)."""
    if not targets:
        raise ValueError("a move needs at least one axis")
    if not (math.isfinite(feed) and feed > 0):
        raise ValueError(f"feed rate must be > 0, got {feed!r}")
    words = []
    for name, value in targets.items():
        if name not in letters:
            raise ValueError(f"axis {name!r} is not mapped to a GRBL axis; mapped: {', '.join(letters)}")
        if not math.isfinite(value):
            raise ValueError(f"axis {name!r}: target {value!r} is not finite")
        words.append(f"{letters[name]}{value:.3f}")
    return f"G90 G53 G1 {' '.join(words)} F{feed:.1f}"
