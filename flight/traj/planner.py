"""From waypoints to a :class:`Trajectory`: times (given or allocated), minimum snap, and the yaw law."""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from flight.traj import minsnap
from flight.traj.minsnap import Constraints, PlanError
from flight.traj.poly import Piecewise
from flight.traj.trajectory import FollowYaw, Trajectory
from flight.traj.waypoints import WaypointSet

YAW_MODES = ("follow", "fixed", "waypoints")


@dataclass(frozen=True)
class PlanOptions:
    v_max: float = 2.0
    """Speed limit for time allocation [m/s]."""
    a_max: float = 4.0
    """Acceleration limit for time allocation [m/s^2]."""
    yaw: str = "follow"
    """follow (heading along the horizontal velocity), fixed, or waypoints (min-jerk through yaw_deg)."""
    yaw_deg: float = 0.0
    """Heading for 'fixed', and held by 'follow' while the vehicle is slow before it first moves [deg]."""
    follow_threshold: float = 0.2
    """Horizontal speed under which 'follow' holds a heading [m/s] (thesis 6.2.2 uses 0.2 m/s)."""

    def __post_init__(self):
        for name in ("v_max", "a_max", "follow_threshold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise PlanError(f"{name} must be finite and > 0 (got {v})")
        if self.v_max > 50.0:
            raise PlanError(f"v_max must be <= 50 m/s (got {self.v_max})")
        if self.a_max > 100.0:
            raise PlanError(f"a_max must be <= 100 m/s^2 (got {self.a_max})")
        if self.yaw not in YAW_MODES:
            raise PlanError(f"unknown yaw mode '{self.yaw}' ({', '.join(YAW_MODES)})")
        if not math.isfinite(self.yaw_deg):
            raise PlanError("yaw_deg must be finite")


def constraints_from(wps: WaypointSet) -> Constraints:
    w = wps.waypoints
    n = len(w)

    def ends(wp) -> np.ndarray | None:
        if wp.velocity is None and wp.acceleration is None:
            return None
        out = np.zeros((3, 3))
        if wp.velocity is not None:
            out[0] = wp.velocity
        if wp.acceleration is not None:
            out[1] = wp.acceleration
        return out

    fixed: dict[int, dict[int, np.ndarray]] = {}
    for i in range(1, n - 1):
        f: dict[int, np.ndarray] = {}
        if w[i].velocity is not None:
            f[1] = np.array(w[i].velocity)
        if w[i].acceleration is not None:
            f[2] = np.array(w[i].acceleration)
        if f:
            fixed[i] = f
    return Constraints(start=ends(w[0]), end=ends(w[-1]), fixed=fixed or None)


def follow_holds(position: Piecewise, threshold: float, initial: float, per_segment: int = 64):
    """Intervals where the horizontal speed is below ``threshold`` and the heading each holds [rad]."""
    t = (position.starts[:-1, None] + position.durations[:, None] * np.linspace(0, 1, per_segment)[None, :]).ravel()
    t = np.unique(np.concatenate([t, [position.duration]]))
    v = position.sample(t, 1)[1]
    sp = np.hypot(v[:, 0], v[:, 1])
    heading = np.arctan2(v[:, 1], v[:, 0])
    slow = sp < threshold
    holds = []
    i = 0
    n = len(t)
    while i < n:
        if not slow[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and slow[j + 1]:
            j += 1
        if i == 0:
            h = heading[j + 1] if j + 1 < n else initial  # hold where it is about to go
        else:
            h = heading[i - 1]  # hold where it was going
        holds.append((float(t[i]), float(t[j]), float(h)))
        i = j + 1
    return tuple(holds)


def _yaw_law(wps: WaypointSet | None, position: Piecewise, opts: PlanOptions, yaw_mode: str):
    T = position.durations
    if yaw_mode == "fixed":
        c = np.zeros((len(T), 6, 1))
        c[:, 0, 0] = math.radians(opts.yaw_deg)
        return Piecewise(T, c)
    if yaw_mode == "waypoints":
        if wps is None:
            raise PlanError("yaw mode 'waypoints' needs waypoints with yaw_deg")
        heads = []
        for i, w in enumerate(wps.waypoints):
            if w.yaw_deg is None:
                raise PlanError(f"waypoint {i}: yaw mode 'waypoints' needs yaw_deg on every waypoint")
            h = math.radians(w.yaw_deg)
            if heads:  # unwrap: turn the short way
                h = heads[-1] + (h - heads[-1] + math.pi) % (2 * math.pi) - math.pi
            heads.append(h)
        return minsnap.solve(np.array(heads)[:, None], T, k=3)
    return FollowYaw(opts.follow_threshold, follow_holds(position, opts.follow_threshold, math.radians(opts.yaw_deg)))


def plan_points(points, durations, constraints: Constraints | None, opts: PlanOptions,
                wps: WaypointSet | None = None, name: str = "trajectory", extra_meta: dict | None = None) -> Trajectory:
    """Fixed-time minimum snap through points with the yaw law of ``opts``."""
    position = minsnap.solve(points, durations, 4, constraints)
    yaw_mode = opts.yaw
    yaw = _yaw_law(wps, position, opts, yaw_mode)
    meta = {
        "name": name,
        "planner": "xwing minimum snap (C6, banded solve)",
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "waypoints": int(np.asarray(points).shape[0]),
        "yaw": yaw_mode,
        "limits": {"v_max": opts.v_max, "a_max": opts.a_max},
        "start": [float(x) for x in np.asarray(points)[0]],
    }
    meta.update(extra_meta or {})
    return Trajectory(position, yaw, meta)


def plan(wps: WaypointSet, opts: PlanOptions | None = None) -> Trajectory:
    """Plan through a validated waypoint set: its times if it has them, else allocated from the limits."""
    if opts is None:
        opts = PlanOptions(v_max=wps.v_max or 2.0, a_max=wps.a_max or 4.0, yaw=wps.yaw or "follow")
    points = np.array([w.position for w in wps.waypoints], float)
    cons = constraints_from(wps)
    if wps.timed:
        times = np.array([w.time for w in wps.waypoints], float)
        durations = np.diff(times)
        allocation = None
    else:
        alloc = minsnap.allocate(points, opts.v_max, opts.a_max, 4, cons)
        durations = alloc.durations
        allocation = {"iterations": alloc.iterations, "scale": alloc.scale,
                      "snap_cost_initial": alloc.cost_initial, "snap_cost_optimised": alloc.cost_final}
    extra = {"allocation": allocation} if allocation else {}
    return plan_points(points, durations, cons, opts, wps, wps.name, extra)
