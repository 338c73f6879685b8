"""``gonio calibrate show``: a calibration file of any kind, for a person."""

from __future__ import annotations

from gonio.base.errors import InputError
from gonio.calibration.camera import camera_lines
from gonio.calibration.pose import pose_lines
from gonio.rigs.caldocs import read_calibration, read_calibration_doc

__all__ = ["show_lines"]


def show_lines(path) -> list[str]:
    """A calibration file, for a person."""
    doc = read_calibration_doc(path)
    head = [f"{path}: {doc['kind']} calibration of rig {doc.get('rig', '?')}, "
            f"{doc.get('date', '?')}, gonio {doc.get('gonio_version', '?')}"]
    if doc["kind"] in ("camera", "pose"):
        try:
            return head + (camera_lines if doc["kind"] == "camera" else pose_lines)(doc)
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
        lines.append(f"dark: read noise {d['read_noise_dn']:.3g} DN, dark current {d['dark_current_dn_per_s']:.3g} "
                     f"DN/s, black per site ({d['pattern']}) at {d['exposures_s'][0]:.4g} s: "
                     + " ".join(f"{b:.2f}" for b in d["black_per_site"][0]))
    w = doc.get("warmup")
    if w:
        lines.append(f"warm-up: waited {w['waited_s']:.0f} s ({w['frames']} frames), drift {100 * w['drift']:+.3f} %, "
                     f"residual {100 * w['residual_per_minute']:+.4f} % per minute")
    lin = doc.get("linearity")
    if lin:
        lines.append("linearity: deviation " + ", ".join(
            f"{c} {100 * v:.3f} %" for c, v in zip("RGB", lin["max_deviation"])))
    for s in doc.get("saturation", []):
        lines.append(f"saturation at gain {s['gain']:g}: {s['level_dn']:.0f} DN"
                     + (" — clips below the white level!" if s["clips_below_white_level"] else " (the white level)"))
    if doc.get("inputs"):
        lines.append(f"inputs: {len(doc['inputs'])} frames with checksums" + (
            f", e.g. {doc['inputs'][0]['file']}" if doc["inputs"] else ""))
    return lines
