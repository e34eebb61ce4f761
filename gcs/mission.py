"""Planning as a service: a request (a built-in or waypoints) in, the trajectory, its feasibility report and
preview samples out. The REST API and the console use this; nothing here talks to a vehicle.

Anyone may plan (it changes nothing), so the cost of a request is bounded before any work starts: at most
:data:`MAX_WAYPOINTS` waypoints (counted before the file is validated), a waypoint file's text at most
:data:`MAX_TEXT` characters, and at most :data:`PLAN_SEGMENTS_MAX` segments per plan (estimated from the
request). What no estimate sees (a time allocation that runs all its iterations) is stopped by the time budget
of the planning workers (gcs/plan_workers.py, which run :func:`serve`). Coordinates are bounded
(:data:`COORD_MAX`) and a plan that comes out non-finite is refused, so no input reaches a response as NaN or
infinity.
"""

from __future__ import annotations

import inspect
import json
import math
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, StrictBool

from flight.airframe import DEFAULT_AIRFRAME, AirframeError, available_airframes, get_airframe
from flight.traj import builtins, feasibility, planner, transition, waypoints
from flight.traj.minsnap import PlanError
from flight.traj.poly import Piecewise
from flight.traj.trajectory import Trajectory, TrajectoryFormatError

AIRFRAMES = tuple(available_airframes())
"""The airframes a request may name: the TOML files shipped in flight/airframes (never a path)."""
AirframeName = Literal[AIRFRAMES]  # type: ignore[valid-type]
COORD_MAX = 10_000.0
"""Largest coordinate a request may give, in any axis [m] (a position, a geofence corner, a built-in's centre)."""
PARAM_MAX = 100_000.0
"""Largest magnitude of a built-in's numeric parameter (each built-in has its own tighter bounds)."""
MAX_WAYPOINTS = 1000
"""Waypoints per plan at most (``waypoints`` JSON and waypoint files alike)."""
MAX_TEXT = 256 * 1024
"""A waypoint file's text at most [characters]: 256 per waypoint at the waypoint limit."""
PLAN_SEGMENTS_MAX = 4000
"""Segments a request may plan at most: a fixed-time minimum snap costs about 0.6 ms per segment on the 2-core
reference machine (a 3968-segment figure 8: 2.4 s), so a request estimated above is refused before any work."""
UPLOAD_SEGMENTS_MAX = 20_000
"""Segments of an already planned ``trajectory`` at most (only checked, not planned: bounded sampling)."""
MAX_PREVIEW = 2000
CLOSED_CURVE_SEGMENTS_PER_LAP = {"circle": 16, "figure8": 32, "lemniscate": 32}
"""Segments per lap of the closed-curve built-ins (flight/traj/builtins.py; racetrack's depends on its size,
:func:`builtin_segments`). tests/system/test_gcs_http.py checks these against what the built-ins plan."""

Coord = Annotated[float, Field(ge=-COORD_MAX, le=COORD_MAX)]
Vec3 = tuple[Coord, Coord, Coord]
Box = tuple[Coord, Coord, Coord, Coord, Coord, Coord]
ParamNumber = Annotated[float, Field(ge=-PARAM_MAX, le=PARAM_MAX)]
ParamValue = (StrictBool | ParamNumber | Annotated[list[ParamNumber], Field(max_length=3)]
              | Annotated[str, Field(max_length=32)])
"""A built-in's parameter: a switch (``wing_borne``), a number, a point or a word; a JSON true stays a bool."""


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
    builtin: str | None = Field(None, max_length=32,
                                description=f"built-in generator: {', '.join(builtins.BUILTINS)}")
    params: dict[Annotated[str, Field(max_length=32)], ParamValue] = Field(
        default_factory=dict, max_length=16, description="built-in parameters")
    waypoints: dict | None = Field(None, description=f"a waypoint file's content (see docs/planner.md); at most "
                                                     f"{MAX_WAYPOINTS} waypoints")
    text: str | None = Field(None, max_length=MAX_TEXT, description=f"a waypoint file's text; at most "
                                                                    f"{MAX_WAYPOINTS} waypoints")
    format: Literal["yaml", "json", "csv"] | None = Field(None, description="format of ``text``")
    airframe: AirframeName | None = Field(None, description="airframe to check against, by name "
                                                            "(default: the vehicle's)")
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
            if p.name == "wing_model":
                params["wing_borne"] = False  # the request's word for it: the gcs builds the vehicle's wing model
                continue
            d = p.default
            params[p.name] = list(d) if isinstance(d, tuple) else d
        out[name] = {"doc": (f.__doc__ or "").strip().split("\n")[0], "params": params}
    return out


