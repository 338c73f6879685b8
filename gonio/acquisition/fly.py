"""Fly-scan plans: sweeps of the light arm at constant speed, frames taken while it moves.

Stop-and-go cannot be fast on these rigs: moving and settling take about 0.8 s a
pose on ``sim:gonio4`` against tens of milliseconds of exposure. A fly scan
(the beamline habit: an axis sweeps at constant speed while the camera takes
frame after frame) trades a bounded angular blur for that time (decision 0030).

A **sweep group** is a path of the sweeping axis (the light arm on both
reference rigs: the one axis whose motion changes only wi) with the other axes
fixed, and a bracket of exposures. Its frames are centred on ``first + k·step``
(k = 0 … frames − 1) for every exposure of the bracket: one sweep per exposure,
alternately forward and back, each at its own speed, so that frame k of every
exposure sees the same mid-exposure geometry and the reducer merges them as one
HDR bracket. The spacing ``|step|`` is the axis travel over which the sample's
(θh, θd, φd) move by at most the blur limit (the largest rate over the sample's
pixels, on a coarse pixel grid); exposure e's speed is
v_e = min(v_max, |step| / (t_e + read-out), v_fit), so that consecutive frames
fit back to back and the blur of one frame, rate · v_e · t_e < rate · |step| =
the limit. v_fit keeps the run-up and run-out (v²/2a, plus v · the axis's settle
time at constant speed) inside the axis's limits and the light–camera
separation: the ramps lie outside the measured range.

Brackets follow the path: the prior's predicted radiance is sampled along it,
each sample's bracket is planned on a third-of-a-stop grid of exposures, and the
path is cut into groups where the bracket changes (a dark tail does not slow the
whole sweep to its long exposure).

Where the paths go:

* ``Sphere`` — one frame holds a θd slice: one path of the arm over the
  targets' separations.
* ``Gonio4`` — with the sample fixed, the arm moves wi along the great circle
  through wo; an isotropic configuration is (θo, ψ, γ): the camera's polar
  angle in the sample frame, the circle's azimuth ψ about wo (0: toward the
  zenith and the mirror direction; ψ and −ψ are mirror images) and the
  separation γ = 2θd. The targets are grouped into cells of (θo, ψ) of about
  90° / n^⅓ (n targets, so a cell is as wide as their spacing); each cell's
  sweep is at its targets' mean (θo, ψ), its pose from the inverse kinematics,
  and covers their γ — or, with ``fly_range="full"``, every γ the arm reaches
  with the light above the sample's horizon (on the sphere: every separation).

Blur in φd is measured as the arc Δφd · sin θh: at θh = 0 an isotropic BRDF
does not depend on φd, so a change of φd there blurs nothing (and φd itself is
ill-conditioned there, kinematics' to_half_diff says why).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from gonio.acquisition.brackets import _coarse_camera, bracket_for, predicted_radiance
from gonio.acquisition.ordering import estimate, move_and_settle
from gonio.base.errors import InputError
from gonio.physics.geometry import from_half_diff, to_half_diff
from gonio.rigs.kinematics import Gonio4, Sphere, Unreachable, trapezoid_time

__all__ = ["MAX_BLUR_DEG", "MIN_BLUR_DEG", "MAX_SWEEP_FRAMES", "MAX_GROUP_FRAMES", "MAX_SWEEP_DEG", "blur_rates",
           "fly_groups", "frame_exposure_index", "sweep_schedule", "estimate_fly", "check_sweep", "third_stops"]

#: the blur limit, deg: above 10 deg a frame smears over ten θd bins of MERL's; below 0.01 deg the sweep would be
#: slower than stop-and-go on every rig (and finer than the smallest θh bins but one)
MIN_BLUR_DEG, MAX_BLUR_DEG = 0.01, 10.0
#: Bounds of what a plan file's sweep group may ask for, checked when the plan is read (planfile), before anything
#: is allocated: a sweep lies within one turn of its axis, so its frames are at most 360 deg apart and span at most
#: 360 deg; 100,000 frames space a turn 0.0036 deg apart, finer than the smallest blur limit (0.01 deg) needs at
#: the reference rigs' rates (at most 2 deg of angle a deg of the arm); a group's frames (frames × the bracket's
#: exposures: the engine lists them) at most ten such sweeps
MAX_SWEEP_FRAMES, MAX_GROUP_FRAMES, MAX_SWEEP_DEG = 100_000, 1_000_000, 360.0
#: the step (deg of the axis) of the finite difference of the angles' rates
_DELTA_DEG = 0.05
#: the measured range stays this far (deg) inside the arm's limits and separation: room for a ramp (at 3 deg/s on
#: the reference rigs' arm; a segment there sweeps no faster)
_EDGE_DEG = 1.0
#: where along a path the prior's radiance is predicted for the brackets (deg of the axis)
_BRACKET_STEP_DEG = 4.0


def third_stops(lo: float, hi: float) -> tuple[float, ...]:
    """Exposures on the third-of-a-stop grid 2^(k/3) s within [lo, hi] (cameras' own steps)."""
    k0, k1 = math.ceil(3 * math.log2(lo) - 1e-9), math.floor(3 * math.log2(hi) + 1e-9)
    return tuple(2.0 ** (k / 3) for k in range(k0, k1 + 1))


def _coarse(rig, step: int = 32):
    return _coarse_camera(rig.camera, step)


def _angles(rig, cam, pose):
    g = rig.model.pixel_geometry(pose, cam)
    ok = g.hit & (g.wi[..., 2] > 0) & (g.wo[..., 2] > 0)
    th, _, td, pd = to_half_diff(g.wi, g.wo)
    return ok, th, td, pd


def blur_rates(rig, pose: dict, axis: str, cam=None) -> np.ndarray:
    """(3,) the largest rates (deg of angle per deg of ``axis``) of θh, θd and φd · sin θh over the sample's
    pixels (a coarse grid of them) at ``pose``, by a central difference of ±0.025 deg."""
    cam = cam or _coarse(rig)
    a = {**pose, axis: pose[axis] - 0.5 * _DELTA_DEG}
    b = {**pose, axis: pose[axis] + 0.5 * _DELTA_DEG}
    ok1, h1, d1, p1 = _angles(rig, cam, a)
    ok2, h2, d2, p2 = _angles(rig, cam, b)
    ok = ok1 & ok2
    if not ok.any():
        return np.zeros(3)
    dp = np.mod(p2[ok] - p1[ok] + 0.5 * math.pi, math.pi) - 0.5 * math.pi  # φd folds to [0, π): a modular difference
    rates = np.stack((np.abs(h2[ok] - h1[ok]), np.abs(d2[ok] - d1[ok]),
                      np.abs(dp) * np.sin(0.5 * (h1[ok] + h2[ok]))), axis=-1) / math.radians(_DELTA_DEG)
    return rates.max(axis=0)


def frame_exposure_index(group: dict, e: int, k: int) -> int:
    """The journal's exposure index of frame k of exposure e of a sweep group: e · frames + k."""
    return e * int(group["frames"]) + k


def sweep_schedule(group: dict, e: int, ks, axis_spec, readout_s: float) -> dict:
    """How exposure e of a group sweeps over frames ``ks`` (consecutive indices, in that exposure's direction):
    ``start`` (run-up position, at rest), ``end`` (run-out position), ``speed``, ``direction`` (±1), and per
    frame ``offsets`` (s from the sweep's start to the exposure's start: the ramp, then the constant speed) and
    ``starts`` (the arm's position there)."""
    t = float(group["bracket"][e])
    v = float(group["speeds"][e])
    a = axis_spec.acceleration
    ks = list(ks)
    step = float(group["step"])
    d = math.copysign(1.0, step) * (1.0 if e % 2 == 0 else -1.0)
    ramp = ramp_length(v, axis_spec)
    c = [float(group["first"]) + k * step for k in ks]
    s0 = c[0] - d * 0.5 * v * t  # the first frame's exposure starts here
    s1 = c[-1] + d * 0.5 * v * t  # the last one's ends here
    start, end = s0 - d * ramp, s1 + d * ramp
    acc_len = v * v / (2 * a)
    starts = [ci - d * 0.5 * v * t for ci in c]  # where each frame's exposure starts
    offsets = [v / a + (abs(si - start) - acc_len) / v for si in starts]
    return {"start": start, "end": end, "speed": v, "direction": d, "offsets": offsets, "starts": starts,
            "duration": trapezoid_time(end - start, v, a)}


def ramp_length(v: float, spec) -> float:
    """The run-up (or run-out) of a sweep at speed v: v²/2a to reach it, then v · settle_s at constant speed for
    the mechanics to settle at that speed before the first frame."""
    return v * v / (2 * spec.acceleration) + v * spec.settle_s


def _fit_speed(room: float, spec) -> float:
    """The fastest speed whose ramp fits in ``room`` deg (solve v²/2a + v s = room)."""
    if room <= 0:
        return 0.0
    a, s = spec.acceleration, spec.settle_s
    return (-s + math.sqrt(s * s + 2 * room / a)) * a


def _axis_room(model, axis: str) -> tuple[float, float, float]:
    """(lo, hi, keep-out) of the light arm's travel: its limits and the minimum separation about 0."""
    spec = model.axes[axis]
    return spec.min, spec.max, float(model.min_separation_deg)


def _room(model, axis, lo_meas, hi_meas):
    """The room for the ramps below and above a measured range [lo, hi] of the arm (one side of the camera)."""
    amin, amax, sep = _axis_room(model, axis)
    if lo_meas > 0:
        return lo_meas - max(amin, sep), amax - hi_meas
    return lo_meas - amin, min(amax, -sep) - hi_meas


def _bracket_groups(rig, prior, opt, fixed, axis, lo, hi, step, rate, targets_note):
    """The path [lo, hi] of ``axis`` cut into sweep groups of one bracket each (see the module docstring).

    The prior's radiance is predicted every few degrees along the path; walking along it, the next stretch
    joins the current group when one bracket planned for both (over their pixels together) costs less rig
    time than two groups, each with its own ramps and settling — so a dark tail does not slow a bright
    stretch to its long exposure, and a path of slowly changing brightness stays one group."""
    model = rig.model
    spec = model.axes[axis]
    home = model.home_pose()
    # frame centres at most ``step`` apart, the ends kept
    n = max(1, int(math.ceil((hi - lo) / step - 1e-9)) + 1) if hi > lo else 1
    centres = np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])
    # the spacing (a single frame: the nominal one, which still bounds its speed by the blur limit)
    step_used = float(centres[1] - centres[0]) if n > 1 else step
    speeds = rig.shutter_speeds or third_stops(*rig.exposure_range)
    r2 = replace(rig, shutter_speeds=tuple(speeds))
    m = max(2, int(math.ceil((hi - lo) / _BRACKET_STEP_DEG)) + 1)
    samples = np.linspace(lo, hi, m)
    S = np.asarray(rig.radiometry.sensitivity, dtype=np.float64)
    rads = []
    for s in samples:  # each position's own dynamic range (of its brightest pixel), as its pose's bracket would have
        r = predicted_radiance(rig, prior, {**home, **fixed, axis: float(s)}, step=16)
        keep = r * S >= (r * S).max(initial=0.0) * opt.dynamic_range
        rads.append(np.where(keep, r, 0.0))
    opt = replace(opt, dynamic_range=1e-300)  # applied above, position by position
    nearest = np.clip(np.rint((centres - lo) / max(hi - lo, 1e-12) * (m - 1)).astype(int), 0, m - 1)
    n_at = np.bincount(nearest, minlength=m)
    overhead = 2.0 * spec.max_speed / spec.acceleration + 2.0 * spec.settle_s  # ramps and settling of one sweep

    def period(t):
        return frame_period(t, rig.readout_s, rig.overlapped_readout)

    def plan(i0, i1):
        b, u = bracket_for(r2, np.concatenate(rads[i0:i1 + 1]), opt)
        b = [t for t in b for _ in range(max(1, opt.repeats))]
        frames = int(n_at[i0:i1 + 1].sum())
        return b, u, sum(frames * period(t) + overhead for t in b) if frames else 0.0

    spans = []
    i0, (b0, u0, c0) = 0, plan(0, 0)
    for i in range(1, m):
        bi, ui, ci = plan(i, i)
        bm, um, cm = plan(i0, i)
        if cm <= c0 + ci:
            b0, u0, c0 = bm, um, cm
        else:
            spans.append((i0, i - 1, b0, u0))
            i0, b0, u0, c0 = i, bi, ui, ci
    spans.append((i0, m - 1, b0, u0))
    groups, unserved = [], 0
    amin, amax, sep = _axis_room(model, axis)
    bottom, top = (max(amin, sep), amax) if lo > 0 else (amin, min(amax, -sep))
    for i0, i1, bracket, u in spans:
        sel = (nearest >= i0) & (nearest <= i1)
        if not sel.any():
            continue
        # the frames too near an end of the arm's travel for the ramp at the bracket's fastest speed form groups of
        # their own (swept slower, so their ramps fit): the rest of the stretch keeps its speed
        v_need = max(min(spec.max_speed, max(step_used, 1e-9) / period(t)) for t in bracket)
        need = ramp_length(v_need, spec) + 0.5 * v_need * max(bracket)
        c = centres[sel]
        for part in (c[c < bottom + need], c[(c >= bottom + need) & (c <= top - need)], c[c > top - need]):
            if part.size == 0:
                continue
            g = _group(model, spec, axis, fixed, part, step_used, bracket, rate, period)
            if g is not None:
                g.update(targets_note)
                groups.append(g)
        unserved += u
    return groups, unserved


