"""Feasibility of a trajectory for an airframe, from differential flatness along the whole trajectory.

At every sample the flat outputs give the thrust vector the vehicle must produce, f = m (a - g) (ENU,
g = (0, 0, -9.81)), so its tilt is the angle of f from the vertical and, with the stated margin for
unmodelled aerodynamics (the wings can add drag as well as lift), the thrust per motor
|f| (1 + margin) / (4 cos tilt_motor). The body's tilt rate follows from the jerk,
|omega_xy| = |j - (j . z) z| / |f / m| with z = f / |f|, and the yaw rate from the yaw law.
Every check that fails is reported with its limit, the worst value and the time where it occurs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from flight.airframe import GRAVITY, Airframe
from flight.traj.minsnap import PlanError
from flight.traj.trajectory import Trajectory

NOMINAL_CELL_VOLTAGE = 3.7
"""Volts per LiPo cell at which the motors' maximum thrust is rated for the check [V]."""


@dataclass(frozen=True)
class Geofence:
    """A box (``polygon`` None) or a vertical prism over a polygon; z from ``z_min`` to ``z_max`` [m]."""

    z_min: float = 0.0
    z_max: float = 3.0
    x_min: float = -3.5
    x_max: float = 3.5
    y_min: float = -4.0
    y_max: float = 4.0
    polygon: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self):
        vals = [self.z_min, self.z_max, self.x_min, self.x_max, self.y_min, self.y_max]
        if not all(math.isfinite(v) for v in vals):
            raise PlanError("geofence: every bound must be finite")
        if not self.z_max > self.z_min:
            raise PlanError(f"geofence: z_max {self.z_max} must exceed z_min {self.z_min}")
        if self.polygon is None and not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise PlanError("geofence: the box needs x_max > x_min and y_max > y_min")
        if self.polygon is not None:
            if len(self.polygon) < 3 or not all(len(p) == 2 and all(map(math.isfinite, p)) for p in self.polygon):
                raise PlanError("geofence: a polygon needs at least three finite (x, y) corners")

    @classmethod
    def box(cls, x_min, y_min, z_min, x_max, y_max, z_max) -> Geofence:
        return cls(z_min=z_min, z_max=z_max, x_min=x_min, x_max=x_max, y_min=y_min, y_max=y_max)

    def contains(self, x: float, y: float, z: float) -> bool:
        """One point inside (or on) the fence: the per-tick test, in plain floats (``margin`` is for arrays)."""
        if not (self.z_min <= z <= self.z_max):
            return False  # NaN too
        if self.polygon is None:
            return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max
        return bool(self.margin(np.array([[x, y, z]]))[0] >= 0.0)

    def margin(self, p: np.ndarray) -> np.ndarray:
        """Signed distance inside the fence (negative outside) for points (n, 3) [m]."""
        dz = np.minimum(p[:, 2] - self.z_min, self.z_max - p[:, 2])
        if self.polygon is None:
            dxy = np.minimum.reduce([p[:, 0] - self.x_min, self.x_max - p[:, 0],
                                     p[:, 1] - self.y_min, self.y_max - p[:, 1]])
        else:
            poly = np.asarray(self.polygon, float)
            a, b = poly, np.roll(poly, -1, axis=0)
            x, y = p[:, 0:1], p[:, 1:2]
            # Distance to each edge.
            ab = b - a
            t = np.clip(((x - a[:, 0]) * ab[:, 0] + (y - a[:, 1]) * ab[:, 1]) / np.sum(ab * ab, axis=1), 0, 1)
            dx = x - (a[:, 0] + t * ab[:, 0])
            dy = y - (a[:, 1] + t * ab[:, 1])
            dist = np.min(np.hypot(dx, dy), axis=1)
            # Inside by ray casting.
            cond = (a[:, 1] > y) != (b[:, 1] > y)
            xint = a[:, 0] + (y - a[:, 1]) * ab[:, 0] / np.where(ab[:, 1] == 0, 1e-300, ab[:, 1])
            inside = np.sum(cond & (x < xint), axis=1) % 2 == 1
            dxy = np.where(inside, dist, -dist)
        return np.minimum(dxy, dz)