def _wing_model(af) -> tuple:
    """(the controller's wing model, mass) of ``af`` for a wing-borne cruise; MissionError without wings."""
    from flight.control.wingmodel import WingModel

    try:
        return WingModel(af), af.mass
    except ValueError as err:
        raise MissionError(f"params: wing_borne: {err}") from None


def known_airframe(name: str | None) -> bool:
    """Whether ``name`` is one of the shipped airframes (what a request may name)."""
    return name in AIRFRAMES


def builtin_segments(name: str, params: dict) -> int:
    """The segments a built-in with ``params`` will plan, without planning it (0 for the few-segment ones, or
    when a parameter is of the wrong type: the built-in refuses it itself)."""
    if name not in (*CLOSED_CURVE_SEGMENTS_PER_LAP, "racetrack"):
        return 0
    defaults = {p.name: p.default for p in inspect.signature(getattr(builtins, name)).parameters.values()}
    try:
        laps, ramp = float(params.get("laps", defaults["laps"])), float(params.get("ramp", defaults["ramp"]))
        if name == "racetrack":
            per_lap = _racetrack_segments_per_lap(float(params.get("length", defaults["length"])),
                                                  float(params.get("width", defaults["width"])),
                                                  float(params.get("speed", defaults["speed"])))
        else:
            per_lap = CLOSED_CURVE_SEGMENTS_PER_LAP[name]
    except (TypeError, ValueError):
        return 0
    if not (math.isfinite(laps) and math.isfinite(ramp)):
        return 0
    return max(3, math.ceil((2 * ramp + laps) * per_lap))


def _racetrack_segments_per_lap(length: float, width: float, speed: float) -> int:
    """builtins.racetrack's segments per lap: one per quarter second of flight, at least one per 0.5 m."""
    if not (0.5 <= width <= 1000.0 and 0.5 <= length <= 1000.0 and 0.1 <= speed <= 30.0):
        return 0  # out of the built-in's own bounds: it refuses them before planning
    turn_length, *_, x_tab, _ = builtins._smooth_turn(width)  # the turns' shape: what the built-in uses
    straight = length - 2.0 * float(np.max(x_tab)) * turn_length
    perim = 2 * max(straight, 0.0) + 2 * turn_length
    return max(16, math.ceil(perim / max(speed * 0.25, 0.5)))


def _count_limit(count: int, what: str) -> None:
    if count > MAX_WAYPOINTS:
        raise MissionError(f"{what}: {count} waypoints; at most {MAX_WAYPOINTS} per plan")


def _waypoint_count(data) -> int:
    """Waypoints in a parsed waypoint document (a mapping with a 'waypoints' list, or a list); 0 if neither."""
    if isinstance(data, dict):
        data = data.get("waypoints")
    return len(data) if isinstance(data, list) else 0


def waypoint_set(req: PlanRequest) -> waypoints.WaypointSet:
    """The request's waypoints, counted before they are validated (their cost grows with the count):
    MissionError naming the count and :data:`MAX_WAYPOINTS` above it."""
    if req.waypoints is not None:
        _count_limit(_waypoint_count(req.waypoints), "waypoints")
        wps = waypoints.validate(req.waypoints, "waypoints")
    else:
        wps = _text_waypoints(req.text or "", req.format)
    _check_range(wps)
    return wps


