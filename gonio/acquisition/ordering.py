"""Visiting order and rig time of a plan's poses.

Order: nearest neighbour on rig time (the slowest axis's trapezoidal move plus
its settling, :func:`gonio.rigs.kinematics.trapezoid_time`), improved by 2-opt
on a window of the tour; a lower bound on the moving and settling time of any
order; the estimate of a plan's rig time split into moving, settling, exposing
and read-out. Pure: nothing here touches a device.
"""

from __future__ import annotations

import numpy as np

from gonio.rigs.kinematics import trapezoid_time

__all__ = ["estimate", "move_and_settle", "move_time_bound", "order_poses"]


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
def move_and_settle(model, here: dict, there: dict) -> tuple[float, float]:
    """(moving, settling) seconds of the rest-to-rest move from ``here`` to ``there``: the slowest axis's
    trapezoid and its settling (the axes move together)."""
    move = settle = 0.0
    for name, spec in model.axes.items():
        if name in there and there[name] != here.get(name, there[name]):
            t = trapezoid_time(there[name] - here[name], spec.max_speed, spec.acceleration)
            if t + spec.settle_s > move + settle:
                move, settle = t, spec.settle_s
    return move, settle


def estimate(model, poses: list[dict], order: list[int], start: dict, readout_s: float,
             overlapped: bool = False) -> dict:
    """Rig time of a plan, split into moving, settling, exposing and read-out. ``overlapped``: the camera
    exposes while it reads out the last frame, so a frame waits only for what of that read-out its own
    exposure (or the move before it) does not cover."""
    moving = settling = readout = 0.0
    here = start
    for idx in order:
        there = poses[idx]["axes"]
        move, settle = move_and_settle(model, here, there)
        moving += move
        settling += settle
        here = {**here, **there}
        if overlapped:
            gap = move + settle  # the last pose's last read-out runs during the move
            for t in poses[idx]["bracket"]:
                readout += max(0.0, readout_s - t - gap)
                gap = 0.0
    frames = sum(len(p["bracket"]) for p in poses)
    exposing = float(sum(sum(p["bracket"]) for p in poses))
    if not overlapped:
        readout = frames * readout_s
    total = moving + settling + exposing + readout
    return {"moving_s": moving, "settling_s": settling, "exposing_s": exposing, "readout_s": readout,
            "total_s": total, "frames": frames, "poses": len(poses),
            "exposure_fraction": exposing / total if total > 0 else 0.0}
