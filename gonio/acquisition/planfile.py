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

from gonio.acquisition.fly import MAX_GROUP_FRAMES, MAX_SWEEP_DEG, MAX_SWEEP_FRAMES, check_sweep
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
    order = plan["order"]
    # ints, not floats or bools that compare equal to them (0.0 passed, then indexed the poses mid-run)
    if not (all(isinstance(i, int) and not isinstance(i, bool) for i in order) and sorted(order) == list(range(n))):
        raise InputError(name, f"must list every pose index 0..{n - 1} once, as integers", field="order")
    for i, p in enumerate(plan["poses"]):
        ok = (isinstance(p, dict) and isinstance(p.get("axes"), dict) and isinstance(p.get("bracket"), list)
              and p["bracket"] and all(_finite(t) and t > 0 for t in p["bracket"])
              and all(_finite(v) for v in p["axes"].values()))
        if not ok:
            raise InputError(name, "each pose needs axes (name → degrees) and a bracket of exposures > 0",
                             field=f"poses[{i}]")
        if p.get("kind") == "sweep":
            _check_sweep_fields(name, p, f"poses[{i}]")
        elif "kind" in p:
            raise InputError(name, f"unknown kind {p['kind']!r}; a plan holds poses and sweeps", field=f"poses[{i}].kind")
    if any(p.get("kind") == "sweep" for p in plan["poses"]):
        b = plan["scheme"].get("max_blur_deg")
        if not (_finite(b) and b > 0):
            raise InputError(name, f"a plan with sweeps states its blur limit (degrees > 0), got {b!r}",
                             field="scheme.max_blur_deg")
    for key in ("spec", "name"):
        if not isinstance(plan["rig"].get(key), str):
            raise InputError(name, f"expected a string, got {plan['rig'].get(key)!r}", field=f"rig.{key}")
    aniso = plan["scheme"].get("anisotropic", False)
    if not isinstance(aniso, bool):
        raise InputError(name, f"expected true or false, got {aniso!r}", field="scheme.anisotropic")
    if aniso:
        t = plan["scheme"].get("table")
        if not (isinstance(t, list) and len(t) == 4 and all(_count(n) and n >= 1 for n in t)):
            raise InputError(name, f"an anisotropic plan names its table's four bin counts, got {t!r}",
                             field="scheme.table")
    if not isinstance(plan["scheme"].get("name"), str):
        raise InputError(name, f"expected a string, got {plan['scheme'].get('name')!r}", field="scheme.name")
    if isinstance(plan["n_targets"], bool) or plan["n_targets"] < 0:
        raise InputError(name, f"expected an integer >= 0, got {plan['n_targets']!r}", field="n_targets")
    for k, g in plan["unreachable"].items():
        if not (isinstance(g, dict) and _count(g.get("count")) and isinstance(g.get("example"), str)):
            raise InputError(name, "expected {count, example, ...}", field=f"unreachable[{k!r}]")
    _check_estimate(name, plan["estimate"], "estimate")
    if "estimate_unordered" in plan:
        _check_estimate(name, plan["estimate_unordered"], "estimate_unordered")
    ex = plan.get("exposure")
    if not isinstance(ex, dict):
        raise InputError(name, f"missing or not a dict (got {ex!r})", field="exposure")
    gain = ex.get("gain", 1.0)
    if not (_finite(gain) and gain > 0):
        raise InputError(name, f"expected a finite gain > 0, got {gain!r}", field="exposure.gain")
    if "pixels_out_of_range" in ex and not _count(ex["pixels_out_of_range"]):
        raise InputError(name, f"expected an integer >= 0, got {ex['pixels_out_of_range']!r}",
                         field="exposure.pixels_out_of_range")
    return plan, data


def _finite(v) -> bool:
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float (JSON allows any digits): not a usable number
        return False


