"""``gonio rig status | home | move``: commission a rig before running a plan."""

from __future__ import annotations

from drivers.errors import DeviceError
from gonio.rigs.scenes import scene_arg
from gonio.base.errors import InputError
from gonio.rigs.kinematics import Unreachable
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import load_rig


def register(sub) -> None:
    p = sub.add_parser("rig", help="a rig's status, homing and moves (commissioning)",
                       description="Connect to a rig and report its axes (status), home them (home), or move them "
                       "(move AXIS=DEG …, homing first where the position is not known). Works on every back end: "
                       "the simulated rigs, and hardware through its drivers.")
    rs = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    for name, helptext in (("status", "connect and report the axes, homing and the controller"),
                           ("home", "home every axis"),
                           ("move", "move axes to angles: AXIS=DEG …"),
                           ("zero", "declare the angles the axes stand at now (a rig without home switches): "
                                    "AXIS=DEG for every axis")):
        q = rs.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:] + ".")
        q.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
        q.add_argument("--scene", type=scene_arg, metavar="SCENE", help="scene file for a simulated rig (default: the rig's own)")
        if name in ("move", "zero"):
            q.add_argument("targets", nargs="+", metavar="AXIS=DEG", help="e.g. yaw=10 light=45")
        q.set_defaults(func=cmd_rig)


def _targets(rig, items) -> dict[str, float]:
    out = {}
    for it in items:
        name, eq, val = it.partition("=")
        try:
            if not eq:
                raise ValueError
            out[name] = float(val)
        except ValueError:
            raise InputError(it, "expected AXIS=DEG, e.g. yaw=10") from None
        if name not in rig.model.axes:
            raise InputError(rig.file.source, f"no axis {name!r}; this rig's axes: {', '.join(rig.model.axes)}")
    try:
        rig.model.check_pose({**rig.model.home_pose(), **out})
    except Unreachable as e:
        raise InputError(rig.file.source, f"{e}; nothing moved") from None
    return out


def _report(rig) -> list[str]:
    pos = rig.stage.positions()
    word = "homed" if getattr(rig.stage, "homing", True) else "zeroed"
    lines = [f"rig {rig.file.name} ({rig.file.source}), back end {rig.file.backend}; "
             f"{word if rig.stage.is_homed else 'not ' + word}"]
    ctl = getattr(rig.stage, "ctl", None)
    if ctl is not None:
        lines.append(f"controller: GRBL {ctl.version} ({ctl.build or 'no $I'}), axes {' '.join(ctl.axes)}, on "
                     f"{ctl.link.url}")
        lines += [f"warning: {w}" for w in getattr(rig.stage, "warnings", [])]
    if getattr(rig.stage, "restored", False):
        lines.append("position kept from the last command (the board kept it; no homing needed)")
    lines += [f"  {n} = {v:.4f} deg" for n, v in pos.items()]
    return lines


def cmd_rig(args) -> int:
    rig = open_rig(load_rig(args.rig), args.scene)
    targets = _targets(rig, args.targets) if args.rig_command in ("move", "zero") else None
    try:
        with rig:
            if args.rig_command == "home":
                rig.stage.home()
            elif args.rig_command == "zero":
                if not hasattr(rig.stage, "set_zero"):
                    raise InputError(rig.file.source, "this rig's stage homes itself; it takes no manual zero")
                rig.stage.set_zero(targets)
            elif args.rig_command == "move":
                if not rig.stage.is_homed:
                    if getattr(rig.stage, "homing", True):  # a rig without switches says how to zero it instead
                        print("homing first: the stage's position is not known")
                    rig.stage.home()
                rig.move(targets)
            for line in _report(rig):
                print(line)
    except DeviceError as e:
        raise InputError(rig.file.source, str(e)) from None
    return 0