def _group(model, spec, axis, fixed, centres, step, bracket, rate, period):
    lo, hi = float(centres.min()), float(centres.max())
    room_lo, room_hi = _room(model, axis, lo, hi)
    speeds, blur = [], np.zeros(3)
    for t in bracket:
        room = min(room_lo, room_hi) - 1e-6  # a micro-degree inside: the run-up lands within the limit, not on it
        # the fastest v with ramp(v) + v t / 2 (the half frame beyond the last centre) within the room
        v_fit = _fit_speed(room, replace(spec, settle_s=spec.settle_s + 0.5 * t))
        # a part in a billion under the frame period: frames spaced exactly one read-out apart would otherwise
        # ask the camera for a frame a rounding error before its read-out ends
        v = min(spec.max_speed, abs(step) / (period(t) * (1.0 + 1e-9)), v_fit)
        if not v > 0:
            return None
        speeds.append(v)
        blur = np.maximum(blur, rate * v * t)
    return {"kind": "sweep", "axis": axis, "axes": {**fixed, axis: lo}, "first": lo, "step": abs(step) if
            len(centres) > 1 else 0.0, "frames": int(len(centres)), "bracket": bracket, "speeds": speeds,
            "rate": [float(x) for x in rate], "blur_deg": {"theta_h": float(blur[0]), "theta_d": float(blur[1]),
                                                            "phi_d": float(blur[2])}}


