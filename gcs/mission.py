"""Planning as a service: a request (a built-in or waypoints) in, the trajectory, its feasibility report and
preview samples out. The REST API and the console use this; nothing here talks to a vehicle.
"""

from __future__ import annotations

import inspect
import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from flight.airframe import AirframeError, get_airframe
from flight.traj import builtins, feasibility, planner, waypoints
from flight.traj.minsnap import PlanError
from flight.traj.poly import Piecewise
from flight.traj.trajectory import Trajectory, TrajectoryFormatError

Vec3 = tuple[float, float, float]
Box = tuple[float, float, float, float, float, float]
MAX_PREVIEW = 2000


class MissionError(ValueError):
    """Bad planning input; the message names the field and the limit."""


class LimitsModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    v_max: float | None = Field(None, gt=0.0, le=50.0, description="speed limit [m/s]")
    a_max: float | None = Field(None, gt=0.0, le=100.0, description="acceleration limit, gravity excluded [m/s^2]")
    tilt_max_deg: float = Field(80.0, gt=0.0, le=90.0, description="thrust-axis tilt limit [deg]")
    body_rate_max: float = Field(8.0, gt=0.0, le=50.0, description="body-rate limit [rad/s]")
    z_min: float = Field(0.0, ge=-10.0, le=100.0, description="lowest CG height [m]")
    duration_max: float = Field(300.0, gt=0.0, le=3600.0, description="longest flight [s]")
    thrust_margin: float = Field(0.2, ge=0.0, le=2.0, description="thrust held back for unmodelled aero [-]")