@dataclass(frozen=True)
class Limits:
    v_max: float = 10.0
    """Speed [m/s]."""
    a_max: float = 3.5 * GRAVITY
    """Acceleration, gravity excluded [m/s^2]; also the braking used for the stopping margin."""
    tilt_max_deg: float = 80.0
    """Thrust-axis angle from the vertical [deg] (the X-wing flies wing-borne at 75-88 deg)."""
    body_rate_max: float = 8.0
    """Tilt and yaw rate [rad/s]."""
    z_min: float = 0.0
    """Lowest height the CG may reach [m]."""
    duration_max: float = 300.0
    """Longest flight the battery allows for [s]."""
    thrust_margin: float = 0.20
    """Thrust held back for unmodelled aerodynamics and control [-]."""
    geofence: Geofence | None = None

    def __post_init__(self):
        for name in ("v_max", "a_max", "tilt_max_deg", "body_rate_max", "duration_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PlanError(f"limits.{name} must be finite and > 0 (got {v})")
        if not (0.0 <= self.thrust_margin <= 2.0):
            raise PlanError(f"limits.thrust_margin must be in [0, 2] (got {self.thrust_margin})")
        if not math.isfinite(self.z_min):
            raise PlanError("limits.z_min must be finite")


@dataclass(frozen=True)
class Violation:
    check: str
    limit: float
    worst: float
    time: float
    unit: str

    def message(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.check}: worst {self.worst:.3g}{unit} at t = {self.time:.2f} s (limit {self.limit:.3g}{unit})"


@dataclass(frozen=True)
class Report:
    duration: float
    peak_speed: float
    peak_accel_g: float
    peak_thrust_share: float
    """Required thrust per motor (with margin) over the maximum [-]."""
    peak_tilt_deg: float
    peak_body_rate: float
    min_altitude: float
    min_fence_margin: float | None
    violations: tuple[Violation, ...] = field(default_factory=tuple)

    @property
    def feasible(self) -> bool:
        return not self.violations

    def as_dict(self) -> dict:
        d = asdict(self)
        d["feasible"] = self.feasible
        d["violations"] = [dict(asdict(v), message=v.message()) for v in self.violations]
        return d


def sample_times(traj: Trajectory, per_segment: int = 32, max_samples: int = 200_000) -> np.ndarray:
    p = traj.position
    n = max(4, min(per_segment, max_samples // max(p.segments, 1)))
    t = (p.starts[:-1, None] + p.durations[:, None] * np.linspace(0, 1, n, endpoint=False)[None, :]).ravel()
    return np.concatenate([t, [traj.duration]])


CONTINUITY = (("position", 0.005, "m"), ("velocity", 0.02, "m/s"), ("acceleration", 0.2, "m/s^2"))
"""Largest jump of the position and its first two derivatives at a segment joint. A trajectory is flown through
its acceleration (the thrust direction): a jump in any of them asks for an instant change of attitude that no
vehicle makes, and the crash detector rightly sees a thrust axis far from the commanded one (a 1 m position step
tripped it in lockstep: 80 deg for 0.25 s). Minimum-snap plans are continuous to the snap; these bounds leave
room for the rounding of a trajectory file."""


def _jumps(traj: Trajectory) -> list[Violation]:
    """The continuity checks: the largest jump of each derivative, where it is."""
    p = traj.position
    if p.segments < 2:
        return []
    jumps = p.boundary_jumps(len(CONTINUITY) - 1)
    out = []
    for d, (name, limit, unit) in enumerate(CONTINUITY):
        size = np.linalg.norm(jumps[:, d, :], axis=1)
        i = int(np.argmax(size))
        if not size[i] <= limit:  # NaN counts as a jump
            at = float(p.starts[i + 1])
            out.append(Violation(f"{name} jump at a segment joint", limit, float(size[i]), at, unit))
    return out


def check(traj: Trajectory, airframe: Airframe, limits: Limits | None = None, per_segment: int = 32) -> Report:
    lim = limits or Limits()
    t = sample_times(traj, per_segment)
    s = traj.sample(t, 3)
    p, v, a, j = s["p"], s["v"], s["a"], s["j"]
    f = a + np.array([0.0, 0.0, GRAVITY])  # thrust per unit mass, world
    fn = np.linalg.norm(f, axis=1)
    fn_safe = np.maximum(fn, 1e-9)
    z = f / fn_safe[:, None]
    tilt = np.degrees(np.arccos(np.clip(z[:, 2], -1.0, 1.0)))
    tilt_motor = math.radians(airframe.params.geometry.motor_tilt_deg)
    per_motor = airframe.mass * fn * (1.0 + lim.thrust_margin) / (4.0 * math.cos(tilt_motor))
    f_max = airframe.thrust_map.max_thrust(airframe.params.battery.cells * NOMINAL_CELL_VOLTAGE)
    share = per_motor / f_max
    j_perp = j - np.sum(j * z, axis=1)[:, None] * z
    rate = np.hypot(np.linalg.norm(j_perp, axis=1) / fn_safe, s["yaw_rate"])
    speed = np.linalg.norm(v, axis=1)
    stop = speed**2 / (2.0 * lim.a_max)
    if traj.tilt is not None:
        # A wing-borne trajectory carries its planner's thrust-axis tilt (flight/traj/transition.py): that, not
        # the rotors-only flatness, is the attitude flown, and its rate the pitch rate. The thrust share stays
        # the rotors-only one (the wings only lower it). It cannot stop at a_max: on its wings it brakes at
        # under 1 m/s^2, so its stopping distance is its planned way back's, scaled with the speed squared, and
        # the geofence is judged where it would come to rest straight ahead.
        th = traj.tilt.sample(t, 1)
        tilt = np.degrees(th[0, :, 0])
        rate = np.hypot(th[1, :, 0], s["yaw_rate"])
        tr = traj.metadata.get("transition") or {}
        v_c = float(traj.metadata.get("speed") or 0.0)
        if v_c > 0.0 and tr.get("down_distance"):
            stop = np.maximum(stop, float(tr["down_distance"]) * (speed / v_c) ** 2)
    accel = np.linalg.norm(a, axis=1)
    vio: list[Violation] = []

    def over(name, values, limit, unit):
        i = int(np.argmax(values))
        if values[i] > limit * (1 + 1e-9):
            vio.append(Violation(name, float(limit), float(values[i]), float(t[i]), unit))

    over("thrust per motor (share of max)", share, 1.0, "")
    over("speed", speed, lim.v_max, "m/s")
    over("acceleration", accel / GRAVITY, lim.a_max / GRAVITY, "g")
    over("tilt", tilt, lim.tilt_max_deg, "deg")
    over("body rate", rate, lim.body_rate_max, "rad/s")
    i = int(np.argmin(p[:, 2]))
    if p[i, 2] < lim.z_min - 1e-9:
        vio.append(Violation("minimum altitude", lim.z_min, float(p[i, 2]), float(t[i]), "m"))
    fence_margin = None
    if lim.geofence is not None:
        if traj.tilt is None:
            m = lim.geofence.margin(p) - stop
        else:
            # Straight ahead: where it would come to rest along its velocity must be inside too.
            ahead = p + v / np.maximum(speed, 1e-9)[:, None] * stop[:, None]
            m = np.minimum(lim.geofence.margin(p), lim.geofence.margin(ahead))
        i = int(np.argmin(m))
        fence_margin = float(m[i])
        if m[i] < 0.0:
            how = "v^2/(2 a_max)" if traj.tilt is None else "the planned way back's, straight ahead"
            vio.append(Violation(f"geofence incl. stopping distance {how}", 0.0, float(m[i]), float(t[i]), "m"))
    vio.extend(_jumps(traj))
    if traj.duration > lim.duration_max:
        vio.append(Violation("duration", lim.duration_max, traj.duration, traj.duration, "s"))
    return Report(
        duration=traj.duration, peak_speed=float(speed.max()), peak_accel_g=float(accel.max() / GRAVITY),
        peak_thrust_share=float(share.max()), peak_tilt_deg=float(tilt.max()), peak_body_rate=float(rate.max()),
        min_altitude=float(p[:, 2].min()), min_fence_margin=fence_margin, violations=tuple(vio),
    )