def _text_waypoints(text: str, fmt: str | None) -> waypoints.WaypointSet:
    """A waypoint file's waypoints, counted before they are validated."""
    source = "waypoint file"
    if fmt is None:
        raise MissionError("format: give yaml, json or csv with text")
    if len(text) > MAX_TEXT:
        raise MissionError(f"text: {len(text)} characters; a waypoint file has at most {MAX_TEXT}")
    if fmt == "csv":
        # Rows are at most the lines that are neither blank nor comments, less the header.
        rows = sum(1 for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#"))
        _count_limit(max(rows - 1, 0), source)
        return waypoints.parse(text, "csv", source)
    try:
        data = json.loads(text) if fmt == "json" else yaml.load(text, Loader=_YAML_LOADER)
    except json.JSONDecodeError as err:
        raise MissionError(f"{source}: not valid JSON: {err}") from None
    except yaml.YAMLError as err:
        raise MissionError(f"{source}: not valid YAML: {str(err)[:500]}") from None
    _count_limit(_waypoint_count(data), source)
    return waypoints.validate(data, source)


_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""libyaml's safe loader where it is built in: 5-20x faster than the pure-Python one on a waypoint file."""


def _check_range(wps: waypoints.WaypointSet) -> None:
    """Every waypoint's position, velocity and acceleration within :data:`COORD_MAX` (the planner's numbers stay
    finite)."""
    for i, w in enumerate(wps.waypoints):
        for name in ("position", "velocity", "acceleration"):
            v = getattr(w, name)
            if v is not None and max(abs(x) for x in v) > COORD_MAX:
                raise MissionError(f"waypoint {i} field '{name}': {list(v)} exceeds +-{COORD_MAX:g} in an axis")


def limits_from(req: PlanRequest) -> feasibility.Limits:
    """The feasibility limits of a request, with its geofence."""
    lim = req.limits
    box = req.geofence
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


def _airframe(name: str):
    if not known_airframe(name):
        raise MissionError(f"airframe: unknown airframe '{str(name)[:64]}'; known: {', '.join(AIRFRAMES)}")
    try:
        return get_airframe(name)
    except (AirframeError, OSError, ValueError) as err:
        raise MissionError(f"airframe: {err}") from None


def check(traj: Trajectory, req: PlanRequest, default_airframe: str = DEFAULT_AIRFRAME) -> feasibility.Report:
    """Check an already planned trajectory with a request's limits, geofence and airframe."""
    if traj.position.segments > UPLOAD_SEGMENTS_MAX:
        raise MissionError(f"trajectory: {traj.position.segments} segments; at most {UPLOAD_SEGMENTS_MAX}")
    require_finite(traj)
    af = _airframe(req.airframe or default_airframe)
    report = feasibility.check(traj, af, limits_from(req))
    traj.metadata["feasible"] = report.feasible
    return report


def require_finite(traj: Trajectory) -> None:
    """MissionError unless every coefficient is finite and the path stays within :data:`COORD_MAX` (a
    polynomial in tau on [0, 1] is bounded by the sum of its coefficients' magnitudes)."""
    c = traj.position.coeffs
    yaw = getattr(traj.yaw, "coeffs", None)
    if not (np.all(np.isfinite(c)) and (yaw is None or np.all(np.isfinite(yaw)))):
        raise MissionError("trajectory: not finite (a coefficient is NaN or infinite: inputs too large?)")
    reach = float(np.max(np.abs(c).sum(axis=1))) if c.size else 0.0
    if reach > 10 * COORD_MAX:
        raise MissionError(f"trajectory: reaches {reach:.3g} m from the origin; at most {COORD_MAX:g} m")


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
    return Trajectory(Piecewise(traj.position.durations, c), traj.yaw, dict(traj.metadata), traj.tilt)


def _segment_budget(segments: int, what: str) -> None:
    if segments > PLAN_SEGMENTS_MAX:
        raise MissionError(f"{what}: would plan {segments} segments; the planning budget is {PLAN_SEGMENTS_MAX} "
                           f"(about 2.5 s): fewer laps, or upload a trajectory planned offline (xwing plan -o)")


def precheck(req: PlanRequest) -> None:
    """The checks of a request's size that need no parsing (microseconds): one source given, the count of
    ``waypoints`` JSON, a built-in's segments. MissionError naming the count and the limit."""
    given = [x for x in ("builtin", "waypoints", "text") if getattr(req, x) is not None]
    if len(given) != 1:
        raise MissionError(f"give exactly one of builtin, waypoints, text (got {given or 'none'})")
    if req.waypoints is not None:
        _count_limit(_waypoint_count(req.waypoints), "waypoints")
    if req.builtin is not None:
        _segment_budget(builtin_segments(req.builtin, req.params), f"builtin '{req.builtin}'")


def build(req: PlanRequest, default_airframe: str = DEFAULT_AIRFRAME) -> tuple[Trajectory, feasibility.Report, object]:
    """Plan and check; raises MissionError on bad input (an infeasible plan is a report, not an error).

    Every limit on the request's size (waypoints, text, segments) is checked before any planning work."""
    precheck(req)
    af = _airframe(req.airframe or default_airframe)
    lim = req.limits
    try:
        limits = limits_from(req)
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
            wing_borne = req.builtin == "cruise" and params.pop("wing_borne", False)
            if "wing_model" in params:
                raise MissionError("params: wing_model is not a request parameter (use wing_borne: true)")
            if wing_borne is not False and wing_borne is not True:
                raise MissionError(f"params: wing_borne must be true or false (got {wing_borne!r})")
            if wing_borne:
                params["wing_model"] = _wing_model(af)
                params.setdefault("accel", transition.ACCEL)
            traj = builtins.build(req.builtin, **params)
            if wing_borne and traj.tilt is None:  # the built-in fell back to a quad's cruise
                speed = traj.metadata.get("speed")
                start = transition.wing_borne_speed(*params["wing_model"])
                raise MissionError(f"params: speed {speed:g} m/s has no wing-borne branch for '{af.name}' "
                                   f"(its wing model's starts at {start:.1f} m/s)")
        else:
            wps = waypoint_set(req)
            _segment_budget(len(wps.waypoints) - 1, "waypoints")
            outside = first_outside(geofence, wps)
            if outside:
                raise MissionError(outside)
            opts = planner.PlanOptions(v_max=lim.v_max or wps.v_max or 2.0, a_max=lim.a_max or wps.a_max or 4.0,
                                       yaw=req.yaw or wps.yaw or "follow")
            traj = planner.plan(wps, opts)
    except (PlanError, waypoints.WaypointError, TrajectoryFormatError, transition.TransitionError) as err:
        raise MissionError(str(err)) from None
    except TypeError as err:  # a parameter of the wrong type for a built-in
        raise MissionError(f"params: {err}") from None
    if req.start_at is not None:
        traj = translated(traj, req.start_at)
    require_finite(traj)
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


def _finite(value, depth: int = 0):
    """``value`` with every non-finite float as None, and anything nested deeper than 32 levels (a trajectory's
    free-form metadata) as None: a JSON response never holds NaN."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict | list | tuple) and depth >= 32:
        return None
    if isinstance(value, dict):
        return {k: _finite(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v, depth + 1) for v in value]
    return value


def plan_response(traj: Trajectory, report: feasibility.Report, n: int) -> dict:
    """The JSON of a plan: name, duration, report (non-finite numbers as null), trajectory and preview samples;
    MissionError when the preview is not finite (a trajectory whose derivatives overflow)."""
    pre = preview(traj, n)
    if not all(np.all(np.isfinite(pre[k])) for k in ("t", "position", "speed", "accel_g")):
        raise MissionError("trajectory: its speed or acceleration is not finite (a segment too short?)")
    return {"name": traj.metadata.get("name"), "duration": traj.duration, "segments": traj.position.segments,
            "yaw": traj.yaw_mode, "airframe": traj.metadata.get("airframe"), "report": _finite(report.as_dict()),
            "trajectory": _finite(traj.to_dict()), "preview": pre}


def serve(task: str, payload: dict) -> dict:
    """What a planning worker computes (gcs/plan_workers.py), as the plan's JSON (:func:`plan_response`):

    - ``"plan"``: ``payload["request"]`` (a PlanRequest) planned and checked;
    - ``"check"``: ``payload["trajectory"]`` (a planned trajectory's JSON) moved to the request's ``start_at``
      and checked with the request's limits, geofence and airframe.

    MissionError for bad input."""
    req: PlanRequest = payload["request"]
    if task == "plan":
        traj, report, _ = build(req)
    elif task == "check":
        try:
            traj = Trajectory.from_dict(payload["trajectory"], "trajectory")
        except (TrajectoryFormatError, ValueError) as err:
            raise MissionError(str(err)) from None
        if req.start_at is not None:
            traj = translated(traj, req.start_at)
        report = check(traj, req)
    else:
        raise ValueError(f"task '{task}': plan or check")
    return plan_response(traj, report, req.preview_samples)