class PlanRequest(BaseModel):
    """One of ``builtin``, ``waypoints`` (the waypoint file as JSON) or ``text`` + ``format`` (a file's text)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    builtin: str | None = Field(None, description=f"built-in generator: {', '.join(builtins.BUILTINS)}")
    params: dict[str, float | list[float] | str] = Field(default_factory=dict, description="built-in parameters")
    waypoints: dict | None = Field(None, description="a waypoint file's content (see docs/planner.md)")
    text: str | None = Field(None, max_length=5_000_000, description="a waypoint file's text")
    format: Literal["yaml", "json", "csv"] | None = Field(None, description="format of ``text``")
    airframe: str | None = Field(None, description="airframe to check against (default: the vehicle's)")
    yaw: Literal["follow", "fixed", "waypoints"] | None = None
    limits: LimitsModel = Field(default_factory=LimitsModel)
    geofence: Box | None = Field(None, description="box x0, y0, z0, x1, y1, z1 [m]")
    start_at: Vec3 | None = Field(None, description="move the trajectory so that it starts here [m]")
    preview_samples: int = Field(400, ge=10, le=MAX_PREVIEW)


def builtin_catalog() -> dict[str, dict]:
    """Every built-in with its parameters and defaults (for the console's forms)."""
    out = {}
    for name in builtins.BUILTINS:
        f = getattr(builtins, name)
        params = {}
        for p in inspect.signature(f).parameters.values():
            d = p.default
            params[p.name] = list(d) if isinstance(d, tuple) else d
        out[name] = {"doc": (f.__doc__ or "").strip().split("\n")[0], "params": params}
    return out


def limits_from(req: PlanRequest, fence: Box | None = None) -> feasibility.Limits:
    """The feasibility limits of a request; its own geofence wins over the vehicle's ``fence``."""
    lim = req.limits
    box = req.geofence or fence
    try:
        fence_obj = feasibility.Geofence.box(*box) if box is not None else None
    except (PlanError, ValueError) as err:
        raise MissionError(f"geofence: {err}") from None
    kw = {"tilt_max_deg": lim.tilt_max_deg, "body_rate_max": lim.body_rate_max, "z_min": lim.z_min,
          "duration_max": lim.duration_max, "thrust_margin": lim.thrust_margin,
          "geofence": fence_obj}
    if lim.v_max is not None:
        kw["v_max"] = lim.v_max
    if lim.a_max is not None:
        kw["a_max"] = lim.a_max
    try:
        return feasibility.Limits(**kw)
    except PlanError as err:
        raise MissionError(str(err)) from None


def check(traj: Trajectory, req: PlanRequest, airframe: str, fence: Box | None = None) -> feasibility.Report:
    """Check an already planned trajectory with a request's limits."""
    try:
        af = get_airframe(airframe)
    except (AirframeError, FileNotFoundError, ValueError) as err:
        raise MissionError(f"airframe: {err}") from None
    report = feasibility.check(traj, af, limits_from(req, fence))
    traj.metadata["feasible"] = report.feasible
    return report


def first_outside(fence: feasibility.Geofence | None, wps: waypoints.WaypointSet) -> str | None:
    """The first waypoint outside the geofence, as a message; None when all are inside (or no fence)."""
    if fence is None:
        return None
    pts = np.array([w.position for w in wps.waypoints])
    outside = (fence.margin(pts) < 0).nonzero()[0]
    if not len(outside):
        return None
    i = int(outside[0])
    return f"waypoint {i} at {list(wps.waypoints[i].position)} is outside the geofence"


def translated(traj: Trajectory, start: Vec3) -> Trajectory:
    """The same trajectory moved rigidly so that it starts at ``start`` (yaw unchanged)."""
    p0 = traj.position.sample([0.0])[0, 0]
    c = traj.position.coeffs.copy()
    c[:, 0, :] += np.asarray(start, float) - p0  # the tau^0 term of every segment is its offset
    return Trajectory(Piecewise(traj.position.durations, c), traj.yaw, dict(traj.metadata))


def build(req: PlanRequest, default_airframe: str = "xwing-naca0015",
          fence: Box | None = None) -> tuple[Trajectory, feasibility.Report, object]:
    """Plan and check; raises MissionError on bad input (an infeasible plan is a report, not an error)."""
    name = req.airframe or default_airframe
    try:
        af = get_airframe(name)
    except (AirframeError, FileNotFoundError, ValueError) as err:
        raise MissionError(f"airframe: {err}") from None
    given = [x for x in ("builtin", "waypoints", "text") if getattr(req, x) is not None]
    if len(given) != 1:
        raise MissionError(f"give exactly one of builtin, waypoints, text (got {given or 'none'})")
    lim = req.limits
    try:
        limits = limits_from(req, fence)
        geofence = limits.geofence
        if req.builtin is not None:
            params = {k: (tuple(v) if isinstance(v, list) else v) for k, v in req.params.items()}
            known = req.builtin in builtins.BUILTINS
            allowed = set(inspect.signature(getattr(builtins, req.builtin)).parameters) if known else set()
            if "yaw" in allowed:
                params.setdefault("yaw", req.yaw or "follow")
            if req.builtin == "line":
                if lim.v_max is not None:
                    params.setdefault("v_max", lim.v_max)
                if lim.a_max is not None:
                    params.setdefault("a_max", lim.a_max)
            traj = builtins.build(req.builtin, **params)
        else:
            if req.text is not None:
                if req.format is None:
                    raise MissionError("format: give yaml, json or csv with text")
                wps = waypoints.parse(req.text, req.format, "waypoint file")
            else:
                wps = waypoints.validate(req.waypoints, "waypoints")
            outside = first_outside(geofence, wps)
            if outside:
                raise MissionError(outside)
            opts = planner.PlanOptions(v_max=lim.v_max or wps.v_max or 2.0, a_max=lim.a_max or wps.a_max or 4.0,
                                       yaw=req.yaw or wps.yaw or "follow")
            traj = planner.plan(wps, opts)
    except (PlanError, waypoints.WaypointError, TrajectoryFormatError) as err:
        raise MissionError(str(err)) from None
    except TypeError as err:  # a parameter of the wrong type for a built-in
        raise MissionError(f"params: {err}") from None
    if req.start_at is not None:
        traj = translated(traj, req.start_at)
    report = feasibility.check(traj, af, limits)
    traj.metadata["airframe"] = af.name
    traj.metadata["feasible"] = report.feasible
    return traj, report, af


def preview(traj: Trajectory, n: int = 400) -> dict:
    """Evenly spaced samples for plots and the 3D path."""
    t = np.linspace(0.0, traj.duration, n)
    s = traj.sample(t, 2)
    speed = np.linalg.norm(s["v"], axis=1)
    accel_g = np.linalg.norm(s["a"], axis=1) / 9.81
    r = lambda a: np.round(a, 4).tolist()  # noqa: E731
    return {"t": r(t), "position": r(s["p"]), "speed": r(speed), "accel_g": r(accel_g),
            "yaw": r(s["yaw"]) if "yaw" in s else None}


def plan_response(traj: Trajectory, report: feasibility.Report, n: int) -> dict:
    d = report.as_dict()
    for k, v in list(d.items()):
        if isinstance(v, float) and not math.isfinite(v):
            d[k] = None
    return {"name": traj.metadata.get("name"), "duration": traj.duration, "segments": traj.position.segments,
            "yaw": traj.yaw_mode, "airframe": traj.metadata.get("airframe"), "report": d,
            "trajectory": traj.to_dict(), "preview": preview(traj, n)}
