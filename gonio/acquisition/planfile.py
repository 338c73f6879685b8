"""Plan files: a plan as versioned JSON, its checksum, its validation against
a rig, and its summary for a person.

A plan is data (:mod:`gonio.acquisition.planner` makes it): written compactly
and atomically, read back with every field checked (one clear error naming
the file and the field), checked pose by pose against a rig's limits,
separation and exposure range before anything moves.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from gonio.base.errors import InputError
from gonio.base.files import atomic_write
from gonio.rigs.kinematics import Unreachable
from gonio.rigs.rigfile import RigFile

__all__ = ["PLAN_FORMAT", "PLAN_VERSION", "GENERIC_PRIOR", "is_generic_prior", "plan_hash", "write_plan", "read_plan",
           "check_plan_against_rig", "summary"]

PLAN_FORMAT = "gonio-plan"
PLAN_VERSION = 1

#: The default prior: a grey plastic — a GGX coat (α = 0.15, η = 1.5) over a
#: diffuse base of albedo 0.5 — bright enough at the peak and in the tails
#: that brackets planned for it cover most real samples after the engine's
#: adaptive exposures.
GENERIC_PRIOR = {"material": {"name": "generic-prior", "model": "microfacet", "ndf": "ggx", "alpha": 0.15,
                              "fresnel": "dielectric", "eta": 1.5, "diffuse": [0.5, 0.5, 0.5]}}


def is_generic_prior(plan: dict) -> bool:
    """Whether a plan's brackets were planned for :data:`GENERIC_PRIOR` (no prior material given)."""
    return plan.get("exposure", {}).get("prior") == GENERIC_PRIOR


def plan_hash(plan_bytes: bytes) -> str:
    return hashlib.sha256(plan_bytes).hexdigest()


def write_plan(plan: dict, path) -> bytes:
    """Write a plan as JSON (atomically); returns the bytes written."""
    # Compact: a full-grid plan lists hundreds of thousands of target indices.
    data = (json.dumps(plan, separators=(",", ":"), sort_keys=True) + "\n").encode()
    atomic_write(path, data)
    return data


def read_plan(path) -> tuple[dict, bytes]:
    """Read and validate a plan file; InputError names what is wrong."""
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError(name, "no such plan file; make one with gonio plan") from None
    except OSError as e:
        raise InputError(name, f"cannot be read ({e.strerror})") from None
    try:
        plan = json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(name, f"not valid JSON ({e})") from None
    if not isinstance(plan, dict) or plan.get("format") != PLAN_FORMAT:
        raise InputError(name, f"not a gonio plan (format should be {PLAN_FORMAT!r})", field="format")
    if plan.get("version") != PLAN_VERSION:
        raise InputError(name, f"plan version {plan.get('version')!r}; this gonio reads version {PLAN_VERSION}",
                         field="version")
    for key, kind in (("poses", list), ("order", list), ("rig", dict), ("estimate", dict), ("unreachable", dict),
                      ("n_targets", int), ("scheme", dict)):
        if not isinstance(plan.get(key), kind):
            raise InputError(name, f"missing or not a {kind.__name__}", field=key)
    n = len(plan["poses"])
    if sorted(plan["order"]) != list(range(n)):
        raise InputError(name, f"must list every pose index 0..{n - 1} once", field="order")
    for i, p in enumerate(plan["poses"]):
        ok = (isinstance(p, dict) and isinstance(p.get("axes"), dict) and isinstance(p.get("bracket"), list)
              and p["bracket"] and all(isinstance(t, int | float) and not isinstance(t, bool) and t > 0
                                       for t in p["bracket"])
              and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                      for v in p["axes"].values()))
        if not ok:
            raise InputError(name, "each pose needs axes (name → degrees) and a bracket of exposures > 0",
                             field=f"poses[{i}]")
    return plan, data


def check_plan_against_rig(plan: dict, rig: RigFile, source: str) -> None:
    """Every pose within the rig's limits and separation; exposures in range."""
    home = rig.model.home_pose()
    lo, hi = rig.exposure_range
    for i, p in enumerate(plan["poses"]):
        try:
            rig.model.check_pose({**home, **p["axes"]})
        except Unreachable as e:
            raise InputError(source, f"{e}", field=f"poses[{i}]") from None
        for t in p["bracket"]:
            if not lo <= t <= hi:
                raise InputError(source, f"exposure {t:g} s outside the camera's [{lo:g}, {hi:g}] s",
                                 field=f"poses[{i}].bracket")


def _hms(s: float) -> str:
    h, rem = divmod(int(round(s)), 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}"


def summary(plan: dict) -> list[str]:
    e = plan["estimate"]
    u = plan.get("estimate_unordered", e)
    n_t = plan["n_targets"]
    n_u = sum(g["count"] for g in plan["unreachable"].values())
    lines = [
        f"plan for {plan['rig']['spec']} ({plan['rig']['name']}), scheme {plan['scheme']['name']}",
        f"targets: {n_t:,}; unreachable: {n_u:,}; poses: {e['poses']:,}; frames: {e['frames']:,}",
        f"rig time: {_hms(e['total_s'])} ({e['total_s']:.1f} s) = moving {e['moving_s']:.1f} s + settling "
        f"{e['settling_s']:.1f} s + exposing {e['exposing_s']:.1f} s + read-out {e['readout_s']:.1f} s",
        f"exposure fraction: {100 * e['exposure_fraction']:.1f} %; optimised order saves "
        f"{u['total_s'] - e['total_s']:.1f} s of {u['total_s']:.1f} s "
        f"({u['moving_s'] + u['settling_s']:.1f} s → {e['moving_s'] + e['settling_s']:.1f} s of motion)",
    ]
    if "exposure_fraction_bound" in e:
        lines.append(f"no order can move and settle in less than {e['moving_settling_bound_s']:.1f} s on this rig: "
                     f"exposure fraction at most {100 * e['exposure_fraction_bound']:.1f} %")
    for k, g in sorted(plan["unreachable"].items(), key=lambda kv: -kv[1]["count"]):
        lines.append(f"  unreachable ({k}): {g['count']:,}, e.g. {g['example']}")
    if is_generic_prior(plan):
        lines.append("  note: the exposures and rig time are estimated for a generic material (a grey plastic); give "
                     "the sample's material with --prior M (a material file or bundled name) for a better estimate")
    if plan["exposure"].get("pixels_out_of_range"):
        lines.append(f"  note: {plan['exposure']['pixels_out_of_range']} predicted pixels need exposures outside "
                     "the camera's range")
    return lines