def fly_groups(rig, targets, prior, opt, max_blur: float, poses_gonio4, poses_sphere):
    """(sweep groups, unreachable targets, unserved pixels) of a fly plan (see the module docstring);
    ``poses_gonio4`` and ``poses_sphere``: the planner's targets-to-poses, whose unreachable targets a fly plan
    shares."""
    model = rig.model
    axis = model.role("light_arm").name
    home = model.home_pose()
    cam = _coarse(rig)
    if isinstance(model, Sphere):
        poses, unreachable = poses_sphere(model, targets, opt)
        if not poses:
            return [], unreachable, 0
        seps = [p["axes"][axis] for p in poses]
        lo, hi = min(seps), max(seps)
        half_slice = 1.0  # a θd slice of MERL's is 1 deg of θd, 2 deg of separation: cover the end slices whole
        amin, amax, sep = _axis_room(model, axis)
        lo, hi = max(lo - half_slice, sep + _EDGE_DEG), min(hi + half_slice, amax - _EDGE_DEG)
        if opt.fly_range == "full":  # every separation the arm reaches, not only the targets' slices
            lo, hi = sep + _EDGE_DEG, amax - _EDGE_DEG
        rate = np.max([blur_rates(rig, {**home, axis: float(a)}, axis, cam) for a in np.linspace(lo, hi, 9)], axis=0)
        step = max_blur / max(float(rate.max()), 1e-9)
        groups, unserved = _bracket_groups(rig, prior, opt, {}, axis, lo, hi, step, rate,
                                           {"n_targets": int(sum(p["n_targets"] for p in poses))})
        return groups, unreachable, unserved
    if not isinstance(model, Gonio4):  # pragma: no cover - the rig files know two kinematics
        raise InputError("--fly", f"no fly scan for {type(model).__name__} rigs")
    reach, unreachable = poses_gonio4(model, targets)
    ids = np.array([p["targets"][0] for p in reach], dtype=np.intp)
    if ids.size == 0:
        return [], unreachable, 0
    wi, wo = (np.asarray(x, dtype=np.float64) for x in from_half_diff(targets[ids, 0], targets[ids, 1],
                                                                       targets[ids, 2], np.zeros(ids.size)))
    theta_o = np.arccos(np.clip(wo[:, 2], -1.0, 1.0))
    gamma = np.arccos(np.clip(np.einsum("ij,ij->i", wi, wo), -1.0, 1.0))
    phi_o = np.arctan2(wo[:, 1], wo[:, 0])
    c, s = np.cos(-phi_o), np.sin(-phi_o)
    wi_r = np.stack((c * wi[:, 0] - s * wi[:, 1], s * wi[:, 0] + c * wi[:, 1], wi[:, 2]), axis=-1)
    wo_r = np.stack((np.sin(theta_o), np.zeros_like(theta_o), np.cos(theta_o)), axis=-1)
    u = wi_r - np.cos(gamma)[:, None] * wo_r
    u /= np.maximum(np.linalg.norm(u, axis=-1), 1e-300)[:, None]
    e_t = np.stack((-np.cos(theta_o), np.zeros_like(theta_o), np.sin(theta_o)), axis=-1)
    psi = np.arctan2(np.abs(u[:, 1]), np.einsum("ij,ij->i", u, e_t))  # [0, π]: ψ and −ψ are mirror images
    cell = math.radians(90.0) / max(1.0, round(ids.size ** (1.0 / 3.0)))
    key_t = np.minimum((theta_o / cell).astype(int), int(math.ceil(0.5 * math.pi / cell)) - 1)
    key_p = np.minimum((psi / cell).astype(int), int(math.ceil(math.pi / cell)) - 1)
    groups, unserved = [], 0
    current = home
    for kt, kp in sorted(set(zip(key_t.tolist(), key_p.tolist()))):
        m = (key_t == kt) & (key_p == kp)
        to, ps = float(theta_o[m].mean()), float(psi[m].mean())
        g_lo, g_hi = float(gamma[m].min()), float(gamma[m].max())
        wo_c = np.array([math.sin(to), 0.0, math.cos(to)])
        u_c = math.cos(ps) * np.array([-math.cos(to), 0.0, math.sin(to)]) + math.sin(ps) * np.array([0.0, 1.0, 0.0])
        g_mid = 0.5 * (g_lo + g_hi)
        wi_c = math.cos(g_mid) * wo_c + math.sin(g_mid) * u_c
        th, ph, td, pd = to_half_diff(wi_c, wo_c)
        try:
            pose = model.inverse(float(th), float(td), float(pd), None, current=current)
        except Unreachable:
            for n in ids[m]:
                unreachable.append({"target": int(n), "reason": "its fly-scan cell's sweep pose is beyond the axis "
                                    "limits"})
            continue
        sign = 1.0 if pose[axis] > 0 else -1.0
        # γ along the circle where wi stays above the horizon: wi_z(γ) = cos γ wo_z + sin γ u_z > 0
        # = |(wo_z, u_z)| cos(γ − β), β = atan2(u_z, wo_z): positive for γ < β + π/2
        g_top = math.atan2(u_c[2], wo_c[2]) + 0.5 * math.pi
        amin, amax, sep = _axis_room(model, axis)
        top = (amax if sign > 0 else -amin) - _EDGE_DEG
        if opt.fly_range == "full":
            # the whole circle the arm reaches with wi above the horizon: a frame on a sweep costs its exposure
            # only, the ramps and the move to the cell are paid once
            lo_d, hi_d = sep + _EDGE_DEG, min(math.degrees(g_top) - 0.5, top)
        else:  # the cell's targets' γ
            lo_d = max(math.degrees(g_lo), sep + _EDGE_DEG)
            hi_d = min(math.degrees(g_hi), math.degrees(g_top) - 0.5, top)
        if hi_d < lo_d:
            hi_d = lo_d
        fixed = {k: v for k, v in pose.items() if k != axis}
        mid = {**home, **pose}
        rate = np.max([blur_rates(rig, {**mid, axis: sign * a}, axis, cam) for a in np.linspace(lo_d, hi_d, 3)],
                      axis=0)
        step = max_blur / max(float(rate.max()), 1e-9)
        # pad the ends by half a frame spacing (the targets sit inside the frames' span), within the room
        lo_d, hi_d = max(lo_d - 0.5 * step, sep + _EDGE_DEG), max(min(hi_d + 0.5 * step, top), lo_d)
        lo_a, hi_a = (lo_d, hi_d) if sign > 0 else (-hi_d, -lo_d)
        gs, un = _bracket_groups(rig, prior, opt, fixed, axis, lo_a, hi_a, step, rate,
                                 {"targets": [int(n) for n in ids[m]]})
        groups += gs
        unserved += un
        current = {**home, **pose}
    return groups, unreachable, unserved


