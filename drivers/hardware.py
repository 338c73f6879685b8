"""The ``hardware`` back end: a rig of real devices, assembled from the rig
file's ``[controller]`` table (issue 8)::

    [controller]
    type = "grbl"                  # or "smc100"
    port = "/dev/ttyUSB0"          # any pyserial URL: socket://…, hwgrep://VID:PID, spy://…
    strict = false                 # grbl: refuse a board whose $$ differs from [controller.settings]
    homing = true                  # grbl: false for a rig without home switches (gonio rig zero …)
    state_file = "my-rig.state.json"  # grbl: homed/zeroed state between commands (default: the rig
                                   # file's name with .state.json; false: none, every command homes)
    [controller.settings]          # grbl: the $$ values the rig assumes (checked on connect)
    "100" = 88.889
    [controller.axes.yaw]          # one per axis
    letter = "X"                   # grbl (with home_deg, the angle at the switch); smc100: address = 1
    [controller.camera]
    type = "watch-folder"          # or "gphoto2"
    folder = "/data/incoming"      # watch-folder: where the vendor software saves raw files
    trigger = ["shoot", "{exposure}"]  # optional: a command that makes it shoot
    [controller.light]
    type = "grbl-pwm"              # or "serial-relay" (drivers.relay), or "manual" (switched by hand)

The camera's resolution, CFA, levels and ranges are the rig file's
``[camera]``. Every problem is a ConfigurationError naming the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from drivers.clock import WallClock
from drivers.devices import Light
from drivers.errors import ConfigurationError

__all__ = ["create", "ManualLight"]


class ManualLight(Light):
    """A light switched by hand (or always on): on/off change nothing."""

    def _do_set(self, on: bool, level: float) -> None:
        pass  # nothing to command: the state is recorded by Light, the lamp is the user's to switch


def _table(c, key, src):
    t = c.get(key, {})
    if not isinstance(t, Mapping):
        raise ConfigurationError(src, f"[controller.{key}] must be a table")
    return t


def _state_file(rigfile, c) -> Path | None:
    """Where a GRBL stage keeps its homed (or zeroed) state between commands:
    ``[controller].state_file`` (relative to the rig file; false: nowhere),
    by default the rig file's name with ``.state.json``."""
    v = c.get("state_file", True)
    if v is False:
        return None
    rig_path = Path(rigfile.source)
    if v is True:
        return rig_path.with_name(rig_path.stem + ".state.json")
    if not isinstance(v, str) or not v:
        raise ConfigurationError(rigfile.source, "[controller].state_file: a path (relative to the rig file), or "
                                 "false to keep no state between commands")
    p = Path(v).expanduser()
    return p if p.is_absolute() else rig_path.parent / p


def create(rigfile, scene=None):
    src = rigfile.source
    c = rigfile.controller
    kind = c.get("type")
    port = c.get("port")
    if not isinstance(port, str) or not port:
        raise ConfigurationError(src, "[controller].port: give the controller's serial port or pyserial URL")
    clock = WallClock()
    axes = _table(c, "axes", src)
    if kind == "grbl":
        from drivers.grbl import GrblAxisSpec, GrblController, GrblLight, GrblStage

        specs = []
        for name, a in rigfile.model.axes.items():
            t = axes.get(name, {})
            letter = t.get("letter") if isinstance(t, Mapping) else None
            if not isinstance(letter, str) or len(letter) != 1 or letter not in "XYZABC":
                raise ConfigurationError(src, f"[controller.axes.{name}].letter: its GRBL axis (X, Y, Z, A, B, C)")
            specs.append(GrblAxisSpec(name, letter, a.min, a.max, a.max_speed, a.acceleration, a.settle_s,
                                      t.get("home_deg")))
        try:
            expected = {int(k): float(v) for k, v in _table(c, "settings", src).items()}
        except (TypeError, ValueError):
            raise ConfigurationError(src, "[controller.settings]: keys are $ numbers, values numbers") from None
        ctl = GrblController(port, clock=clock)
        stage = GrblStage(ctl, specs, expected_settings=expected, strict=bool(c.get("strict", False)),
                          homing=bool(c.get("homing", True)), state_file=_state_file(rigfile, c))
    elif kind == "smc100":
        from drivers.smc100 import Smc100AxisSpec, Smc100Bus, Smc100Stage

        specs = []
        for name, a in rigfile.model.axes.items():
            t = axes.get(name, {})
            addr = t.get("address") if isinstance(t, Mapping) else None
            if isinstance(addr, bool) or not isinstance(addr, int) or not 1 <= addr <= 31:
                raise ConfigurationError(src, f"[controller.axes.{name}].address: its SMC100 address (1 to 31)")
            specs.append(Smc100AxisSpec(name, addr, a.min, a.max, a.max_speed, a.acceleration, a.settle_s))
        ctl = None
        stage = Smc100Stage(Smc100Bus(port, clock=clock), specs)
    else:
        raise ConfigurationError(src, f"[controller].type: {kind!r}; the hardware back end drives 'grbl' or 'smc100'")

    cam_kw = {"resolution": (rigfile.camera.width, rigfile.camera.height), "cfa_pattern": rigfile.cfa,
              "black_level": rigfile.black_level, "white_level": rigfile.white_level,
              "exposure_range": rigfile.exposure_range, "gain_range": rigfile.gain_range, "clock": clock}
    cam_t = _table(c, "camera", src)
    ctype = cam_t.get("type")
    if ctype == "watch-folder":
        from drivers.watchfolder import WatchFolderCamera

        if not isinstance(cam_t.get("folder"), str):
            raise ConfigurationError(src, "[controller.camera].folder: the folder the vendor software saves into")
        trigger = cam_t.get("trigger")
        if trigger is not None and not (isinstance(trigger, list) and trigger and all(isinstance(x, str)
                                                                                      for x in trigger)):
            raise ConfigurationError(src, "[controller.camera].trigger: a command as a list of strings")
        camera = WatchFolderCamera(cam_t["folder"], trigger=trigger, timeout_s=float(cam_t.get("timeout_s", 30.0)),
                                   **cam_kw)
    elif ctype == "gphoto2":
        from drivers.gphoto2cam import Gphoto2Camera

        program = cam_t.get("program", "gphoto2")
        camera = Gphoto2Camera(program=program, port=cam_t.get("port"),
                               iso_per_gain=float(cam_t.get("iso_per_gain", 100.0)),
                               timeout_s=float(cam_t.get("timeout_s", 60.0)), **cam_kw)
    else:
        raise ConfigurationError(src, f"[controller.camera].type: {ctype!r}; expected 'watch-folder' or 'gphoto2'")

    lt = _table(c, "light", src)
    ltype = lt.get("type", "manual")
    if ltype == "serial-relay":
        from drivers.relay import SerialRelayLight

        for key in ("port", "on", "off"):
            if not isinstance(lt.get(key), str):
                raise ConfigurationError(src, f"[controller.light].{key}: a serial relay needs its {key} (a string)")
        light = SerialRelayLight(lt["port"], lt["on"], lt["off"], reply=str(lt.get("reply", "OK")),
                                 baudrate=int(lt.get("baudrate", 9600)), clock=clock)
    elif ltype == "grbl-pwm":
        if ctl is None:
            raise ConfigurationError(src, "[controller.light].type: 'grbl-pwm' needs a GRBL controller")
        light = GrblLight(ctl)
    elif ltype == "manual":
        light = ManualLight("light", clock)
    else:
        raise ConfigurationError(src, f"[controller.light].type: {ltype!r}; expected 'grbl-pwm', 'serial-relay' or "
                                 "'manual'")
    return stage, camera, light, clock, {}
