"""Built-in trajectories: hover, takeoff, land, line, circle, figure-8, lemniscate, racetrack, cruise, step.

Closed curves are flown at constant speed along the path with a smooth (quintic) ramp in and out,
measured in laps. Waypoints are placed at equal time steps; at each, the path's exact velocity and
acceleration are imposed, so the minimum-snap spline between them stays on the curve: a circle of
``accel_g`` really pulls that many g. The racetrack's turns have smoothly varying curvature, since a
straight joined to a half circle has a curvature step no smooth trajectory can follow.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flight.airframe import GRAVITY
from flight.traj.minsnap import Constraints, PlanError
from flight.traj.planner import PlanOptions, plan_points
from flight.traj.poly import Piecewise
from flight.traj.trajectory import FlatReference, Trajectory

BUILTINS = ("hover", "takeoff", "land", "line", "circle", "figure8", "lemniscate", "racetrack", "cruise", "step")
REST_TO_REST_PEAK = 35.0 / 16.0
"""Peak speed of a rest-to-rest minimum-snap segment is this times distance / duration."""


def _check(name: str, value: float, lo: float, hi: float) -> float:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise PlanError(f"{name} must be in [{lo:g}, {hi:g}] (got {value:g})")
    return float(value)


def _vec(name: str, v) -> np.ndarray:
    a = np.asarray(v, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise PlanError(f"{name} must be three finite numbers (got {v!r})")
    return a


def hover(position=(0.0, 0.0, 1.0), duration: float = 5.0, yaw_deg: float = 0.0) -> Trajectory:
    p = _vec("position", position)
    duration = _check("duration", duration, 0.1, 3600.0)
    c = np.zeros((1, 8, 3))
    c[0, 0] = p
    y = np.zeros((1, 6, 1))
    y[0, 0, 0] = math.radians(_check("yaw_deg", yaw_deg, -360, 360))
    return Trajectory(Piecewise(np.array([duration]), c), Piecewise(np.array([duration]), y),
                      {"name": "hover", "builtin": "hover", "start": p.tolist(), "yaw": "fixed"})


class Chain:
    """Trajectories flown one after the other, each from where the previous one ended at rest (the onboard
    reference of a brake then a landing; what the control loop needs of a trajectory: duration, reference)."""

    def __init__(self, parts, metadata: dict):
        self.parts = tuple(parts)
        self.starts = [float(x) for x in np.cumsum([0.0, *(q.duration for q in self.parts)])]
        self.metadata = metadata

    @property
    def duration(self) -> float:
        return self.starts[-1]

    def reference(self, t: float):
        # Per control tick: bisect on a list of floats (np.searchsorted costs microseconds on a scalar).
        i = min(bisect_right(self.starts, t) - 1, len(self.parts) - 1)
        i = max(i, 0)
        return self.parts[i].reference(t - self.starts[i])._replace(t=min(max(t, 0.0), self.starts[-1]))


class Still:
    """Stay at ``position`` with heading ``yaw_deg``, forever: built in microseconds and it cannot fail, so the
    control loop flies it while a planned reference is made beside it (and when planning one failed)."""

    duration = math.inf

    def __init__(self, position, yaw_deg: float = 0.0, name: str = "still"):
        p = tuple(float(x) for x in position)
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else 0.0
        if len(p) != 3 or not all(map(math.isfinite, p)):
            raise PlanError(f"{name}: position must be three finite numbers (got {position!r})")
        zero = (0.0, 0.0, 0.0)
        self._ref = FlatReference(0.0, p, zero, zero, zero, zero, yaw, 0.0)
        self.metadata = {"name": name, "builtin": name}

    def reference(self, t: float) -> FlatReference:
        return self._ref._replace(t=max(t, 0.0))


class Descent:
    """Sink straight down from ``position`` at ``speed`` to the height ``ground``, then stay: the landing flown
    when a planned landing could not be made (analytic, cannot fail; the velocity steps to -speed at once)."""

    def __init__(self, position, ground: float, speed: float = 0.3, yaw_deg: float = 0.0):
        self._still = Still(position, yaw_deg, "descent")
        p = self._still._ref.position
        self.ground = min(ground, p[2]) if math.isfinite(ground) else p[2]
        self.speed = max(0.05, speed)
        self.duration = (p[2] - self.ground) / self.speed
        self.metadata = {"name": "descent", "builtin": "descent"}

    def reference(self, t: float) -> FlatReference:
        r = self._still._ref
        t = max(t, 0.0)
        if t >= self.duration:
            return r._replace(t=t, position=(r.position[0], r.position[1], self.ground))
        return r._replace(t=t, position=(r.position[0], r.position[1], r.position[2] - self.speed * t),
                          velocity=(0.0, 0.0, -self.speed))


def brake(position, velocity, decel: float = 3.0, yaw_deg: float = 0.0, acceleration=(0.0, 0.0, 0.0),
          min_height: float | None = None) -> Trajectory:
    """From ``position`` moving at ``velocity`` to rest with a peak deceleration of about ``decel``, then hold.

    What a hold entered in motion flies (a failsafe-hold from tracking): a step of the reference to the
    current position with zero velocity would brake as hard as the gains allow and sag or overshoot in
    altitude; this stops on a smooth path straight ahead (minimum snap, start velocity given, end at rest).
    ``min_height``: stop no lower than this (a fast descent near the floor): the path is shortened to stop
    there, braking harder than ``decel`` when it must.
    """
    p = _vec("position", position)
    v = _vec("velocity", velocity)
    _check("decel", decel, 0.5, 30.0)
    speed = float(np.linalg.norm(v))
    if speed < 0.05:
        return hover(p, 3600.0, yaw_deg)
    T = max(0.3, 2.2 * speed / decel)
    if min_height is not None and v[2] < 0.0 and p[2] + v[2] * T / 2.0 < min_height:
        # The stop straight ahead would be below min_height: the time that covers only the height there is
        # to lose (never less than 50 ms, so a vehicle already at min_height still has a path to stop on).
        T = max(0.05, 2.0 * max(p[2] - min_height, 0.0) / -v[2])
    start = np.zeros((3, 3))
    start[0] = v
    start[1] = _vec("acceleration", acceleration)  # e.g. a turn's: no step in the acceleration asked for
    # The vehicle's own reference: never refused by the upload limit on v_max (a tumbling vehicle can exceed it;
    # with the time given, v_max only labels the plan).
    opts = PlanOptions(v_max=min(max(speed, 0.1), 50.0), a_max=decel, yaw="fixed", yaw_deg=yaw_deg)
    return plan_points(np.stack([p, p + v * (T / 2.0)]), np.array([T]), Constraints(start=start), opts,
                       name="brake", extra_meta={"builtin": "brake", "speed": speed})


def _straight(name: str, start: np.ndarray, end: np.ndarray, speed: float, yaw_deg: float) -> Trajectory:
    """Rest to rest along a straight segment at a fixed heading (up for takeoff, down for land, any way for goto)."""
    d = float(np.linalg.norm(end - start))
    T = REST_TO_REST_PEAK * d / speed
    opts = PlanOptions(v_max=speed, a_max=10.0, yaw="fixed", yaw_deg=yaw_deg)
    return plan_points(np.stack([start, end]), np.array([T]), None, opts, name=name,
                       extra_meta={"builtin": name})


def takeoff(height: float = 1.0, speed: float = 0.5, position=(0.0, 0.0, 0.0), yaw_deg: float = 0.0) -> Trajectory:
    """Rise ``height`` metres from ``position`` with a peak climb rate of ``speed``."""
    p = _vec("position", position)
    _check("height", height, 0.05, 100.0)
    _check("speed", speed, 0.05, 5.0)
    return _straight("takeoff", p, p + [0.0, 0.0, height], speed, yaw_deg)


def goto(start, end, speed: float = 1.0, yaw_deg: float = 0.0) -> Trajectory:
    """Straight from ``start`` to ``end``, rest to rest, at a peak speed of ``speed`` and the fixed heading
    ``yaw_deg``: the leg that brings a hovering vehicle to where a trajectory starts, already facing its way.
    Not in BUILTINS: an operator's trajectory starts where it is flown from (a line is the operator's leg)."""
    a, b = _vec("start", start), _vec("end", end)
    if np.linalg.norm(b - a) < 0.01:
        raise PlanError("goto: start and end are within 1 cm")
    _check("speed", speed, 0.05, 5.0)
    return _straight("goto", a, b, speed, yaw_deg)


def land(position=(0.0, 0.0, 1.0), ground: float = 0.0, speed: float = 0.4, yaw_deg: float = 0.0,
         velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0), decel: float = 3.0) -> Trajectory:
    """Descend from ``position`` to the height ``ground`` with a peak sink rate of ``speed``.

    Entered in motion (``velocity``: a land commanded while tracking), it first brakes as :func:`brake` does and
    descends from where it stops: touching down with the speed it had would tip the vehicle over.
    """
    p = _vec("position", position)
    _check("speed", speed, 0.05, 3.0)
    if not (math.isfinite(ground) and ground < p[2] - 0.05):
        raise PlanError(f"ground {ground:g} must be finite and at least 0.05 m below the start height {p[2]:g}")
    v = _vec("velocity", velocity)
    moving = float(np.linalg.norm(v))
    if moving < 0.2:
        return _straight("land", p, np.array([p[0], p[1], ground]), speed, yaw_deg)
    # Brake to a stop no lower than 0.1 m above the ground (or where it is, if lower), then descend from there:
    # the descent starts exactly where the brake ends, so the reference never steps.
    b = brake(p, v, decel, yaw_deg, acceleration, min_height=min(ground + 0.1, p[2]))
    stop = np.asarray(b.reference(b.duration).position)
    meta = {"name": "land", "builtin": "land", "braked_from": moving}
    if stop[2] - ground < 0.02:
        return Chain((b,), meta)
    return Chain((b, _straight("land", stop, np.array([stop[0], stop[1], ground]), speed, yaw_deg)), meta)


def line(start=(0.0, 0.0, 1.0), end=(5.0, 0.0, 1.0), v_max: float = 2.0, a_max: float = 3.0,
         yaw: str = "follow") -> Trajectory:
    from flight.traj import minsnap

    a, b = _vec("start", start), _vec("end", end)
    if np.linalg.norm(b - a) < 1e-3:
        raise PlanError("line: start and end are the same point")
    pts = np.stack([a, b])
    alloc = minsnap.allocate(pts, v_max, a_max)
    return plan_points(pts, alloc.durations, None, PlanOptions(v_max=v_max, a_max=a_max, yaw=yaw),
                       name="line", extra_meta={"builtin": "line"})


def cruise(speed: float = 8.0, distance: float = 40.0, accel: float = 2.0, altitude: float = 2.0,
           start=(0.0, 0.0), yaw: str = "follow", wing_model=None) -> Trajectory:
    """Accelerate along +x, hold ``speed`` for ``distance`` metres, stop: steady flight as in a large hall.

    With ``wing_model`` (a (WingModel, mass) pair) and a speed where that model has a wing-borne branch, the
    transitions to and from it are planned through the model (flight/traj/transition.py)."""
    _check("speed", speed, 0.2, 30.0)
    _check("distance", distance, 0.5, 10000.0)
    _check("accel", accel, 0.2, 20.0)
    _check("altitude", altitude, 0.1, 500.0)
    if wing_model is not None:
        from flight.traj import transition

        model, mass = wing_model
        if transition.wing_borne_tilt(model, mass, speed) is not None:
            return transition.wing_cruise(model, mass, speed, distance, altitude, start, accel, yaw)
    x0 = np.array([start[0], start[1], altitude], float)
    # Quintic speed ramps: covering speed * T / 2 each, peak acceleration 1.875 speed / T.
    T_ramp = 1.875 * speed / accel
    d_ramp = speed * T_ramp / 2.0
    T_cruise = distance / speed
    pts = np.stack([x0, x0 + [d_ramp, 0, 0], x0 + [d_ramp + distance, 0, 0], x0 + [2 * d_ramp + distance, 0, 0]])
    v = np.array([speed, 0.0, 0.0])
    z = np.zeros(3)
    cons = Constraints(fixed={1: {1: v, 2: z}, 2: {1: v, 2: z}})
    opts = PlanOptions(v_max=speed, a_max=accel, yaw=yaw)
    return plan_points(pts, np.array([T_ramp, T_cruise, T_ramp]), cons, opts, name="cruise",
                       extra_meta={"builtin": "cruise", "speed": speed, "distance": distance,
                                   "cruise_window": [T_ramp, T_ramp + T_cruise]})


def step(start=(0.0, 0.0, 1.5), offset=(1.0, 0.0, 0.0), at: float = 1.0, duration: float = 4.0) -> Trajectory:
    """A position step: hold ``start``, jump to ``start + offset`` at time ``at`` (a discontinuous reference)."""
    p0 = _vec("start", start)
    p1 = p0 + _vec("offset", offset)
    _check("at", at, 0.01, 3600.0)
    _check("duration", duration, 0.1, 3600.0)
    c = np.zeros((2, 8, 3))
    c[0, 0], c[1, 0] = p0, p1
    y = np.zeros((2, 6, 1))
    T = np.array([at, duration])
    return Trajectory(Piecewise(T, c), Piecewise(T, y), {"name": "step", "builtin": "step", "start": p0.tolist(),
                                                          "yaw": "fixed", "step_time": at})


# ---- closed curves ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Curve:
    point: Callable[[np.ndarray], np.ndarray]
    """theta (n,) -> (n, 2) horizontal points; theta in [0, 2 pi) is one lap."""


def _arc_length_table(curve: _Curve, n: int = 20000):
    th = np.linspace(0.0, 2 * math.pi, n + 1)
    pts = curve.point(th)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return th, s


def _kinematics(curve: _Curve, theta: np.ndarray, sdot: np.ndarray, sddot: np.ndarray):
    """Position, velocity, acceleration (n, 2) at theta for path speed sdot and its rate sddot."""
    h = 1e-4
    p0 = curve.point(theta)
    pp, pm = curve.point(theta + h), curve.point(theta - h)
    c1 = (pp - pm) / (2 * h)
    c2 = (pp - 2 * p0 + pm) / (h * h)
    n1 = np.linalg.norm(c1, axis=1)
    th_s = 1.0 / n1
    th_ss = -np.einsum("ij,ij->i", c1, c2) / n1**4
    c_s = c1 * th_s[:, None]
    c_ss = c2 * (th_s**2)[:, None] + c1 * th_ss[:, None]
    v = c_s * sdot[:, None]
    a = c_ss * (sdot**2)[:, None] + c_s * sddot[:, None]
    return p0, v, a


def _curve_kinematics(curve: _Curve):
    """(perimeter, kin) for a theta-parameterised curve; kin(s, sdot, sddot) -> p, v, a (n, 2)."""
    th_tab, s_tab = _arc_length_table(curve)
    perim = float(s_tab[-1])

    def kin(s, sd, sdd):
        theta = np.interp(s % perim, s_tab, th_tab) + 2 * math.pi * np.floor(s / perim)
        return _kinematics(curve, theta, sd, sdd)

    return perim, kin


def _closed_curve(name: str, perim: float, kin, speed: float, laps: float, ramp: float, altitude: float,
                  center: np.ndarray, per_lap: int, yaw: str, meta: dict) -> Trajectory:
    _check("laps", laps, 0.25, 1000.0)
    _check("ramp", ramp, 0.1, 10.0)
    _check("altitude", altitude, 0.1, 500.0)
    L_ramp = ramp * perim
    T_ramp = 2.0 * L_ramp / speed  # quintic speed ramp covers half its cruise distance
    T_cruise = laps * perim / speed
    T_total = 2 * T_ramp + T_cruise
    n = max(3, int(math.ceil((2 * ramp + laps) * per_lap)))
    t = np.linspace(0.0, T_total, n + 1)
    # Path position s(t), speed and its rate: quintic ramp in, cruise, mirrored ramp out.
    u_in = np.clip(t / T_ramp, 0.0, 1.0)
    u_out = np.clip((T_total - t) / T_ramp, 0.0, 1.0)
    cruise = (t >= T_ramp) & (t <= T_ramp + T_cruise)
    ramp_in = t < T_ramp

    def prof(u):
        return (speed * (10 * u**3 - 15 * u**4 + 6 * u**5), speed * (30 * u**2 - 60 * u**3 + 30 * u**4) / T_ramp,
                speed * T_ramp * (2.5 * u**4 - 3 * u**5 + u**6))

    v_in, a_in, s_in = prof(u_in)
    v_out, a_out, s_out = prof(u_out)
    sd = np.where(ramp_in, v_in, np.where(cruise, speed, v_out))
    sdd = np.where(ramp_in, a_in, np.where(cruise, 0.0, -a_out))
    s = np.where(ramp_in, s_in, np.where(cruise, L_ramp + speed * (t - T_ramp),
                                         2 * L_ramp + laps * perim - s_out))
    p2, v2, a2 = kin(s, sd, sdd)
    pts = np.column_stack([p2 + center[:2], np.full(len(t), altitude)])
    vel = np.column_stack([v2, np.zeros(len(t))])
    acc = np.column_stack([a2, np.zeros(len(t))])
    fixed = {i: {1: vel[i], 2: acc[i]} for i in range(1, n)}
    opts = PlanOptions(v_max=speed, a_max=max(float(np.max(np.linalg.norm(acc, axis=1))), 0.1), yaw=yaw)
    meta = {"builtin": name, "speed": speed, "laps": laps, "ramp_laps": ramp, "perimeter": perim,
            "altitude": altitude, **meta}
    return plan_points(pts, np.diff(t), Constraints(fixed=fixed), opts, name=name, extra_meta=meta)


def circle(accel_g: float = 1.0, radius: float = 2.0, laps: float = 2.0, ramp: float = 1.0,
           altitude: float = 1.5, center=(0.0, 0.0), yaw: str = "follow") -> Trajectory:
    """Counter-clockwise circle at constant speed sqrt(accel_g g radius); starts at (cx + r, cy)."""
    _check("accel_g", accel_g, 0.05, 6.0)
    _check("radius", radius, 0.2, 100.0)
    c = np.array([*center, 0.0], float) if len(center) == 2 else _vec("center", center)
    speed = math.sqrt(accel_g * GRAVITY * radius)
    curve = _Curve(lambda th: np.column_stack([radius * np.cos(th), radius * np.sin(th)]))
    return _closed_curve("circle", *_curve_kinematics(curve), speed, laps, ramp, altitude, c, 16, yaw,
                         {"accel_g": accel_g, "radius": radius})


def figure8(size: float = 2.0, speed: float = 2.0, laps: float = 2.0, ramp: float = 0.5,
            altitude: float = 1.5, center=(0.0, 0.0), yaw: str = "follow") -> Trajectory:
    """Lemniscate of Gerono: x = size sin(theta), y = size sin(theta) cos(theta) (an even figure 8)."""
    _check("size", size, 0.2, 100.0)
    _check("speed", speed, 0.1, 30.0)
    c = np.array([*center, 0.0], float)
    curve = _Curve(lambda th: np.column_stack([size * np.sin(th), size * np.sin(th) * np.cos(th)]))
    return _closed_curve("figure8", *_curve_kinematics(curve), speed, laps, ramp, altitude, c, 32, yaw,
                         {"size": size})


def lemniscate(size: float = 2.0, speed: float = 2.0, laps: float = 2.0, ramp: float = 0.5,
               altitude: float = 1.5, center=(0.0, 0.0), yaw: str = "follow") -> Trajectory:
    """Lemniscate of Bernoulli with half-width ``size``."""
    _check("size", size, 0.2, 100.0)
    _check("speed", speed, 0.1, 30.0)
    c = np.array([*center, 0.0], float)

    def pt(th):
        d = 1.0 + np.sin(th) ** 2
        return np.column_stack([size * np.cos(th) / d, size * np.sin(th) * np.cos(th) / d])

    return _closed_curve("lemniscate", *_curve_kinematics(_Curve(pt)), speed, laps, ramp, altitude, c, 32, yaw,
                         {"size": size})


def _smooth_turn(width: float, ease: float = 0.3, n: int = 4001):
    """A 180 deg turn whose curvature rises and falls smoothly (no step at the straights).

    Curvature shape over the turn's arc-length fraction u: smoothstep up over ``ease``, flat, smoothstep
    down; scaled so the heading turns by pi and the turn spans ``width`` sideways. Returns the turn length
    and tables (u, heading, curvature x length, x, y) for u in [0, 1] with x, y per unit turn length.
    """
    u = np.linspace(0.0, 1.0, n)
    ramp = np.clip(np.minimum(u, 1.0 - u) / ease, 0.0, 1.0)
    w = ramp * ramp * (3.0 - 2.0 * ramp)
    W = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(u))])
    heading = math.pi * W / W[-1]
    kappa_l = math.pi * w / W[-1]  # d heading / du
    x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(heading[1:]) + np.cos(heading[:-1])) * np.diff(u))])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(heading[1:]) + np.sin(heading[:-1])) * np.diff(u))])
    length = width / y[-1]
    return length, u, heading, kappa_l, x, y


def racetrack(length: float = 30.0, width: float = 10.0, speed: float = 8.0, laps: float = 2.0,
              ramp: float = 0.5, altitude: float = 2.0, center=(0.0, 0.0), yaw: str = "follow") -> Trajectory:
    """A track ``length`` long overall and ``width`` wide: two straights joined by 180 deg turns.

    The turns have continuously varying curvature, so lateral acceleration builds up smoothly (its peak is
    about 1.05 v^2 / (width / 2)); they bulge beyond the straights, which are shortened so the whole track
    fits in ``length`` x ``width`` (centred on ``center``). Efficiency runs: long straights in a hall.
    """
    _check("length", length, 0.5, 1000.0)
    _check("width", width, 0.5, 1000.0)
    _check("speed", speed, 0.1, 30.0)
    Lt, u_tab, h_tab, k_tab, x_tab, y_tab = _smooth_turn(width)
    bulge = float(np.max(x_tab)) * Lt
    L = length - 2.0 * bulge
    if L < 0.0:
        raise PlanError(f"racetrack: length {length:g} m is too short for turns {width:g} m wide "
                        f"(needs at least {2 * bulge:.2f} m)")
    perim = 2 * L + 2 * Lt
    c = np.array([*center, 0.0], float)

    def kin(s, sd, sdd):
        s = s % perim
        p = np.empty((len(s), 2))
        head = np.empty(len(s))
        kap = np.zeros(len(s))
        for part, (s0, x0, y0, h0) in enumerate(
            [(0.0, -L / 2, -width / 2, 0.0), (L, L / 2, -width / 2, 0.0),
             (L + Lt, L / 2, width / 2, math.pi), (2 * L + Lt, -L / 2, width / 2, math.pi)]
        ):
            seg_len = L if part % 2 == 0 else Lt
            m = (s >= s0) & (s < s0 + seg_len) if part < 3 else (s >= s0)
            d = s[m] - s0
            if part % 2 == 0:  # straight
                p[m, 0] = x0 + d * math.cos(h0)
                p[m, 1] = y0 + d * math.sin(h0)
                head[m] = h0
            else:  # turn, local frame rotated by h0
                uu = d / Lt
                xl = np.interp(uu, u_tab, x_tab) * Lt
                yl = np.interp(uu, u_tab, y_tab) * Lt
                ch, sh = math.cos(h0), math.sin(h0)
                p[m, 0] = x0 + ch * xl - sh * yl
                p[m, 1] = y0 + sh * xl + ch * yl
                head[m] = h0 + np.interp(uu, u_tab, h_tab)
                kap[m] = np.interp(uu, u_tab, k_tab) / Lt
        tx, ty = np.cos(head), np.sin(head)
        v = np.column_stack([tx * sd, ty * sd])
        a = np.column_stack([-ty * kap * sd**2 + tx * sdd, tx * kap * sd**2 + ty * sdd])
        return p, v, a

    per_lap = max(16, int(math.ceil(perim / max(speed * 0.25, 0.5))))
    return _closed_curve("racetrack", perim, kin, speed, laps, ramp, altitude, c, per_lap, yaw,
                         {"length": length, "width": width, "straight": L})


def build(name: str, **params) -> Trajectory:
    """Build a built-in by name with its keyword parameters (unknown parameters are refused)."""
    funcs = {"hover": hover, "takeoff": takeoff, "land": land, "line": line, "circle": circle,
             "figure8": figure8, "lemniscate": lemniscate, "racetrack": racetrack, "cruise": cruise, "step": step}
    if name not in funcs:
        raise PlanError(f"unknown built-in '{name}' ({', '.join(BUILTINS)})")
    import inspect

    f = funcs[name]
    allowed = set(inspect.signature(f).parameters)
    bad = sorted(set(params) - allowed)
    if bad:
        raise PlanError(f"built-in '{name}' takes no parameter(s) {bad}; it takes {sorted(allowed)}")
    return f(**params)