def frame_period(t: float, readout_s: float, overlapped: bool) -> float:
    """The shortest time from one frame's start to the next's: exposure + read-out, or with an overlapped
    read-out (the next frame exposes while the last is read) the longer of the two."""
    return max(t, readout_s) if overlapped else t + readout_s


def check_sweep(model, group: dict, readout_s: float, max_blur: float, where: str, source: str,
                overlapped: bool = False) -> None:
    """A sweep group against the rig: its run-ups and run-outs within the axis's limits and separation, its
    speeds within the axis's, its frames back to back at most, and each exposure's blur within the plan's
    limit (rate · speed · exposure). InputError names the field."""
    axis = group["axis"]
    if axis not in model.axes:
        raise InputError(source, f"no axis {axis!r} on this rig", field=f"{where}.axis")
    spec = model.axes[axis]
    home = model.home_pose()
    step = float(group["step"])
    rate = np.asarray(group["rate"], dtype=np.float64)
    for e, (t, v) in enumerate(zip(group["bracket"], group["speeds"])):
        if not 0 < v <= spec.max_speed * (1 + 1e-9):
            raise InputError(source, f"sweep speed {v:g} deg/s outside (0, {spec.max_speed:g}] of axis {axis}",
                             field=f"{where}.speeds[{e}]")
        blur = float(np.max(rate * v * t))
        if blur > max_blur * (1 + 1e-9):
            raise InputError(source, f"exposure {t:g} s at {v:g} deg/s blurs a frame by {blur:.4g} deg, beyond the "
                             f"plan's limit of {max_blur:g} deg; plan again (gonio plan --fly --max-blur)",
                             field=f"{where}.speeds[{e}]")
        if group["frames"] > 1 and abs(step) / v < frame_period(t, readout_s, overlapped) - 1e-9:
            raise InputError(source, f"frames every {abs(step) / v:.4g} s cannot hold an exposure of {t:g} s and "
                             f"the read-out of {readout_s:g} s" + (" (overlapped)" if overlapped else ""),
                             field=f"{where}.speeds[{e}]")
        sch = sweep_schedule(group, e, range(group["frames"]) if e % 2 == 0 else
                             range(group["frames"] - 1, -1, -1), spec, readout_s)
        if spec.role == "light_arm" and (sch["start"] > 0) != (sch["end"] > 0):
            raise InputError(source, f"the sweep runs the light arm from {sch['start']:.4f} to {sch['end']:.4f} deg, "
                             "through the camera (the arm cannot pass it); a sweep stays on one side",
                             field=where)
        for end in (sch["start"], sch["end"]):
            try:
                model.check_pose({**home, **group["axes"], axis: end})
            except Unreachable as err:
                raise InputError(source, f"the sweep's run-up or run-out: {err}", field=where) from None


