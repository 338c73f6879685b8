"""The acquisition planner: a pure function from a rig and a scheme to a plan.

A plan is data (a versioned JSON file): the targets in half/difference angles,
the ones the rig cannot reach and why, one pose per reachable target (gonio4)
or per θd slice (sphere: one frame holds a slice), an exposure bracket per
pose, the order the poses are visited in, and the rig time that costs, split
into moving, settling, exposing and read-out. Nothing here touches a device.

Schemes, over the reciprocity domain θh ∈ [0, π/2), θd ∈ [0, π/2), φd ∈ [0, π):

* ``merl-grid`` — the centres of MERL's bins, every ``stride``-th per axis;
* ``uniform`` — a scrambled Halton sequence (scipy.stats.qmc; unlike Sobol it
  keeps its balance for any number of points), ``samples`` points;
* ``specular-dense`` — the same with θh = (π/2) u³, which puts the density
  near θh = 0, where microfacet lobes live (MERL's own θh bins use u²).

Brackets: each pose's frame is predicted from a prior material through the
rig's nominal radiometry (rig file ``[radiometry]``) on a coarse grid of the
camera's pixels; the exposures are the fewest that give every predicted pixel
(down to ``dynamic_range`` of the brightest) one frame that is unsaturated,
with headroom, and reaches ``snr`` — an interval-stabbing problem the greedy
choice "longest exposure that saturates no uncovered pixel" solves optimally.

Order: nearest neighbour on rig time (the slowest axis's trapezoidal move
plus its settling), improved by 2-opt on a window of the tour.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from gonio import __version__
from gonio.brdf import load_material
from gonio.errors import InputError
from gonio.files import atomic_write
from gonio.kinematics import Gonio4, Sphere, Unreachable, trapezoid_time
from gonio.rigfile import RigFile, load_rig
from gonio.table.core import MERL_SHAPE
from gonio.tomlfile import read_toml

__all__ = [
    "PLAN_FORMAT",
    "PLAN_VERSION",
    "SCHEMES",
    "PlanOptions",
    "make_plan",
    "targets_for",
    "order_poses",
    "bracket_for",
    "estimate",
    "write_plan",
    "read_plan",
    "summary",
    "plan_targets",
]

PLAN_FORMAT = "gonio-plan"
PLAN_VERSION = 1
SCHEMES = ("merl-grid", "uniform", "specular-dense")
HALF_PI = 0.5 * math.pi

#: The default prior: a grey plastic — a GGX coat (α = 0.15, η = 1.5) over a
#: diffuse base of albedo 0.5 — bright enough at the peak and in the tails
#: that brackets planned for it cover most real samples after the engine's
#: adaptive exposures.
GENERIC_PRIOR = {"material": {"name": "generic-prior", "model": "microfacet", "ndf": "ggx", "alpha": 0.15,
                              "fresnel": "dielectric", "eta": 1.5, "diffuse": [0.5, 0.5, 0.5]}}


@dataclass(frozen=True)
class PlanOptions:
    """A scheme and its settings."""

    scheme: str = "merl-grid"
    stride: tuple[int, int, int] = (8, 8, 16)
    samples: int = 512
    seed: int = 0
    snr: float = 20.0
    headroom: float = 0.2  # fraction of full scale kept free for misprediction
    dynamic_range: float = 1e-3  # pixels dimmer than this × the brightest are not planned for
    gain: float = 1.0
    prior: str | None = None  # a material file or bundled name; None: GENERIC_PRIOR
    optimise: bool = True
    repeats: int = 1  # frames per planned exposure (averaged by the HDR merge: √repeats more SNR)


# --------------------------------------------------------------------- targets
def targets_for(opt: PlanOptions) -> np.ndarray:
    """(n, 3) targets (θh, θd, φd) in radians for a scheme."""
    if opt.scheme == "merl-grid":
        nh, nd, nphi = MERL_SHAPE
        sh, sd, sp = opt.stride
        i = np.arange(sh // 2, nh, sh)
        j = np.arange(sd // 2, nd, sd)
        k = np.arange(sp // 2, nphi, sp)
        I, J, K = np.meshgrid(i, j, k, indexing="ij")
        th = ((I + 0.5) / nh) ** 2 * HALF_PI  # bin centres: halfway in the square-root index
        td = (J + 0.5) * HALF_PI / nd
        pd = (K + 0.5) * math.pi / nphi
        return np.stack((th.ravel(), td.ravel(), pd.ravel()), axis=1)
    if opt.scheme in ("uniform", "specular-dense"):
        u = qmc.Halton(d=3, scramble=True, seed=opt.seed).random(opt.samples)
        power = 3.0 if opt.scheme == "specular-dense" else 1.0
        return np.stack((HALF_PI * u[:, 0] ** power, HALF_PI * u[:, 1], math.pi * u[:, 2]), axis=1)
    raise InputError("--scheme", f"unknown scheme {opt.scheme!r}; expected one of: {', '.join(SCHEMES)}")


# ---------------------------------------------------------------------- poses
def _poses_gonio4(model: Gonio4, targets):
    poses, unreachable = [], []
    current = model.home_pose()
    for n, (th, td, pd) in enumerate(targets):
        try:
            pose = model.inverse(th, td, pd, None, current=current)
        except Unreachable as e:
            unreachable.append({"target": n, "reason": str(e)})
            continue
        poses.append({"targets": [n], "axes": pose})
    return poses, unreachable


def _poses_sphere(model: Sphere, targets, opt: PlanOptions):
    """One light position per θd slice the targets fall in (MERL's θd bins)."""
    nd = MERL_SHAPE[1]
    arm = model.role("light_arm")
    th, td, pd = targets[:, 0], targets[:, 1], targets[:, 2]
    ci = np.cos(th) * np.cos(td) - np.sin(th) * np.sin(td) * np.cos(pd)
    co = np.cos(th) * np.cos(td) + np.sin(th) * np.sin(td) * np.cos(pd)
    j = np.minimum((td / HALF_PI * nd).astype(np.intp), nd - 1)
    sep = np.degrees(2 * (j + 0.5) * HALF_PI / nd)
    below = (ci <= 0) | (co <= 0)
    near = ~below & (sep < model.min_separation_deg)
    far = ~below & ~near & (sep > arm.max)
    unreachable = []
    for n in np.nonzero(below | near | far)[0]:
        if below[n]:
            why = "the target puts the light or the camera below the horizon"
        elif near[n]:
            why = (f"its θd slice needs a light–camera separation of {sep[n]:.2f} deg, "
                   f"below the minimum {model.min_separation_deg:g} deg")
        else:
            why = f"its θd slice needs a light–camera separation of {sep[n]:.2f} deg, beyond the light arm's limit {arm.max:g} deg"
        unreachable.append({"target": int(n), "reason": why})
    ok = ~(below | near | far)
    poses = []
    for jj in np.unique(j[ok]):
        members = np.nonzero(ok & (j == jj))[0]
        poses.append({"slice": int(jj), "n_targets": int(members.size), "axes": {arm.name: float(sep[members[0]])}})
    return poses, unreachable


# -------------------------------------------------------------------- brackets
def _coarse_camera(camera, step: int = 8):
    w, h = max(2, camera.width // step), max(2, camera.height // step)
    sx, sy = w / camera.width, h / camera.height
    return replace(camera, width=w, height=h, fx=camera.fx * sx, fy=camera.fy * sy,
                   cx=(camera.cx + 0.5) * sx - 0.5, cy=(camera.cy + 0.5) * sy - 0.5)


def predicted_radiance(rig: RigFile, prior, pose) -> np.ndarray:
    """Predicted radiance (per channel) of the lit sample pixels on a coarse
    pixel grid, (n, 3): f · I · cos θi / r² with the rig's nominal light."""
    cam = _coarse_camera(rig.camera)
    g = rig.model.pixel_geometry(pose, cam)
    ok = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    f = prior.eval(g.wi[ok], g.wo[ok])
    I = np.asarray(rig.radiometry.light_intensity)
    return f * I * (g.wi[ok][:, 2] / g.light_distance[ok] ** 2)[:, None]


def _dn_for_snr(snr: float, k: float, read_e: float) -> float:
    """Signal (DN) at which e/sqrt(e + σr²) = snr, e = DN · k electrons."""
    s2 = snr * snr
    e = 0.5 * (s2 + math.sqrt(s2 * s2 + 4.0 * s2 * read_e * read_e))
    return e / k


def bracket_for(rig: RigFile, radiance: np.ndarray, opt: PlanOptions) -> tuple[list[float], int]:
    """The fewest exposures (seconds, longest first) that give every predicted
    pixel one unsaturated frame at the SNR; and the number of pixels no
    exposure in the camera's range can serve. A camera with discrete shutter
    speeds (the rig file's ``shutter_speeds_s``) gets only those: the greedy
    stabbing then takes the longest speed inside each interval, which is
    still the fewest."""
    rad = rig.radiometry
    S = np.asarray(rad.sensitivity)
    k = rad.electrons_per_dn / opt.gain
    full = (rig.white_level - rig.black_level) * (1.0 - opt.headroom)
    lo_dn = min(_dn_for_snr(opt.snr, k, rad.read_noise_e), full)
    rate = (radiance * S * opt.gain).reshape(-1)  # DN per second
    rate = rate[rate > 0]
    emin, emax = rig.exposure_range
    speeds = None if rig.shutter_speeds is None else np.asarray(rig.shutter_speeds, dtype=np.float64)
    if rate.size == 0:  # the prior predicts nothing lit: one frame at 10 ms (or the nearest the camera allows)
        t = min(max(0.01, emin), emax)
        return [float(speeds[np.argmin(np.abs(np.log(speeds / t)))]) if speeds is not None else t], 0
    rate = rate[rate >= rate.max() * opt.dynamic_range]
    t_lo, t_hi = lo_dn / rate, full / rate  # each pixel is served by t in [t_lo, t_hi]
    order = np.argsort(t_hi)
    t_lo, t_hi = t_lo[order], t_hi[order]
    chosen, unserved = [], 0
    covered = np.zeros(len(t_hi), dtype=bool)
    for n in range(len(t_hi)):
        if covered[n]:
            continue
        t = min(t_hi[n], emax)
        if speeds is not None:
            inside = speeds[(speeds <= t * (1 + 1e-12)) & (speeds >= t_lo[n] * (1 - 1e-12))]
            if inside.size:
                t = float(inside.max())
            else:  # no speed serves this pixel: the nearest one (in stops), counted as unserved
                t = float(speeds[np.argmin(np.abs(np.log(speeds / min(max(t_lo[n], emin), emax))))])
                unserved += 1
        elif t < emin or t < t_lo[n]:
            # too bright for the shortest exposure, or too dark for the longest
            t = min(max(t_lo[n], emin), emax)
            unserved += 1
        chosen.append(float(t))
        covered |= (t_lo <= t * (1 + 1e-12)) & (t <= t_hi * (1 + 1e-12))
        covered[n] = True
    return sorted(set(chosen), reverse=True), unserved


# ----------------------------------------------------------------------- order
class _MoveCost:
    """Rig time of moves between poses: the slowest axis's trapezoid plus its
    settling (kinematics.trapezoid_time, vectorised), computed for the pairs
    asked — never as an n × n matrix, which for a dense plan (stride 4,4,8:
    7,614 poses, 4 axes) would take gigabytes of temporaries."""

    def __init__(self, model, poses: list[dict], start: dict):
        names = list(model.axes)
        # row 0 is the start pose, rows 1..n the poses
        self.P = np.array([[start[k] for k in names]] + [[p[k] for k in names] for p in poses])
        specs = [model.axes[k] for k in names]
        self.v = np.array([s.max_speed for s in specs])
        self.a = np.array([s.acceleration for s in specs])
        self.settle = np.array([s.settle_s for s in specs])

    def __call__(self, i, j) -> np.ndarray:
        """Move times from rows i to rows j (broadcasting index arrays)."""
        d = np.abs(self.P[j] - self.P[i])
        ramp = self.v * self.v / self.a
        t = np.where(d >= ramp, d / self.v + self.v / self.a, 2.0 * np.sqrt(d / self.a))
        return np.max(np.where(d > 0, t + self.settle, 0.0), axis=-1)


def move_time_bound(model, poses: list[dict], start: dict) -> float:
    """A lower bound on the moving and settling time of any visiting order:
    every pose is entered once, from the start or from another pose, so the
    tour costs at least Σ_p min_{q ≠ p} t(q → p). O(n²) time, O(n) memory."""
    n = len(poses)
    if n == 0:
        return 0.0
    cost = _MoveCost(model, poses, start)
    rows = np.arange(n + 1)
    total = 0.0
    for p in range(1, n + 1):
        c = cost(rows, p)
        c[p] = np.inf  # not from itself
        total += float(np.min(c))
    return total


def order_poses(model, poses: list[dict], start: dict, window: int = 40, passes: int = 20) -> list[int]:
    """Visit order of ``poses`` from ``start``: nearest neighbour on rig time,
    then 2-opt moves (reversing a stretch of the tour) within ``window``.
    Memory is O(n): move times are computed per row and per window."""
    n = len(poses)
    if n <= 1:
        return list(range(n))
    cost = _MoveCost(model, poses, start)
    rows = np.arange(1, n + 1)
    left = np.ones(n, dtype=bool)
    tour = np.empty(n, dtype=np.intp)
    here = 0
    for step in range(n):
        c = np.where(left, cost(here, rows), np.inf)
        nxt = int(np.argmin(c))
        tour[step] = nxt
        left[nxt] = False
        here = nxt + 1
    for _ in range(passes):
        improved = False
        for i in range(n - 1):
            # reverse tour[i:j+1]: edges (prev, t[i]) and (t[j], t[j+1]) become (prev, t[j]) and (t[i], t[j+1])
            prev = 0 if i == 0 else tour[i - 1] + 1  # row of the pose before (0: the start)
            j = np.arange(i + 1, min(n, i + window))
            nxt = np.minimum(j + 1, n - 1)
            has_next = j + 1 < n
            tj, tn = tour[j] + 1, tour[nxt] + 1
            old = cost(prev, tour[i] + 1) + np.where(has_next, cost(tj, tn), 0.0)
            new = cost(prev, tj) + np.where(has_next, cost(tour[i] + 1, tn), 0.0)
            gain = old - new
            b = int(np.argmax(gain))
            if gain[b] > 1e-9:
                jj = j[b]
                tour[i : jj + 1] = tour[i : jj + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return [int(x) for x in tour]


# -------------------------------------------------------------------- estimate
def estimate(model, poses: list[dict], order: list[int], start: dict, readout_s: float) -> dict:
    """Rig time of a plan, split into moving, settling, exposing and read-out."""
    moving = settling = 0.0
    here = start
    for idx in order:
        there = poses[idx]["axes"]
        move = settle = 0.0
        for name, spec in model.axes.items():
            if name in there and there[name] != here.get(name, there[name]):
                t = trapezoid_time(there[name] - here[name], spec.max_speed, spec.acceleration)
                if t + spec.settle_s > move + settle:
                    move, settle = t, spec.settle_s
        moving += move
        settling += settle
        here = {**here, **there}
    frames = sum(len(p["bracket"]) for p in poses)
    exposing = float(sum(sum(p["bracket"]) for p in poses))
    readout = frames * readout_s
    total = moving + settling + exposing + readout
    return {"moving_s": moving, "settling_s": settling, "exposing_s": exposing, "readout_s": readout,
            "total_s": total, "frames": frames, "poses": len(poses),
            "exposure_fraction": exposing / total if total > 0 else 0.0}


# ------------------------------------------------------------------------ plan
def _prior(opt: PlanOptions):
    if opt.prior is None:
        return load_material(GENERIC_PRIOR, name="generic prior"), GENERIC_PRIOR
    from gonio.brdf.material import resolve_material

    path = resolve_material(opt.prior)
    doc = read_toml(path, "material")
    return load_material(doc, name=str(path)), doc


def make_plan(rig_spec: str, opt: PlanOptions) -> dict:
    """The plan (a JSON-serialisable dict) for a rig and a scheme."""
    rig = load_rig(rig_spec)
    targets = targets_for(opt)
    prior, prior_doc = _prior(opt)
    if isinstance(rig.model, Gonio4):
        poses, unreachable = _poses_gonio4(rig.model, targets)
    else:
        poses, unreachable = _poses_sphere(rig.model, targets, opt)
    home = rig.model.home_pose()
    unserved = 0
    for p in poses:
        full_pose = {**home, **p["axes"]}
        bracket, u = bracket_for(rig, predicted_radiance(rig, prior, full_pose), opt)
        p["bracket"] = [t for t in bracket for _ in range(max(1, opt.repeats))]
        unserved += u
    given = list(range(len(poses)))
    order = order_poses(rig.model, [{**home, **p["axes"]} for p in poses], home) if opt.optimise else given
    est = estimate(rig.model, poses, order, home, rig.readout_s)
    est_given = estimate(rig.model, poses, given, home, rig.readout_s)
    # the highest exposure fraction any order could reach on this rig
    floor = move_time_bound(rig.model, [{**home, **p["axes"]} for p in poses], home)
    busy = est["exposing_s"] + est["readout_s"]
    est["moving_settling_bound_s"] = floor
    est["exposure_fraction_bound"] = est["exposing_s"] / (floor + busy) if floor + busy > 0 else 0.0
    rig_bytes = Path(rig_source_path(rig_spec)).read_bytes()
    return {
        "format": PLAN_FORMAT,
        "version": PLAN_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "gonio_version": __version__,
        "rig": {"spec": str(rig_spec), "name": rig.name, "sha256": hashlib.sha256(rig_bytes).hexdigest()},
        "scheme": {"name": opt.scheme, "stride": list(opt.stride), "samples": opt.samples, "seed": opt.seed},
        "exposure": {"snr": opt.snr, "headroom": opt.headroom, "dynamic_range": opt.dynamic_range, "gain": opt.gain,
                     "repeats": opt.repeats,
                     "prior": prior_doc, "pixels_out_of_range": unserved},
        "n_targets": int(len(targets)),
        "unreachable": group_unreachable(unreachable),
        "poses": poses,
        "order": order,
        "estimate": est,
        "estimate_unordered": est_given,
    }


def _category(reason: str) -> str:
    if "horizon" in reason:
        return "below the horizon"
    if "separation" in reason:
        return "light–camera separation"
    return "axis limits"


def group_unreachable(items: list[dict]) -> dict:
    """Unreachable targets by constraint: count, the target indices, one reason
    in full (the targets themselves are regenerated from the scheme)."""
    out: dict[str, dict] = {}
    for it in items:
        g = out.setdefault(_category(it["reason"]), {"count": 0, "targets": [], "example": it["reason"]})
        g["count"] += 1
        g["targets"].append(int(it["target"]))
    return out


def plan_targets(plan: dict) -> np.ndarray:
    """The plan's targets (n, 3), regenerated from its scheme (deterministic)."""
    sc = plan["scheme"]
    t = targets_for(PlanOptions(sc["name"], tuple(sc["stride"]), sc["samples"], sc["seed"]))
    if len(t) != plan["n_targets"]:
        raise InputError("plan", f"the scheme gives {len(t)} targets, the plan says {plan['n_targets']}")
    return t


def rig_source_path(spec) -> Path:
    from gonio.rigfile import resolve_rig

    return resolve_rig(spec)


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
    if plan["exposure"].get("pixels_out_of_range"):
        lines.append(f"  note: {plan['exposure']['pixels_out_of_range']} predicted pixels need exposures outside "
                     "the camera's range")
    return lines