def _check_sweep_fields(name: str, p: dict, where: str) -> None:
    """A sweep group's fields (gonio.acquisition.fly): each of the right kind, one speed per exposure."""
    if not isinstance(p.get("axis"), str) or p["axis"] not in p["axes"]:
        raise InputError(name, "a sweep names its axis, which its axes hold", field=f"{where}.axis")
    for key in ("first", "step"):
        if not _finite(p.get(key)):
            raise InputError(name, f"expected a finite number, got {p.get(key)!r}", field=f"{where}.{key}")
    if not (_count(p.get("frames")) and p["frames"] >= 1):
        raise InputError(name, f"expected an integer >= 1, got {p.get('frames')!r}", field=f"{where}.frames")
    # sizes bounded before anything is built from them (the engine lists a group's frames, the checks its schedule)
    n = p["frames"]
    if n > MAX_SWEEP_FRAMES:
        raise InputError(name, f"at most {MAX_SWEEP_FRAMES:,} frames a sweep, got {n:,} (a sweep lies within one turn "
                         f"of its axis: {MAX_SWEEP_FRAMES:,} frames space it {MAX_SWEEP_DEG / MAX_SWEEP_FRAMES:g} deg "
                         "apart); plan again with gonio plan --fly", field=f"{where}.frames")
    step = p["step"]
    if abs(step) > MAX_SWEEP_DEG:
        raise InputError(name, f"at most {MAX_SWEEP_DEG:g} deg between frames (one turn of the axis), got {step!r}; "
                         "plan again with gonio plan --fly", field=f"{where}.step")
    if (n - 1) * abs(step) > MAX_SWEEP_DEG:
        raise InputError(name, f"the sweep's frames span {(n - 1) * abs(step):.6g} deg ((frames - 1) · |step|), more "
                         f"than one turn of the axis ({MAX_SWEEP_DEG:g} deg); plan again with gonio plan --fly",
                         field=f"{where}.frames")
    if n * len(p["bracket"]) > MAX_GROUP_FRAMES:
        raise InputError(name, f"at most {MAX_GROUP_FRAMES:,} frames a sweep group (frames × the bracket's exposures), "
                         f"got {n:,} × {len(p['bracket']):,}; plan again with gonio plan --fly",
                         field=f"{where}.bracket")
    sp = p.get("speeds")
    if not (isinstance(sp, list) and len(sp) == len(p["bracket"]) and all(_finite(v) and v > 0 for v in sp)):
        raise InputError(name, "expected one speed > 0 (deg/s) per exposure of the bracket", field=f"{where}.speeds")
    r = p.get("rate")
    if not (isinstance(r, list) and len(r) == 3 and all(_finite(v) and v >= 0 for v in r)):
        raise InputError(name, "expected three rates >= 0 (deg of θh, θd, φd per deg of the axis)", field=f"{where}.rate")
    bl = p.get("blur_deg")
    if not (isinstance(bl, dict) and all(_finite(bl.get(k)) and bl[k] >= 0 for k in ("theta_h", "theta_d", "phi_d"))):
        raise InputError(name, "expected {theta_h, theta_d, phi_d}, each a number of degrees >= 0",
                         field=f"{where}.blur_deg")


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


#: the estimate's fields (what the summary and the engine read), each a finite number >= 0
_ESTIMATE_KEYS = ("poses", "frames", "total_s", "moving_s", "settling_s", "exposing_s", "readout_s",
                  "exposure_fraction")


def _check_estimate(name: str, e: dict, where: str) -> None:
    if not isinstance(e, dict):
        raise InputError(name, f"missing or not a dict (got {e!r})", field=where)
    bounds = ("exposure_fraction_bound", "moving_settling_bound_s")
    if sum(k in e for k in bounds) == 1:  # the summary reads both or neither
        have, lack = sorted(bounds, key=lambda k: k not in e)
        raise InputError(name, f"has {have} without {lack} (the bound on motion is the pair)", field=f"{where}.{lack}")
    for key in _ESTIMATE_KEYS + tuple(k for k in bounds if k in e):
        v = e.get(key)
        ok = _count(v) if key in ("poses", "frames") else _finite(v) and v >= 0
        if not ok:
            what = "an integer" if key in ("poses", "frames") else "a finite number"
            raise InputError(name, f"expected {what} >= 0, got {v!r}", field=f"{where}.{key}")
    if e.get("sweeps"):  # a fly plan's summary reads its sweeps, blur and cruise (a fuzzed plan lost blur_deg)
        if not _count(e["sweeps"]):
            raise InputError(name, f"expected an integer >= 0, got {e['sweeps']!r}", field=f"{where}.sweeps")
        blur = e.get("blur_deg")
        if not isinstance(blur, dict):
            raise InputError(name, f"expected the sweeps' blur per axis, got {blur!r}", field=f"{where}.blur_deg")
        for axis in ("theta_h", "theta_d", "phi_d"):
            if not (_finite(blur.get(axis)) and blur[axis] >= 0):
                raise InputError(name, f"expected a finite number >= 0, got {blur.get(axis)!r}",
                                 field=f"{where}.blur_deg.{axis}")
        if "cruise_s" in e and not (_finite(e["cruise_s"]) and e["cruise_s"] >= 0):
            raise InputError(name, f"expected a finite number >= 0, got {e['cruise_s']!r}", field=f"{where}.cruise_s")