def estimate_fly(model, entries: list[dict], order: list[int], start: dict, readout_s: float,
                 overlapped: bool = False) -> dict:
    """Rig time of a plan that holds sweep groups (and poses): the estimate's keys of
    :func:`gonio.acquisition.ordering.estimate` plus ``sweeps``, ``blur_deg`` (the largest per frame) and
    ``cruise_s`` (constant speed neither exposing nor reading out, inside ``moving_s``)."""
    moving = settling = exposing = readout = cruise = 0.0
    frames = sweeps = 0
    blur = {"theta_h": 0.0, "theta_d": 0.0, "phi_d": 0.0}
    here = dict(start)

    def go(there):
        nonlocal moving, settling, here
        move, settle = move_and_settle(model, here, there)
        moving += move
        settling += settle
        here = {**here, **there}

    for idx in order:
        p = entries[idx]
        if p.get("kind") != "sweep":  # a pose at rest: the stop-and-go estimate's own accounting
            e1 = estimate(model, [p], [0], here, readout_s, overlapped)
            moving, settling = moving + e1["moving_s"], settling + e1["settling_s"]
            exposing, readout, frames = exposing + e1["exposing_s"], readout + e1["readout_s"], frames + e1["frames"]
            here = {**here, **p["axes"]}
            continue
        spec = model.axes[p["axis"]]
        n = int(p["frames"])
        for e, t in enumerate(p["bracket"]):
            ks = range(n) if e % 2 == 0 else range(n - 1, -1, -1)
            sch = sweep_schedule(p, e, ks, spec, readout_s)
            go({**p["axes"], p["axis"]: sch["start"]})
            # between two frames' exposures the camera reads out for at most the read-out time (all of it
            # when it cannot expose meanwhile: the period then holds it); the rest of the gap is cruising
            gap = abs(float(p["step"])) / sch["speed"] - t if n > 1 else readout_s
            read = n * (min(readout_s, gap) if overlapped else readout_s)
            moving += sch["duration"] - n * t - read
            cruise += sch["duration"] - n * t - read - 2 * sch["speed"] / spec.acceleration
            settling += spec.settle_s
            if not overlapped:  # the last frame's read-out, where it outlasts the run-out and its settling
                settling += max(0.0, readout_s - (2.0 * spec.settle_s + sch["speed"] / spec.acceleration))
            exposing += n * t
            readout += read
            frames += n
            sweeps += 1
            here = {**here, p["axis"]: sch["end"]}
        for k in blur:
            blur[k] = max(blur[k], p["blur_deg"][k])
    total = moving + settling + exposing + readout
    return {"moving_s": moving, "settling_s": settling, "exposing_s": exposing, "readout_s": readout,
            "total_s": total, "frames": frames, "poses": len(entries), "sweeps": sweeps, "cruise_s": max(cruise, 0.0),
            "blur_deg": blur, "exposure_fraction": exposing / total if total > 0 else 0.0}
