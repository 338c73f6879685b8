"""Rig geometry: forward and inverse kinematics of the reference rigs.

World frame (metres): the sample centre is the origin, +z is up. The camera is
fixed on the +x axis at ``camera_distance`` and looks at the origin (image
right = +y, image down = -z). The light sits on an arm that rotates about the
vertical axis through the sample centre, at ``light_distance`` in the
horizontal plane: at arm angle a it is at light_distance · (cos a, sin a, 0),
so a = 0 would put it in front of the camera and |a| is the light–camera
separation seen from the sample.

``Gonio4`` — a flat sample on a three-axis stage: ``yaw`` (a turntable about
world z), ``tilt`` (about the turntable's horizontal y axis) and ``spin``
(about the sample normal), plus the light arm. The sample's local frame
(z = normal) is R = Rz(yaw) · Ry(tilt) · R_home · Rz(spin), with R_home
turning local z to world +x (the sample faces the camera at the home pose),
local x to world +y and local y to world +z. The normal is then
(cos yaw cos tilt, sin yaw cos tilt, -sin tilt): every direction of the
sphere, and spin turns the sample about it (the φh of an anisotropic target).

``Sphere`` — a spherical sample and the light arm: the image-based layout of
the MERL measurements (Matusik et al. 2003; Marschner et al. 1999), where one
frame holds a whole slice of the BRDF.

Angles are in degrees at the interface (axis positions), radians inside.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gonio.base.errors import GonioError
from gonio.physics.geometry import dot, from_half_diff, normalize, to_half_diff

__all__ = [
    "trapezoid_time",
    "AxisSpec",
    "CameraModel",
    "PixelGeometry",
    "Unreachable",
    "RigModel",
    "Gonio4",
    "Sphere",
    "rot_x",
    "rot_y",
    "rot_z",
]

R_HOME = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # columns: local x, y, z in world


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def trapezoid_time(distance: float, max_speed: float, acceleration: float) -> float:
    """Duration (s) of a rest-to-rest move with a trapezoidal speed profile, or
    a triangular one when the move is too short to reach ``max_speed``.

    >>> trapezoid_time(10.0, 5.0, 10.0)   # 0.5 s up, 1.5 s cruise, 0.5 s down
    2.5
    """
    d = abs(distance)
    if d == 0:
        return 0.0
    if d >= max_speed * max_speed / acceleration:
        return d / max_speed + max_speed / acceleration
    return 2.0 * math.sqrt(d / acceleration)


class Unreachable(GonioError):
    """A target the rig cannot reach; says which constraint refuses it."""


@dataclass(frozen=True)
class AxisSpec:
    """An axis as the rig file describes it (degrees, deg/s, deg/s², s)."""

    name: str
    role: str
    min: float
    max: float
    max_speed: float
    acceleration: float
    settle_s: float = 0.0
    home: float = 0.0

    def move_time(self, a: float, b: float) -> float:
        """Duration of a move from a to b degrees, settling included (0 if a = b)."""
        return trapezoid_time(b - a, self.max_speed, self.acceleration) + (self.settle_s if a != b else 0.0)


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with radial distortion parameters (OpenCV's k1, k2).

    ``fx``, ``fy``, ``cx``, ``cy`` in pixels; pixel (u, v) has its centre at
    integer coordinates. The camera sits at ``position`` and looks along
    ``forward`` with ``right`` and ``down`` spanning the image.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    down: np.ndarray
    k1: float = 0.0
    k2: float = 0.0

    @classmethod
    def looking_at_origin(cls, width, height, fx, fy=None, cx=None, cy=None, distance=1.0, k1=0.0, k2=0.0):
        """The reference rigs' camera: on +x at ``distance``, image right = +y, down = -z."""
        return cls(
            int(width), int(height), float(fx), float(fy if fy is not None else fx),
            float(cx if cx is not None else (width - 1) / 2), float(cy if cy is not None else (height - 1) / 2),
            np.array([distance, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
            np.array([0.0, 0.0, -1.0]), float(k1), float(k2),
        )

    def __getstate__(self):
        """Pickled (a Dask task's argument) without the cached rays (45 MB for the whole image at 1.4 MP,
        computed again by the receiver the first time it asks)."""
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def rays(self, u=None, v=None, window=None):
        """Unit ray directions (world) through pixel centres, shape (h, w, 3)
        (or of the broadcast shape of ``u``, ``v``), and the pixel solid angle
        (sr) of each: (1/(fx fy)) cos³ of the angle to the optical axis.

        ``window`` = (y0, y1, x0, x1): only the pixels of rows y0..y1-1 and
        columns x0..x1-1 (half-open, within the image), shape (y1-y0, x1-x0, 3):
        bit for bit the crop of the whole image's rays.

        Distortion: the normalised image point (x, y) seen at a pixel is the
        distorted image of the ray; the ray is found by inverting
        x_d = x (1 + k1 r² + k2 r⁴) with fixed-point iterations (OpenCV's
        undistortPoints does the same), skipped when k1 = k2 = 0.

        The rays of the whole image (no ``u``, ``v``) or of a window are
        cached, the most recent window's only, and returned read-only: every
        capture at a pose, or every pose of a sphere, shares them.
        """
        if u is None:
            win = (0, self.height, 0, self.width) if window is None else self.check_window(window)
            cached = self.__dict__.get("_window_rays")  # see __getstate__
            if cached is None or cached[0] != win:
                y0, y1, x0, x1 = win
                v, u = np.mgrid[y0:y1, x0:x1].astype(np.float64)
                cached = (win, self._rays(u, v))
                for a in cached[1]:
                    a.flags.writeable = False
                object.__setattr__(self, "_window_rays", cached)  # a cache, not state: fields are frozen
            return cached[1]
        if window is not None:
            raise ValueError("rays: give pixel coordinates (u, v) or a window, not both")
        return self._rays(u, v)

    def check_window(self, window) -> tuple[int, int, int, int]:
        """``window`` as a tuple of ints (y0, y1, x0, x1), checked to lie in the image."""
        y0, y1, x0, x1 = (int(x) for x in window)
        if not (0 <= y0 <= y1 <= self.height and 0 <= x0 <= x1 <= self.width):
            raise ValueError(f"window {tuple(window)} is not within the {self.width} x {self.height} image "
                             "(y0, y1, x0, x1 with 0 <= y0 <= y1 <= height, 0 <= x0 <= x1 <= width)")
        return (y0, y1, x0, x1)

    def project(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, z) of world points (..., 3): pixel coordinates by the forward
        model (pinhole, then x_d = x (1 + k1 r² + k2 r⁴)) and the depth along
        the optical axis (the point is behind the camera where z <= 0; u, v are
        then meaningless)."""
        x, y, z = self._normalised(points)
        return (*self._distort(x, y), z)

    def _normalised(self, points):
        q = np.asarray(points, dtype=np.float64) - self.position
        z = q @ self.forward
        zs = np.where(z > 0, z, 1.0)
        return (q @ self.right) / zs, (q @ self.down) / zs, z

    def _distort(self, x, y):
        if self.k1 or self.k2:
            r2 = x * x + y * y
            s = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            x, y = x * s, y * s
        return self.cx + self.fx * x, self.cy + self.fy * y

    def undistorted_radius_limit(self) -> float:
        """The largest undistorted normalised radius r any pixel's ray has,
        when the distortion is well behaved over the image: the forward model
        increasing in r up to there and the fixed-point inversion of
        :meth:`rays` converged (to a hundredth of a pixel) at every radius
        the image holds; ``inf`` without distortion, ``nan`` where it is not
        well behaved (a window must then be the whole image)."""
        if not (self.k1 or self.k2):
            return math.inf
        cached = self.__dict__.get("_radius_limit")
        if cached is not None:
            return cached
        cx, cy = (np.array([0.0, self.width - 1.0]) - self.cx) / self.fx, (np.array([0.0, self.height - 1.0]) - self.cy) / self.fy
        rd_max = float(np.sqrt(np.max(cx**2) + np.max(cy**2)))  # the farthest pixel is a corner
        rd = np.linspace(0.0, rd_max, 4097)
        r = rd
        for _ in range(20):  # as _rays does, radially (x and y scale alike)
            r2 = r * r
            r = rd / (1.0 + self.k1 * r2 + self.k2 * r2 * r2)
        r2 = r * r
        fwd = r * (1.0 + self.k1 * r2 + self.k2 * r2 * r2)
        slope = 1.0 + 3.0 * self.k1 * r2 + 5.0 * self.k2 * r2 * r2
        f = max(self.fx, self.fy)
        good = bool(np.all(np.isfinite(r)) and np.all(np.abs(fwd - rd) * f < 0.01) and np.all(slope > 0)
                    and np.all(np.diff(r) > 0))
        out = float(r[-1]) if good else math.nan
        object.__setattr__(self, "_radius_limit", out)
        return out

    def outline_window(self, points, margin: int = 2):
        """A conservative pixel bounding box (y0, y1, x0, x1) of the image of a
        region whose outline (its image's boundary) ``points`` (n, 3, world)
        sample densely, padded by ``margin`` pixels and clipped to the image;
        the whole image when a point is behind the camera or the distortion is
        not well behaved over the image (:meth:`undistorted_radius_limit`).
        The region must be one whose image is bounded by its outline's (a
        flat convex shape, a sphere's silhouette)."""
        full = (0, self.height, 0, self.width)
        x, y, z = self._normalised(points)
        if not np.all(z > 1e-9 * np.max(np.abs(z), initial=1.0)):
            return full
        limit = self.undistorted_radius_limit()
        if math.isnan(limit):
            return full
        if math.isfinite(limit):
            # No pixel's ray lies beyond the limit: the pixels that see the region see its part inside the disk
            # r <= limit, whose boundary is the outline's part inside it and arcs of the disk's edge, each the
            # radial projection of an outline point beyond (the ray from the axis through it leaves the region
            # there). So the outline's points are drawn in to the disk's edge, where the forward model holds.
            r = np.hypot(x, y)
            k = np.where(r > limit, limit / np.where(r > limit, r, 1.0), 1.0)
            x, y = x * k, y * k
        u, v = self._distort(x, y)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
            return full
        m = int(margin)
        x0 = int(np.clip(math.floor(float(u.min())) - m, 0, self.width))
        x1 = int(np.clip(math.floor(float(u.max())) + 1 + m, 0, self.width))
        y0 = int(np.clip(math.floor(float(v.min())) - m, 0, self.height))
        y1 = int(np.clip(math.floor(float(v.max())) + 1 + m, 0, self.height))
        if x0 >= x1 or y0 >= y1:
            return (0, 0, 0, 0)
        return (y0, y1, x0, x1)

    def _rays(self, u, v):
        xd = (np.asarray(u, dtype=np.float64) - self.cx) / self.fx
        yd = (np.asarray(v, dtype=np.float64) - self.cy) / self.fy
        x, y = xd, yd
        if self.k1 or self.k2:
            for _ in range(20):
                r2 = x * x + y * y
                scale = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
                x, y = xd / scale, yd / scale
        d = self.forward + x[..., None] * self.right + y[..., None] * self.down
        n = np.sqrt(dot(d, d))
        solid = (1.0 / (self.fx * self.fy)) / n**3  # cos³ off-axis = 1/|d|³ with |forward| = 1
        return d / n[..., None], solid


@dataclass(frozen=True)
class PixelGeometry:
    """What each camera pixel sees on the sample, arrays of shape (h, w[, 3]).

    hit : the pixel's ray meets the sample
    point : the surface point (world, m)
    wi, wo : directions to the light and to the camera, sample-local frame
    light_distance : |light - point| (m)
    solid_angle : the pixel's solid angle seen from the camera (sr)
    footprint : area of sample surface the pixel covers (m²)
    window : None for the whole image; else (y0, y1, x0, x1), the crop of the
        image (rows y0..y1-1, columns x0..x1-1) the arrays cover
    """

    hit: np.ndarray
    point: np.ndarray
    wi: np.ndarray
    wo: np.ndarray
    light_distance: np.ndarray
    solid_angle: np.ndarray
    footprint: np.ndarray
    window: tuple | None = None


@dataclass(frozen=True)
class RigModel:
    """Common part of the reference rigs."""

    name: str
    axes: Mapping[str, AxisSpec]
    camera_distance: float
    light_distance: float
    min_separation_deg: float
    extra: dict = field(default_factory=dict)

    def role(self, role: str) -> AxisSpec:
        for a in self.axes.values():
            if a.role == role:
                return a
        raise KeyError(role)

    def home_pose(self) -> dict[str, float]:
        return {n: a.home for n, a in self.axes.items()}

    def __getstate__(self):
        """Pickled (a Dask task's argument) without the per-camera caches: a sphere's camera side is 200 MB at
        24 MP, and the receiver computes it again from the camera it is handed."""
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def light_position(self, pose: Mapping[str, float], offset=None) -> np.ndarray:
        """The light (world, m) at the arm angle of ``pose``; ``offset`` = (radial,
        along, up) metres in the arm's frame: the lamp displaced on its arm."""
        a = math.radians(pose[self.role("light_arm").name])
        radial = np.array([math.cos(a), math.sin(a), 0.0])
        if offset is None:
            return self.light_distance * radial
        dr, dt, dz = (float(v) for v in offset)
        return (self.light_distance + dr) * radial + dt * np.array([-math.sin(a), math.cos(a), 0.0]) + \
            np.array([0.0, 0.0, dz])

    def camera_position(self) -> np.ndarray:
        return np.array([self.camera_distance, 0.0, 0.0])

    def theta_d_range(self) -> tuple[float, float]:
        """(low, high) degrees: the θd the rig reaches, half the angle between
        light and camera seen from the sample centre over the arm's travel
        outside the minimum separation (the arm angle a is measured from the
        camera, so that angle is |a| folded into [0°, 180°]). Seen from other
        points of the sample the angle differs by the parallax (for the bundled
        rigs under 2° at the sample's edge)."""
        arm = self.role("light_arm")
        sep = self.min_separation_deg
        # the folded angle is piecewise linear in a, with its turns at multiples of 180°: its extremes over an
        # interval lie at the interval's ends or at those turns
        cand = [arm.min, arm.max, sep, -sep] + [180.0 * k for k in range(math.floor(arm.min / 180.0),
                                                                         math.ceil(arm.max / 180.0) + 1)]
        ok = [a for a in cand if arm.min <= a <= arm.max and abs(a) >= sep]
        if not ok:
            return (0.0, 0.0)
        fold = [abs((a + 180.0) % 360.0 - 180.0) for a in ok]
        return (min(fold) / 2.0, max(fold) / 2.0)

    def check_pose(self, pose: Mapping[str, float]) -> None:
        """Raise Unreachable when a pose leaves the limits or the separation."""
        for n, v in pose.items():
            if n not in self.axes:
                raise Unreachable(f"rig {self.name!r} has no axis {n!r}; its axes: {', '.join(self.axes)}")
            a = self.axes[n]
            if not (a.min <= v <= a.max):
                raise Unreachable(f"axis {n} = {v:.4f} deg outside its limits [{a.min:g}, {a.max:g}]")
        arm = self.role("light_arm").name
        if arm in pose and abs(pose[arm]) < self.min_separation_deg:
            raise Unreachable(
                f"light arm at {pose[arm]:.4f} deg is closer to the camera than the minimum separation "
                f"{self.min_separation_deg:g} deg (the arm would block the camera)"
            )

    def move_time(self, a: Mapping[str, float], b: Mapping[str, float]) -> float:
        """Time of a coordinated move from pose a to pose b: its slowest axis."""
        return max((self.axes[n].move_time(a[n], b[n]) for n in b if n in a), default=0.0)

    #: outline points sampled per edge of a flat sample, or around a sphere's silhouette: at a few pixels apart
    #: even on a 24 MP sensor, the bounding box of a curve (a distorted edge) is then a thousandth of a pixel off
    OUTLINE_POINTS = 4096

    def sample_window(self, pose, camera: CameraModel, rotation=None, offset=np.zeros(3),
                      margin: int = 2) -> tuple[int, int, int, int]:
        """A conservative pixel bounding box (y0, y1, x0, x1) (half-open rows
        and columns, clipped to the image) of every pixel whose ray can meet
        the sample at ``pose`` (``rotation``, ``offset`` as pixel_geometry
        takes them), padded by ``margin`` pixels: the sample's outline
        projected by the camera's forward model (distortion included). Empty
        (y0 == y1) where no pixel sees it; the whole image where the outline
        cannot be projected (a point behind the camera, distortion not
        monotonic or not invertible there)."""
        pts = self._outline(pose, camera, rotation, offset)
        if pts is None:
            return (0, 0, 0, 0)
        if isinstance(pts, str):  # "full"
            return (0, camera.height, 0, camera.width)
        return camera.outline_window(pts, margin)

    def _outline(self, pose, camera, rotation, offset):  # pragma: no cover - each rig has its own
        return "full"

    def _window(self, pose, camera, rotation, offset, window):
        """pixel_geometry's ``window`` argument resolved: None (the whole image) or a checked tuple."""
        if window is None:
            return None
        if window is True:
            return self.sample_window(pose, camera, rotation=rotation, offset=offset)
        return camera.check_window(window)


@dataclass(frozen=True)
class Gonio4(RigModel):
    """Flat sample on yaw/tilt/spin, light arm; fixed camera (see module docstring)."""

    sample_size: float = 0.05

    def sample_rotation(self, pose: Mapping[str, float]) -> np.ndarray:
        """R (local → world) of the sample at ``pose``."""
        y = math.radians(pose[self.role("sample_yaw").name])
        t = math.radians(pose[self.role("sample_tilt").name])
        s = math.radians(pose[self.role("sample_spin").name])
        return rot_z(y) @ rot_y(t) @ R_HOME @ rot_z(s)

    def directions(self, pose: Mapping[str, float], point=np.zeros(3), rotation=None):
        """(wi, wo) in the local frame at a surface point (world), for ``pose``."""
        R = self.sample_rotation(pose) if rotation is None else rotation
        wi = normalize(self.light_position(pose) - point) @ R
        wo = normalize(self.camera_position() - point) @ R
        return wi, wo

    def forward(self, pose: Mapping[str, float]):
        """(θh, θd, φd, φh) in radians at the sample centre for ``pose``."""
        wi, wo = self.directions(pose)
        th, ph, td, pd = to_half_diff(wi, wo)
        return float(th), float(td), float(pd), float(ph)

    def inverse(self, theta_h, theta_d, phi_d, phi_h=None, current: Mapping[str, float] | None = None):
        """Axis positions (degrees) that put the sample centre at a target.

        Parameters
        ----------
        theta_h, theta_d, phi_d : the target (radians)
        phi_h : the half vector's azimuth in the sample frame, for anisotropic
            targets; None for isotropic ones, which leaves spin where it is
        current : the pose to stay near (default: the home pose); among the
            solutions (the light on either side of the camera, yaw and spin
            one turn apart) the one with the shortest move time wins

        Raises
        ------
        Unreachable
            naming the constraint (separation, or the limits) that refuses it
        """
        current = dict(self.home_pose() if current is None else current)
        wi_l, wo_l = from_half_diff(theta_h, theta_d, phi_d, 0.0 if phi_h is None else phi_h)
        wi_l, wo_l = np.asarray(wi_l, float), np.asarray(wo_l, float)
        if wi_l[2] <= 0 or wo_l[2] <= 0:
            raise Unreachable(
                f"target (θh, θd, φd) = ({math.degrees(theta_h):.4f}, {math.degrees(theta_d):.4f}, "
                f"{math.degrees(phi_d):.4f}) deg puts the {'light' if wi_l[2] <= 0 else 'camera'} "
                "at or below the sample's horizon"
            )
        gamma = math.degrees(math.acos(max(-1.0, min(1.0, float(dot(wi_l, wo_l))))))
        names = {r: self.role(r).name for r in ("sample_yaw", "sample_tilt", "sample_spin", "light_arm")}
        if gamma < self.min_separation_deg:
            raise Unreachable(
                f"target θd = {math.degrees(theta_d):.4f} deg needs a light–camera separation of {gamma:.4f} deg, "
                f"below the rig's minimum {self.min_separation_deg:g} deg"
            )
        if gamma > 180.0 - 1e-9:
            raise Unreachable("target θd = 90 deg puts the light opposite the camera, through the sample")
        e1 = wo_l
        e2 = normalize(wi_l - dot(wi_l, wo_l) * wo_l)
        local = np.stack((e1, e2, np.cross(e1, e2)), axis=1)
        candidates, reasons = [], []
        for sign in (1.0, -1.0):
            a = sign * gamma
            arm = self.role("light_arm")
            for arm_pos in (a, a - 360.0, a + 360.0):
                if not (arm.min <= arm_pos <= arm.max):
                    continue
                c = self.camera_position() / self.camera_distance
                light = np.array([math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0])
                f1 = c
                f2 = normalize(light - dot(light, c) * c)
                world = np.stack((f1, f2, np.cross(f1, f2)), axis=1)
                R = world @ local.T
                for pose in self._decompose(R, current, names, free_spin=phi_h is None):
                    pose[names["light_arm"]] = arm_pos
                    try:
                        self.check_pose(pose)
                    except Unreachable as e:
                        reasons.append(str(e))
                        continue
                    candidates.append(pose)
        if not candidates:
            why = "; ".join(sorted(set(reasons))) or "the light arm's limits exclude both sides of the camera"
            raise Unreachable(f"no pose reaches the target: {why}")
        return min(candidates, key=lambda p: (self.move_time(current, p), sum(abs(p[n] - current.get(n, 0.0)) for n in p)))

    def _decompose(self, R, current, names, free_spin):
        n = R[:, 2]
        out = []
        for branch in (0, 1):
            t = math.atan2(-n[2], math.hypot(n[0], n[1]))
            y = math.atan2(n[1], n[0])
            if branch:
                t = math.pi - t if t >= 0 else -math.pi - t
                y = y + math.pi
            base = rot_z(y) @ rot_y(t) @ R_HOME
            A = base.T @ R[:, 0]
            s = math.atan2(A[1], A[0])
            yd, td, sd = math.degrees(y), math.degrees(t), math.degrees(s)
            spin_spec = self.axes[names["sample_spin"]]
            spins = [current.get(names["sample_spin"], 0.0)] if free_spin else [sd + 360.0 * k for k in (-2, -1, 0, 1, 2)]
            for yk in (yd - 360.0, yd, yd + 360.0):
                for sk in spins:
                    if free_spin and not (spin_spec.min <= sk <= spin_spec.max):
                        sk = min(max(sk, spin_spec.min), spin_spec.max)
                    out.append({names["sample_yaw"]: yk, names["sample_tilt"]: td, names["sample_spin"]: sk})
        return out

    def theta_h_step_deg(self, camera: CameraModel) -> float:
        """About how far θh moves from one pixel to the next, degrees. The
        sample is flat: the normal stays, wo turns by a pixel's angle 1/f and
        wi by the pixel's footprint over the lamp distance, (D/f)/L, so the
        half vector by about the mean of the two (small angles)."""
        f = min(camera.fx, camera.fy)
        return math.degrees(0.5 * (1.0 + self.camera_distance / self.light_distance) / f)

    def _outline(self, pose, camera, rotation, offset):
        """The square's border (world points); None where the camera sees its back (no ray meets its front)."""
        R = self.sample_rotation(pose) if rotation is None else rotation
        n = R[:, 2]
        if not (dot(offset - camera.position, n) < 0):  # as pixel_geometry's t > 0 with the ray meeting the front
            return None
        half = 0.5 * self.sample_size
        s = np.linspace(-half, half, self.OUTLINE_POINTS)
        e = np.full_like(s, half)
        xy = np.concatenate([np.stack(c, axis=-1) for c in ((s, -e), (s, e), (-e, s), (e, s))])
        return offset + xy @ R[:, :2].T

    def pixel_geometry(self, pose, camera: CameraModel, rotation=None, offset=np.zeros(3),
                       light_offset=None, window=None, disc: bool = False) -> PixelGeometry:
        """Per pixel: ray–plane intersection with the sample square, and its geometry.

        ``disc``: the pixels that see the disc inscribed in the square only. The disc turns into itself under the
        spin, so frames of one (θh, θd, φd) at different spins see the same directions, turned in φh: what an
        anisotropic table needs of them (decision 0042; the square's corners, turned 45°, sampled another part of
        its bins, and an isotropic plastic read 4 % anisotropic).

        ``rotation`` and ``offset`` override the sample's true orientation and
        position (the simulator's misalignment effect, or a calibration); by
        default the sample is where the pose puts it. ``light_offset``: the
        lamp's displacement on its arm (see light_position). ``window``: None
        for the whole image; (y0, y1, x0, x1) for that crop of it, or True for
        :meth:`sample_window`'s (the arrays are then the crop's, bit for bit
        the whole image's there).
        """
        R = self.sample_rotation(pose) if rotation is None else rotation
        win = self._window(pose, camera, R, offset, window)
        n = R[:, 2]
        d, solid = camera.rays(window=win)
        o = camera.position
        denom = dot(d, n)
        ok = denom < -1e-12  # the ray meets the front of the plane
        t = np.where(ok, dot(offset - o, n) / np.where(ok, denom, -1.0), 0.0)
        p = o + t[..., None] * d
        local = (p - offset) @ R
        half = 0.5 * self.sample_size
        hit = ok & (t > 0) & (np.abs(local[..., 0]) <= half) & (np.abs(local[..., 1]) <= half)
        if disc:
            hit &= local[..., 0] ** 2 + local[..., 1] ** 2 <= half * half
        lp = self.light_position(pose, light_offset)
        to_l = lp - p
        r_l = np.sqrt(dot(to_l, to_l))
        wi = (to_l / r_l[..., None]) @ R
        wo = (-d) @ R
        cos_o = np.maximum(wo[..., 2], 1e-12)
        footprint = np.where(hit, solid * t * t / cos_o, 0.0)
        return PixelGeometry(hit, p, wi, wo, r_l, solid, footprint, win)


@dataclass(frozen=True)
class Sphere(RigModel):
    """Spherical sample of ``radius`` at the origin, light arm, fixed camera."""

    radius: float = 0.02

    def theta_h_step_deg(self, camera: CameraModel) -> float:
        """About how far θh moves from one pixel to the next, degrees, at the
        middle of the sphere's image, where it moves least: a pixel spans
        (D − R)/f of the surface there, which turns the normal by that over R;
        the directions to light and camera hardly turn, so θh moves with the
        normal. Towards the limb a pixel spans more of the surface."""
        f = min(camera.fx, camera.fy)
        return math.degrees((self.camera_distance - self.radius) / (f * self.radius))

    def _outline(self, pose, camera, rotation, offset):
        """The silhouette (world points): the circle where the cone of rays from
        the camera centre touches the sphere, and the sphere's centre; the whole
        image where the camera is inside the sphere."""
        c = np.asarray(offset, dtype=np.float64).reshape(3)
        w = camera.position - c
        D = float(np.sqrt(dot(w, w)))
        if not D > self.radius * (1.0 + 1e-9):
            return "full"
        a = w / D
        e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.sqrt(dot(e1, e1))
        e2 = np.cross(a, e1)
        rho = self.radius * math.sqrt(1.0 - (self.radius / D) ** 2)
        phi = np.linspace(0.0, 2.0 * math.pi, self.OUTLINE_POINTS, endpoint=False)
        ring = c + a * (self.radius**2 / D) + rho * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        return np.vstack((ring, c))

    def pixel_geometry(self, pose, camera: CameraModel, rotation=None, offset=np.zeros(3),
                       light_offset=None, window=None) -> PixelGeometry:
        """Per pixel: ray–sphere intersection and the local frame at the hit point.

        The local frame's z is the outward normal; its x is the projection of
        world z onto the tangent plane (world x near the poles). Only the
        relation of wi and wo to the normal matters for an isotropic sample
        (``rotation`` is not used). ``window`` as Gonio4.pixel_geometry takes it.
        """
        win = self._window(pose, camera, rotation, offset, window)
        hit, p, tx, ty, nrm, wo, solid, footprint = self.camera_side(camera, offset, win)
        lp = self.light_position(pose, light_offset)
        to_l = lp - p
        r_l = np.sqrt(dot(to_l, to_l))
        li = to_l / r_l[..., None]
        wi = np.stack((dot(li, tx), dot(li, ty), dot(li, nrm)), axis=-1)
        return PixelGeometry(hit, p, wi, wo, r_l, solid, footprint, win)

    def camera_side(self, camera: CameraModel, offset, window=None):
        """(hit, point, tx, ty, normal, wo, solid angle, footprint) per pixel of ``window``: what does not
        depend on the pose: the sphere and the camera are
        fixed, only the light arm moves. Computed once per (camera, offset,
        window) and returned read-only (every pose of a run shares it)."""
        key = (tuple(float(x) for x in np.asarray(offset, dtype=np.float64).reshape(3)), window)
        cached = self.__dict__.get("_camera_cache")
        if cached is not None and cached[0] is camera and cached[1] == key:
            return cached[2]
        d, solid = camera.rays(window=window)
        o = camera.position - offset
        b = dot(o, d)
        c = dot(o, o) - self.radius**2
        disc = b * b - c
        hit = disc > 0
        t = np.where(hit, -b - np.sqrt(np.where(hit, disc, 0.0)), 0.0)
        hit &= t > 0
        p = camera.position + t[..., None] * d
        nrm = normalize(p - offset)
        up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), nrm.shape)
        tx = up - dot(up, nrm)[..., None] * nrm
        tn = np.sqrt(dot(tx, tx))
        alt = np.broadcast_to(np.array([1.0, 0.0, 0.0]), nrm.shape)
        tx = np.where((tn > 1e-9)[..., None], tx / np.where(tn > 1e-9, tn, 1.0)[..., None], alt)
        ty = np.cross(nrm, tx)
        wo = np.stack((dot(-d, tx), dot(-d, ty), dot(-d, nrm)), axis=-1)
        cos_o = np.maximum(wo[..., 2], 1e-12)
        footprint = np.where(hit, solid * t * t / cos_o, 0.0)
        out = (hit, p, tx, ty, nrm, wo, solid, footprint)
        for a in out:
            a.flags.writeable = False
        object.__setattr__(self, "_camera_cache", (camera, key, out))  # a cache, not state: fields are frozen
        return out

    def specular_point(self, pose, light_offset=None, centre=np.zeros(3)) -> np.ndarray:
        """The point of the sphere (at ``centre``) that mirrors the light into
        the camera (its normal bisects the directions to light and camera; the
        distances are finite, so this is found by a few fixed-point steps)."""
        lp = self.light_position(pose, light_offset) - centre
        cp = self.camera_position() - centre
        n = normalize(normalize(lp) + normalize(cp))
        for _ in range(50):
            p = self.radius * n
            n = normalize(normalize(lp - p) + normalize(cp - p))
        return centre + self.radius * n