def check_plan_against_rig(plan: dict, rig: RigFile, source: str) -> None:
    """Every pose within the rig's limits and separation; exposures and gain in
    the camera's ranges."""
    home = rig.model.home_pose()
    lo, hi = rig.exposure_range
    glo, ghi = rig.gain_range
    gain = plan.get("exposure", {}).get("gain", 1.0)
    if not glo <= gain <= ghi:
        raise InputError(source, f"gain {gain:g} outside the camera's [{glo:g}, {ghi:g}]", field="exposure.gain")
    for i, p in enumerate(plan["poses"]):
        try:
            rig.model.check_pose({**home, **p["axes"]})
        except Unreachable as e:
            raise InputError(source, f"{e}", field=f"poses[{i}]") from None
        for t in p["bracket"]:
            if not lo <= t <= hi:
                raise InputError(source, f"exposure {t:g} s outside the camera's [{lo:g}, {hi:g}] s",
                                 field=f"poses[{i}].bracket")
        if p.get("kind") == "sweep":
            check_sweep(rig.model, p, rig.readout_s, plan["scheme"]["max_blur_deg"], f"poses[{i}]", source,
                        rig.overlapped_readout)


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
    if plan["scheme"].get("anisotropic"):
        lines.insert(1, "anisotropic: targets in (θh, φh, θd, φd), reduced into a "
                     f"{' × '.join(map(str, plan['scheme']['table']))} table (θh, φh, θd, φd)")
    if e.get("sweeps"):
        b = e["blur_deg"]
        lines.append(f"fly scan: {e['sweeps']:,} sweeps of {len(plan['poses']):,} groups; blur per frame at most "
                     f"{b['theta_h']:.3f} deg in θh, {b['theta_d']:.3f} in θd, {b['phi_d']:.3f} in φd (the limit: "
                     f"{plan['scheme'].get('max_blur_deg', 0):g} deg); {e.get('cruise_s', 0):.1f} s of the moving "
                     "at constant speed between frames")
    if "exposure_fraction_bound" in e:
        lines.append(f"no order can move and settle in less than {e['moving_settling_bound_s']:.1f} s on this rig: "
                     f"exposure fraction at most {100 * e['exposure_fraction_bound']:.1f} %")
    for k, g in sorted(plan["unreachable"].items(), key=lambda kv: -kv[1]["count"]):
        lines.append(f"  unreachable ({k}): {g['count']:,}, e.g. {g['example']}")
    if is_generic_prior(plan):
        lines.append("  note: the exposures and rig time are estimated for a generic material (a grey plastic); give "
                     "the sample's material with --prior M (a material file or bundled name) for a better estimate")
    an = plan["exposure"].get("prior_anisotropic")
    if isinstance(an, dict) and not plan["scheme"].get("anisotropic"):
        lines.append(f"  note: the prior is anisotropic (alpha_x {an.get('alpha_x')}, alpha_y {an.get('alpha_y')}): an "
                     "isotropic plan's table averages its variation with the half vector's azimuth away; plan with "
                     "--anisotropic on a rig that turns its sample (sim:gonio4)")
    if plan["exposure"].get("pixels_out_of_range"):
        lines.append(f"  note: {plan['exposure']['pixels_out_of_range']} predicted pixels need exposures outside "
                     "the camera's range")
    return lines
