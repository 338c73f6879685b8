"""``gonio calibrate show``: a calibration file of any kind, for a person."""

from __future__ import annotations

from gonio.base.errors import InputError
from gonio.base.files import sha256_file
from gonio.calibration.camera import camera_lines
from gonio.calibration.pose import pose_lines
from gonio.calibration.radiometric import dark_current_text
from gonio.calibration.sidefiles import resolve
from gonio.rigs.caldocs import read_calibration, read_calibration_doc

__all__ = ["show_lines", "checked_inputs"]


def checked_inputs(path, doc: dict) -> list[str]:
    """The frames a calibration records (``inputs`` and ``images`` with a sha256), each checked against its
    checksum: a changed one is damage (InputError naming it); missing ones are one note line (a document copied
    without its ``<stem>.frames/`` still holds its estimates)."""
    entries = [e for key in ("inputs", "images") for e in doc.get(key) or []
               if isinstance(e, dict) and isinstance(e.get("file"), str) and isinstance(e.get("sha256"), str)]
    missing = []
    for e in entries:
        f = resolve(path, e["file"])
        if not f.is_file():
            missing.append(f)
        elif sha256_file(f) != e["sha256"]:
            raise InputError(str(f), f"its checksum is not the one {path} recorded: the calibration's frames were "
                             "changed (measure the calibration again, or restore the frame)")
    if missing:
        return [f"note: {len(missing)} of the {len(entries)} frames it records are not beside it (e.g. {missing[0]}); "
                "its estimates stand, its evidence is elsewhere"]
    return []


def show_lines(path, rig=None) -> list[str]:
    """A calibration file, for a person; ``rig`` (a RigFile): refused if the calibration is another rig's."""
    doc = read_calibration_doc(path)
    if rig is not None and doc.get("rig") not in (None, "", rig.name):
        raise InputError(str(path), f"a calibration of rig {doc.get('rig')!r}, not {rig.name!r}", field="rig")
    checks = checked_inputs(path, doc)
    return _lines(path, doc) + checks


def _lines(path, doc: dict) -> list[str]:
    head = [f"{path}: {doc['kind']} calibration of rig {doc.get('rig', '?')}, "
            f"{doc.get('date', '?')}, gonio {doc.get('gonio_version', '?')}"]
    if doc["kind"] in ("camera", "pose"):
        try:
            return head + (camera_lines(doc, path) if doc["kind"] == "camera" else pose_lines(doc))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(str(path), f"a {doc['kind']} calibration without a valid {e} entry") from None
    cal = read_calibration(path, doc)  # validates K
    lines = head
    lines.append("K (DN/s per unit f·cosθi/r²): " + ", ".join(
        f"{c} {k:.6g} ± {s:.2g}" for c, k, s in zip("RGB", cal.k_rgb, cal.k_stderr)))
    if doc.get("reference_albedo") is not None:
        lines.append(f"white reference: albedo {doc['reference_albedo']:g}"
                     + (f", exposure {doc['reference_exposure_s']:.4g} s" if "reference_exposure_s" in doc else ""))
    d = doc.get("dark")
    if d:
        noise = f"{d['read_noise_dn']:.3g} DN" if d.get("read_noise_dn") is not None else "not measured"
        lines.append(f"dark: read noise {noise}, dark current {dark_current_text(d)}, "
                     f"black per site ({d['pattern']}) at {d['exposures_s'][0]:.4g} s: "
                     + " ".join(f"{b:.2f}" for b in d["black_per_site"][0]))
    w = doc.get("warmup")
    if w:
        lines.append(f"warm-up: waited {w['waited_s']:.0f} s ({w['frames']} frames), drift {100 * w['drift']:+.3f} %, "
                     f"residual {100 * w['residual_per_minute']:+.4f} % per minute")
    lin = doc.get("linearity")
    if lin:
        lines.append("linearity: deviation " + ", ".join(
            f"{c} {100 * v:.3f} %" for c, v in zip("RGB", lin["max_deviation"]))
            + (f" (tolerance {100 * lin['tolerance']:g} %)" if lin.get("tolerance") is not None else ""))
    for s in doc.get("saturation", []):
        lines.append(f"saturation at gain {s['gain']:g}: {s['level_dn']:.0f} DN"
                     + (" — clips below the white level!" if s["clips_below_white_level"] else " (the white level)"))
    lines += _input_lines(path, doc)
    return lines


def _input_lines(path, doc: dict) -> list[str]:
    """What a radiometric calibration was measured from: its frames (paths
    recorded relative to the document, shown from here) and its scene. Files
    from before frames were kept record only the scene and the exposures."""
    inputs = [e for e in doc.get("inputs") or [] if isinstance(e, dict)]
    frames = [e for e in inputs if "file" in e]
    lines = []
    if frames:
        lines.append(f"inputs: {len(frames)} frames with checksums, e.g. {resolve(path, frames[0]['file'])}")
    exposures = [t for e in inputs for t in (e.get("exposures_s") or [])]
    if exposures and not frames:
        lines.append(f"inputs: a bracket of {len(exposures)} exposures, "
                     + ", ".join(f"{t:.4g}" for t in exposures) + " s (frames not kept)")
    if doc.get("scene"):
        lines.append(f"scene (simulated rig): {resolve(path, doc['scene'])}")
    else:  # an older white reference recorded it in its inputs, relative to where it was run
        old = next((e["scene"] for e in inputs if e.get("scene")), None)
        if old:
            lines.append(f"scene (simulated rig): {old} (as recorded)")
    return lines
