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
    "ERRORS", "ALARMS", "Status", "parse_status", "parse_settings", "classify", "error_message", "alarm_message",
    "move_line", "REALTIME",
]

#: real-time single-byte commands: acted on at once, never followed by a newline
REALTIME = {"status": b"?", "hold": b"!", "resume": b"~", "reset": b"\x18", "jog_cancel": b"\x85"}

ERRORS = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Numeric value format is not valid or missing an expected value.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "EEPROM read failed. Reset and restored to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE.",
    9: "G-code locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Line was not processed and executed.",
    12: "Grbl '$' setting value exceeds the maximum step rate supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit.",
    15: "Jog target exceeds machine travel. Command ignored.",
    16: "Jog command with no '=' or contains prohibited g-code.",
    17: "Laser mode requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "Two G-code commands that both require the use of the XYZ axis words were detected in the block.",
    25: "A G-code word was repeated in the block.",
    26: "A G-code command implicitly or explicitly requires XYZ axis words in the block, but none were detected.",
    27: "N line number value is not within the valid range of 1 - 9,999,999.",
    28: "A G-code command was sent, but is missing some required P or L value words in the line.",
    29: "Grbl supports six work coordinate systems G54-G59. G59.1, G59.2, and G59.3 are not supported.",
    30: "The G53 G-code command requires either a G0 seek or G1 feed motion mode to be active.",
    31: "There are unused axis words in the block and G80 motion mode cancel is active.",
    32: "A G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane to trace the arc.",
    33: "The motion command has an invalid target.",
    34: "A G2 or G3 arc, traced with the radius definition, had a mathematical error when computing the arc "
        "geometry.",
    35: "A G2 or G3 arc, traced with the offset definition, is missing the IJK offset word in the selected plane.",
    36: "There are unused, leftover G-code words that aren't used by any command in the block.",
    37: "The G43.1 dynamic tool length offset command cannot apply an offset to an axis other than its "
        "configured axis.",
    38: "Tool number greater than max supported value.",
}

ALARMS = {
    1: "Hard limit triggered. Machine position is likely lost due to sudden and immediate halt. Re-homing is "
       "highly recommended.",
    2: "G-code motion target exceeds machine travel. Machine position safely retained. Alarm may be unlocked.",
    3: "Reset while in motion. Grbl cannot guarantee position. Lost steps are likely. Re-homing is highly "
       "recommended.",
    4: "Probe fail. The probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel.",
    6: "Homing fail. Reset during active homing cycle.",
    7: "Homing fail. Safety door was opened during active homing cycle.",
    8: "Homing fail. Cycle failed to clear limit switch when pulling off. Try increasing pull-off setting or "
       "check wiring.",
    9: "Homing fail. Could not find limit switch within search distance (1.5 × max travel on search, "
       "5 × pull-off on locate).",
}

#: alarms after which the machine position is lost and the rig must home again
POSITION_LOST = {1, 3, 6, 7, 8, 9}

STATES = {"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"}


def error_message(code: int) -> str:
    return f"error:{code}: {ERRORS.get(code, 'unknown error code (not in GRBL 1.1)')}"


def alarm_message(code: int) -> str:
    lost = " The position is lost: home again before the next move." if code in POSITION_LOST else ""
    return f"ALARM:{code}: {ALARMS.get(code, 'unknown alarm code (not in GRBL 1.1)')}{lost}"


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


def parse_settings(lines) -> dict[int, float]:
    """The ``$N=value`` lines of a ``$$`` reply (other lines, such as ``ok``,
    are skipped); ValueError names a malformed setting line."""
    out = {}
    for line in lines:
        s = line.strip()
        if not s.startswith("$"):
            continue
        m = _SETTING.match(s)
        if not m:
            raise ValueError(f"malformed setting line {line!r}")
        out[int(m.group(1))] = float(m.group(2))
    return out


def classify(line: str) -> tuple[str, object]:
    """What a received line is: ("ok", None), ("error", N), ("alarm", N),
    ("status", Status-less text), ("banner", version), ("msg", text),
    ("feedback", text) for other bracketed messages, ("setting", text), or
    ("unknown", text)."""
    s = line.strip()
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
    if s.startswith("Grbl "):
        return "banner", s.split()[1]
    if s.startswith("[MSG:") and s.endswith("]"):
        return "msg", s[5:-1]
    if s.startswith("[") and s.endswith("]"):
        return "feedback", s[1:-1]
    if s.startswith("$") and "=" in s:
        return "setting", s
    return "unknown", s


def move_line(targets: dict[str, float], letters: dict[str, str], feed: float) -> str:
    """A G1 feed move in absolute coordinates, e.g. ``G90 G1 X12.500 Y-3.000
    F600.0`` (axis → GRBL letter by ``letters``; units are whatever the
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
    return f"G90 G1 {' '.join(words)} F{feed:.1f}"
