"""``gonio capture``: one raw frame through any rig."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from drivers.errors import DeviceError
from drivers.raw import write_dng
from gonio.rigs.scenes import scene_arg
from gonio.base.errors import InputError
from gonio.base.outputs import output_file
from gonio.rigs.kinematics import Unreachable
from gonio.rigs.rig import open_rig
from gonio.rigs.rigfile import load_rig


def _pose(text: str) -> dict[str, float]:
    pose = {}
    for part in text.split(","):
        name, eq, val = part.partition("=")
        try:
            if not eq or not name.strip():
                raise ValueError
            pose[name.strip()] = float(val)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected AXIS=DEG[,AXIS=DEG…] (e.g. yaw=10,light=45), got {text!r}") from None
    return pose


def register(sub) -> None:
    p = sub.add_parser(
        "capture",
        help="take one raw frame through a rig",
        description="Connect to a rig, optionally move to a pose, switch the light on, take one raw frame "
        "and write it as DNG; print its statistics. Simulated rigs render their scene.",
    )
    p.add_argument("--rig", required=True, metavar="RIG", help="a rig file, or sim:gonio4 / sim:sphere")
    p.add_argument("--scene", type=scene_arg, metavar="SCENE", help="scene file for a simulated rig (default: the rig's own)")
    p.add_argument("--at", type=_pose, metavar="AXIS=DEG[,…]",
                   help="move these axes first (default: stay at the pose the rig is in after connecting)")
    p.add_argument("--exposure", type=float, required=True, metavar="S", help="exposure time in seconds")
    p.add_argument("--gain", type=float, default=1.0, metavar="G", help="analogue gain (default 1)")
    p.add_argument("-o", "--output", required=True, metavar="FRAME.dng", help="the DNG file to write")
    p.add_argument("--png", metavar="PREVIEW.png", help="also write an 8-bit preview (2×2 superpixels, sRGB)")
    p.set_defaults(func=cmd_capture)


def preview(frame, path) -> None:
    """A quick-look PNG: 2×2 superpixels (no demosaicing), black subtracted,
    scaled so the 99.9th percentile is white, sRGB transfer curve, 8 bit."""
    import cv2

    h, w = frame.raw.shape
    h2, w2 = h // 2 * 2, w // 2 * 2
    lin = (frame.raw[:h2, :w2].astype(np.float64) - frame.black_map()[:h2, :w2]).clip(0)
    cm = frame.channel_map()[:h2, :w2]
    rgb = np.zeros((h2 // 2, w2 // 2, 3))
    cnt = np.zeros(3)
    for dy in (0, 1):
        for dx in (0, 1):
            c = int(cm[dy, dx])
            rgb[..., c] += lin[dy::2, dx::2]
            cnt[c] += 1
    rgb /= cnt
    top = np.percentile(rgb, 99.9) or 1.0
    x = np.clip(rgb / top, 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    if not cv2.imwrite(str(path), (srgb[..., ::-1] * 255 + 0.5).astype(np.uint8)):
        raise InputError(str(path), "could not write the PNG preview (check the folder and the .png extension)")


def cmd_capture(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".dng":
        raise InputError(args.output, "the frame is written as DNG: give a .dng output path")
    output_file(out, "--output")
    if args.png:
        output_file(args.png, "--png", inputs=(out,), suffixes=(".png",))
    rig = open_rig(load_rig(args.rig), args.scene)
    if args.at:
        unknown = [a for a in args.at if a not in rig.model.axes]
        if unknown:
            raise InputError(rig.file.source, f"no axis {unknown[0]!r}; this rig's axes: {', '.join(rig.model.axes)}",
                             field="--at")
        try:
            rig.model.check_pose({**rig.model.home_pose(), **args.at})
        except Unreachable as e:
            raise InputError(rig.file.source, f"{e}; nothing moved", field="--at") from None
    lo, hi = rig.file.exposure_range
    if not lo <= args.exposure <= hi:
        raise InputError(rig.file.source, f"exposure {args.exposure:g} s outside the camera's [{lo:g}, {hi:g}] s",
                         field="--exposure")
    try:
        with rig:
            if args.at:
                if not rig.stage.is_homed:
                    if getattr(rig.stage, "homing", True):  # a rig without switches says how to zero it instead
                        print("homing first: the stage's position is not known")
                    rig.stage.home()
                rig.move(args.at)
            rig.light.on()
            frame = rig.capture(args.exposure, args.gain)
    except DeviceError as e:
        raise InputError(rig.file.source, str(e)) from None
    write_dng(frame, out)
    if args.png:
        preview(frame, args.png)
    pose = ", ".join(f"{k}={v:.3f}" for k, v in frame.positions.items())
    print(f"wrote {out}: {frame.raw.shape[1]}×{frame.raw.shape[0]} {frame.cfa_pattern}, exposure {frame.exposure_s:g} s, "
          f"gain {frame.gain:g}, at {pose}; rig clock {frame.rig_time_s:.3f} s")
    for ch, s in frame.statistics().items():
        print(f"  {ch}: min {s['min']}, max {s['max']}, saturated {100 * s['saturated_fraction']:.3f} %")
    if args.png:
        print(f"preview: {args.png}")
    return 0
