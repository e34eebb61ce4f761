"""The ground server: REST + WebSocket under /api, the console under /, the 3D scene under /viser.

Routes are thin: they check who is asking (gcs/auth.py), validate the body (pydantic), and hand over to the
fleet (Zenoh), the launcher (local processes), the planning service (gcs/mission.py) or the scene. Anything
that would reach a vehicle is validated first, so a refused request sends nothing. In front of the routes
(gcs/guards.py): the Host allow-list, the refusal of query-string tokens, the anonymous planning rate limit
and the body size limits. A 422 echoes at most a short excerpt of the input.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Body, Depends, FastAPI, HTTPException, Query, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flight import schemas as S
from flight.airframe import get_airframe
from flight.control.params import ControllerParams, ControllerParamsError, controller_params
from flight.supervisor import SupervisorParams
from gcs import guards, mission, replay
from gcs.analyze import LogError
from gcs.auth import OPERATOR, VIEWER, WS_PROTOCOL, WS_TOKEN_PREFIX, ControlLeases, Tokens
from gcs.fleet import CommandTimeout, Fleet
from gcs.launcher import Launcher, VehicleSpec
from gcs.plan_workers import PlanCrashed, PlanRefused, PlanWorkers
from gcs.recorder import repair_cut_logs
from gcs.streams import StreamHub
from gcs.viser_proxy import COOKIE as VISER_COOKIE
from gcs.viser_proxy import ViserSessions


def _web_dir() -> Path:
    """The console's files: beside the packages in a checkout (or an editable install), else where a wheel
    installs them (``share/xwing/web`` under the environment's prefix, pyproject's data-files)."""
    here = Path(__file__).resolve().parent.parent / "web"
    if (here / "index.html").exists():
        return here
    return Path(sys.prefix) / "share" / "xwing" / "web"


WEB_DIR = _web_dir()
VERBS = tuple(v for v in S.COMMAND_VERBS if v not in S.COMMAND_ARGS)
"""The verbs without arguments: one POST route each (load and params have their own routes)."""
STREAM_KINDS = ("state", "telemetry", "status", "events")
BODY_MAX = 2 * 2**20
"""Largest request body [bytes]: a plan request with the largest waypoint file (mission.MAX_TEXT characters, up
to 4 bytes each in UTF-8) fits."""
UPLOAD_BODY_MAX = 10 * 2**20
"""Largest body of an operator's trajectory upload [bytes]: a planned trajectory of mission.UPLOAD_SEGMENTS_MAX
segments at about 440 bytes each."""
PLAN_RATE = 5.0
"""POST /api/plan without the operator token: requests per second per client address (bursts of as many)."""
EXCERPT = 200
"""A 422 echoes at most this many characters of the input."""
_UPLOAD_PATH = re.compile(r"/api/vehicles/[^/]+/trajectory")


@dataclass
class Gcs:
    """Everything the routes share."""

    fleet: Fleet
    tokens: Tokens
    launcher: Launcher | None = None
    scene: Any = None
    """gcs.scene.Scene, or None when the 3D view is off."""
    allowed_origins: set[str] = field(default_factory=set)
    allowed_hosts: set[str] = field(default_factory=lambda: set(guards.LOOPBACK_HOSTS))
    """Host names the gcs answers to (gcs/guards.py allowed_hosts); any other Host header is refused."""
    viser_sessions: ViserSessions = field(default_factory=ViserSessions)
    """The session cookies of the 3D view (POST /api/viser/session issues them, the /viser proxy checks them)."""
    planner: PlanWorkers = field(default_factory=PlanWorkers)
    """The planning processes (each plan with its time budget; gcs/plan_workers.py), started on first use."""
    leases: ControlLeases = field(default_factory=ControlLeases)
    trajectories: dict[str, dict] = field(default_factory=dict)
    """Per vehicle: the last plan response uploaded (trajectory, report, preview)."""
    params: dict[str, dict] = field(default_factory=dict)
    """Per vehicle: the parameters set through the gcs ({'controller': {...}, 'supervisor': {...}})."""
    log_dirs: list[Path] = field(default_factory=list)
    recorder: Any = None
    """gcs.recorder.Recorder, or None."""
    started: float = field(default_factory=time.time)
    replays: replay.ReplaySessions = field(default_factory=replay.ReplaySessions)
    """The consoles' replay sessions (one per ``/api/replay`` WebSocket)."""
    log_cache: replay.LogCache = field(default_factory=replay.LogCache)
    """Parsed flight logs for replay, by file and mtime."""


# ---- request models ------------------------------------------------------------------------------
class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ControlRequest(_Body):
    takeover: bool = Field(False, description="take control from the console that holds it")


class ParamsRequest(_Body):
    controller: dict[str, float | int | bool | str] = Field(default_factory=dict)
    supervisor: dict[str, float | int | bool] = Field(default_factory=dict)


class SourceRequest(_Body):
    airframe: mission.AirframeName | None = Field(None, description="simulated airframe to switch to, by name")
    controller: Literal["indi", "ndi", "indi-noaero", "ndi-aero"] | None = None
    fc: str | None = Field(None, max_length=255,
                           description="real FC link for flight: udp:HOST:PORT or serial:DEVICE:BAUD; "
                                       "null with 'simulated': true goes back to the simulator")
    simulated: bool | None = None


class ReplayControl(_Body):
    """A message of the console over ``/api/replay``: any of these, applied in the order log, speed, t, playing."""

    log: str | None = Field(None, max_length=255, description="flight log to replay (a name from GET /api/logs)")
    speed: float | None = Field(None, ge=replay.SPEED_MIN, le=replay.SPEED_MAX,
                                description="replay seconds per second")
    t: float | None = Field(None, description="seek to this replay time [s], within 0..duration")
    playing: bool | None = None


class UploadRequest(mission.PlanRequest):
    """A plan request, or ``trajectory``: an already planned trajectory JSON (``xwing plan -o``).

    The vehicle's airframe and geofence always apply: ``airframe`` and ``geofence``, when given, must be the
    vehicle's (a request cannot widen the fence or check against a lighter airframe)."""

    trajectory: dict | None = Field(None, description=f"a planned trajectory; at most "
                                                      f"{mission.UPLOAD_SEGMENTS_MAX} segments")


# ---- what the console colours a vehicle's readings by (GET /api/vehicles/{vid}/limits) -------------------
INDI_RESIDUAL_WARN = 2.0
"""|INDI residual| shown amber above this [N m]: hover reads about 0.7, the 3 g circle about 1.6."""
INDI_RESIDUAL_BAD = 4.0
"""|INDI residual| shown red above this [N m]."""
CELL_FULL = 4.2
"""A charged LiPo cell at rest [V] (sim/battery.py's open-circuit voltage at full charge): 100 % on the console."""
AGE_WARN = {"fc_link_age": 1.2, "mocap_age": 0.1, "gcs_age": 0.3}
"""Link ages shown amber above these [s] (or above the red limit, if that is lower); red above the supervisor's."""


class Band(BaseModel):
    """A reading's colours on the console: amber above ``warn``, red above ``bad``."""

    warn: float
    bad: float


class ConsoleLimits(BaseModel):
    """The numbers the console's status strip compares one vehicle's readings with: its airframe's battery and
    its supervisor's limits as set through the gcs, so that the page copies none of them."""

    vehicle: str
    cells: int | None = Field(description="battery cells in series of the vehicle's airframe (null: an airframe "
                                          "this gcs does not know; the console then shows no percentage)")
    cell_empty: float = Field(description="cell voltage shown as 0 %: the supervisor's battery_low_cell, below "
                                          "which it lands [V]")
    cell_full: float = Field(description="cell voltage shown as 100 % [V]")
    fc_link_age: Band = Field(description="FC heartbeat age [s]; red above the supervisor's fc_heartbeat_timeout")
    mocap_age: Band = Field(description="mocap age [s]; red above the supervisor's estimate_timeout")
    gcs_age: Band = Field(description="gcs heartbeat age [s]; red above the supervisor's gcs_timeout (it holds)")
    indi_residual: Band = Field(description="norm of the INDI residual [N m]")


def console_limits(vid: str, airframe: str | None, supervisor: dict) -> ConsoleLimits:
    """The limits of vehicle ``vid`` flying ``airframe`` with the supervisor parameters set through the gcs."""
    sp = SupervisorParams(**supervisor)
    cells = get_airframe(airframe).params.battery.cells if mission.known_airframe(airframe) else None

    def age(name: str, bad: float) -> Band:
        return Band(warn=min(AGE_WARN[name], bad), bad=bad)

    return ConsoleLimits(vehicle=vid, cells=cells, cell_empty=sp.battery_low_cell, cell_full=CELL_FULL,
                         fc_link_age=age("fc_link_age", sp.fc_heartbeat_timeout),
                         mocap_age=age("mocap_age", sp.estimate_timeout), gcs_age=age("gcs_age", sp.gcs_timeout),
                         indi_residual=Band(warn=INDI_RESIDUAL_WARN, bad=INDI_RESIDUAL_BAD))


# ---- helpers ---------------------------------------------------------------------------------------
def _header_token(authorization: str | None, x_token: str | None) -> str | None:
    """The token of ``Authorization: Bearer T`` or else of ``X-Xwing-Token: T``; never from the query string."""
    auth = authorization or ""
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return x_token or None


def _token(request: Request) -> str | None:
    return _header_token(request.headers.get("authorization"), request.headers.get("x-xwing-token"))


def _ws_token(ws: WebSocket) -> str | None:
    """A WebSocket's token: an offered subprotocol ``xwing-token.T`` (browsers), else the Authorization or
    X-Xwing-Token header (scripts)."""
    for proto in ws.scope.get("subprotocols") or ():
        if proto.startswith(WS_TOKEN_PREFIX):
            return proto[len(WS_TOKEN_PREFIX):]
    return _header_token(ws.headers.get("authorization"), ws.headers.get("x-xwing-token"))


def _ws_subprotocol(ws: WebSocket) -> str | None:
    """The subprotocol to accept with: ``xwing`` when offered (never the token's)."""
    return WS_PROTOCOL if WS_PROTOCOL in (ws.scope.get("subprotocols") or ()) else None


def _excerpt(text: str, n: int = EXCERPT) -> str:
    """At most ``n`` characters of ``text`` (the cut marked with an ellipsis)."""
    return text if len(text) <= n else text[:n - 1] + "\u2026"


def _short_input(value: Any) -> Any:
    """A 422's ``input``: the value when its JSON is short, else the first :data:`EXCERPT` characters of it."""
    try:
        text = value if isinstance(value, str) else json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        text = repr(value)
    else:
        if len(text) <= EXCERPT:
            return value
    return _excerpt(text)


def _json_safe(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
        return True
    except (TypeError, ValueError):
        return False


async def validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 shape (``detail``: [{loc, msg, type, input, ctx}]) with ``input`` cut to a short excerpt
    and ``ctx`` only when it is plain JSON: a 10 MB field never comes back whole."""
    out = []
    for e in exc.errors()[:20]:
        item = {"loc": list(e.get("loc", ())), "msg": _excerpt(str(e.get("msg", "")), 500),
                "type": e.get("type", "value_error")}
        if "input" in e:
            item["input"] = _short_input(e["input"])
        ctx = e.get("ctx")
        if ctx is not None and _json_safe(ctx) and len(json.dumps(ctx)) <= EXCERPT:
            item["ctx"] = ctx
        out.append(item)
    return JSONResponse({"detail": out}, status_code=422)


def _refuse(err: Exception) -> HTTPException:
    """A 422 for a planning or format error; its message is at most 2000 characters."""
    return HTTPException(422, detail=_excerpt(str(err), 2000))


def _planned(gcs: Gcs, task: str, payload: dict, operator: bool, as_json: bool = False) -> dict | bytes:
    """The plan response from a planning worker (``as_json``: its JSON, serialised there); HTTPException for
    bad input, cost and busy planners (what needs no parsing is checked here first: an oversized request never
    waits for a worker)."""
    try:
        if task == "plan":
            mission.precheck(payload["request"])
        return gcs.planner.run(task, payload, operator, as_json)
    except mission.MissionError as err:
        raise _refuse(err) from None
    except PlanRefused as err:
        headers = {"Retry-After": str(err.retry_after)} if err.retry_after else None
        raise HTTPException(err.status, detail=err.detail, headers=headers) from None
    except PlanCrashed as err:
        raise HTTPException(500, detail=f"planner error: {_excerpt(str(err), 300)}") from None


def _console(request: Request) -> str:
    return (request.headers.get("x-xwing-console") or "default")[:64]


def _wall_ms() -> float:
    """UNIX time [ms], the stamp a page compares its own clock with (same host, or NTP-close)."""
    return round(time.time() * 1000.0, 1)


def _safe_label(text: str) -> str:
    """A console id as shown in the shared 3D view: letters, digits and ``_.-`` only, at most 64."""
    return "".join(c for c in text if c.isascii() and (c.isalnum() or c in "_.-"))[:64] or "console"


def _reply_or_raise(reply: dict) -> dict:
    if not reply.get("accepted", False):
        raise HTTPException(409, detail={"reason": reply.get("reason", "refused"), "mode": reply.get("mode"),
                                         "failing": reply.get("failing", [])})
    return reply


def require_operator(request: Request) -> str:
    """The console id of an operator request; 401 without a token, 403 for a viewer."""
    r = request.app.state.gcs.tokens.role(_token(request))
    if r is None:
        raise HTTPException(401, detail="this route changes state: send the operator token "
                                        "(Authorization: Bearer TOKEN)", headers={"WWW-Authenticate": "Bearer"})
    if r != OPERATOR:
        raise HTTPException(403, detail="a viewer token is read-only; this route needs the operator token")
    return _console(request)


Operator = Annotated[str, Depends(require_operator)]


def _is_operator(gcs: Gcs, scope: dict) -> bool:
    token = _header_token(guards.header(scope, b"authorization"), guards.header(scope, b"x-xwing-token"))
    return gcs.tokens.role(token) == OPERATOR


def _body_limit(gcs: Gcs, scope: dict) -> int | None:
    """The trajectory upload's larger body limit, for the operator only (others get the default)."""
    if scope.get("method") == "POST" and _UPLOAD_PATH.fullmatch(scope["path"]) and _is_operator(gcs, scope):
        return UPLOAD_BODY_MAX
    return None


def create_app(gcs: Gcs) -> FastAPI:
    app = FastAPI(title="xwing ground server", version="0.1.0",
                  description="Vehicles, commands, trajectory planning and validation, sim controls, logs. "
                              "Every state-changing route needs the operator token in a header (Authorization: "
                              "Bearer ..., or X-Xwing-Token); reads are open; the live streams need a viewer or "
                              "operator token (WebSocket: the subprotocol xwing-token.TOKEN or the header).")
    app.state.gcs = gcs
    app.state.streams = None  # gcs.streams.StreamHub of the live viewers, made on the event loop by the first
    app.add_exception_handler(RequestValidationError, validation_error)
    # Added innermost first: a request meets the Host check, CORS, the query-token refusal, the rate limit
    # and the body limit, in this order, before any route.
    app.add_middleware(guards.BodyLimit, limit=BODY_MAX, routes=lambda scope: _body_limit(gcs, scope))
    app.add_middleware(guards.PlanRateLimit, exempt=lambda scope: _is_operator(gcs, scope), rate=PLAN_RATE,
                       burst=PLAN_RATE)
    app.add_middleware(guards.QueryTokenRefusal)
    app.add_middleware(CORSMiddleware, allow_origins=sorted(gcs.allowed_origins), allow_credentials=False,
                       allow_methods=["GET", "POST", "DELETE"], allow_headers=["Authorization", "Content-Type",
                                                                               "X-Xwing-Console", "X-Xwing-Token"])
    app.add_middleware(guards.HostAllowList, hosts=gcs.allowed_hosts)

    def role(request: Request) -> str | None:
        return gcs.tokens.role(_token(request))

    def vehicle(vid: str):
        v = gcs.fleet.get(vid)
        if v is None:
            raise HTTPException(404, detail=f"no vehicle '{_excerpt(vid, 64)}' "
                                            f"(known: {', '.join(gcs.fleet.ids()) or 'none'})")
        return v

    def control(vid: str, console: str, takeover: bool = False) -> None:
        h = gcs.leases.acquire(vid, console, takeover)
        if h is not None:
            raise HTTPException(409, detail={"reason": f"vehicle '{vid}' is controlled by console '{h.console}' "
                                                       f"since {time.strftime('%H:%M:%S', time.localtime(h.since))};"
                                                       f" take over explicitly (POST /api/vehicles/{vid}/control "
                                                       "with takeover: true)", "holder": h.console})

    def command(vid: str, verb: str, console: str, args: dict | None = None) -> dict:
        vehicle(vid)
        control(vid, console)
        reply = None
        try:
            reply = gcs.fleet.command(vid, verb, args, operator=console)
            return reply
        except CommandTimeout as err:
            raise HTTPException(504, detail=str(err)) from None
        finally:
            if gcs.recorder is not None:
                logged = {"verb": verb, "operator": console,
                          "args": {k: ("<trajectory>" if k == "trajectory" else a) for k, a in (args or {}).items()}}
                gcs.recorder.on_command(vid, logged, reply)

    # ---- read-only --------------------------------------------------------------------------------
    @app.get("/api/health", tags=["server"])
    async def health():
        """Uptime and vehicles; answered on the event loop itself (no thread), so it shows the loop's health."""
        return {"ok": True, "uptime": round(time.time() - gcs.started, 1), "vehicles": gcs.fleet.ids(),
                "bus": gcs.fleet.bus_counts()}

    @app.get("/api/whoami", tags=["server"])
    def whoami(request: Request):
        """The role the given token has (operator, viewer or null) and this console's id."""
        return {"role": role(request), "console": _console(request)}

    @app.get("/api/vehicles", tags=["vehicles"])
    def vehicles():
        procs = gcs.launcher.status() if gcs.launcher else {}
        out = []
        for vid in gcs.fleet.ids():
            v = gcs.fleet.get(vid)
            h = gcs.leases.holder(vid)
            out.append({**v.summary(), "controlled_by": h.console if h else None, "processes": procs.get(vid)})
        return out

    @app.get("/api/vehicles/{vid}", tags=["vehicles"])
    def vehicle_detail(vid: str):
        v = vehicle(vid)
        h = gcs.leases.holder(vid)
        traj = gcs.trajectories.get(vid)
        return {**v.summary(), "status": v.status, "state": v.state, "telemetry": v.telemetry,
                "events": list(v.events)[-50:], "controlled_by": h.console if h else None,
                "trajectory": {k: traj[k] for k in ("name", "duration", "report", "preview")} if traj else None,
                "processes": (gcs.launcher.status().get(vid) if gcs.launcher else None),
                "heartbeat": v.heartbeat}

    @app.get("/api/vehicles/{vid}/events", tags=["vehicles"])
    def events(vid: str, limit: int = 200):
        return list(vehicle(vid).events)[-max(1, min(limit, 500)):]

    @app.get("/api/vehicles/{vid}/limits", tags=["vehicles"], response_model=ConsoleLimits)
    def vehicle_limits(vid: str) -> ConsoleLimits:
        """What the console colours this vehicle's battery, link ages and INDI residual by (ConsoleLimits)."""
        v = vehicle(vid)
        spec = gcs.launcher.spec(vid) if gcs.launcher else None
        airframe = (v.status or {}).get("airframe") or (spec.airframe if spec else None)
        return console_limits(vid, airframe, gcs.params.get(vid, {}).get("supervisor", {}))

    @app.get("/api/airframes", tags=["planning"])
    def airframes():
        """The airframes a request may name (``airframe`` fields accept only these names)."""
        out = []
        for name in mission.AIRFRAMES:
            af = get_airframe(name)
            out.append({"name": af.name, "description": af.params.description, "mass": af.mass,
                        "cells": af.params.battery.cells,
                        "max_thrust_per_motor": af.thrust_map.max_thrust(af.params.rotor.v_ref)})
        return out

    @app.get("/api/builtins", tags=["planning"])
    def builtin_list():
        return mission.builtin_catalog()

    @app.get("/api/params/schema", tags=["parameters"])
    def params_schema():
        """Every controller and supervisor parameter with its unit, bounds and default (JSON Schema)."""
        return {"controller": ControllerParams.model_json_schema(), "supervisor": SupervisorParams.model_json_schema()}

    @app.get("/api/vehicles/{vid}/params", tags=["parameters"])
    def params_get(vid: str):
        vehicle(vid)
        applied = gcs.params.get(vid, {})
        return {"controller": {**ControllerParams().model_dump(), **applied.get("controller", {})},
                "supervisor": {**SupervisorParams().model_dump(), **applied.get("supervisor", {})}}

    @app.get("/api/schemas", tags=["server"])
    def message_schemas():
        """JSON Schemas of every message on the wire (the WebSocket streams carry these)."""
        return S.json_schemas()

    # ---- planning (pure: nothing reaches a vehicle) ----------------------------------------------------
    @app.post("/api/plan", tags=["planning"])
    def plan(req: mission.PlanRequest, request: Request):
        """Plan a trajectory and check it against the airframe: the feasibility report and preview samples.

        Open to anyone (it changes nothing), within limits: at most mission.MAX_WAYPOINTS waypoints and
        mission.PLAN_SEGMENTS_MAX segments (422), the planning time budget (422), a body of at most 2 MiB
        (413); without the operator token 5 requests per second per client and one plan at a time (429).
        Planned in a worker process: the event loop never waits on it, nor shares its interpreter."""
        body = _planned(gcs, "plan", {"request": req}, role(request) == OPERATOR, as_json=True)
        return Response(body, media_type="application/json")

    # ---- commands ------------------------------------------------------------------------------------
    @app.post("/api/vehicles/{vid}/control", tags=["control"])
    def take_control(vid: str, console: Operator, req: ControlRequest | None = None):
        vehicle(vid)
        control(vid, console, takeover=bool(req and req.takeover))
        return {"vehicle": vid, "controlled_by": console}

    @app.delete("/api/vehicles/{vid}/control", tags=["control"])
    def release_control(vid: str, console: Operator):
        vehicle(vid)
        return {"vehicle": vid, "released": gcs.leases.release(vid, console)}

    def verb_route(verb: str):
        def route(vid: str, console: Operator):
            return _reply_or_raise(command(vid, verb, console))

        route.__name__ = f"cmd_{verb}"
        route.__doc__ = f"Send '{verb}' to the vehicle: 200 with its reply when accepted, 409 with the reason " \
                        "(and every failing arming check) when refused."
        return route

    for verb in VERBS:
        app.post(f"/api/vehicles/{{vid}}/{verb}", tags=["control"], name=f"cmd_{verb}")(verb_route(verb))

    @app.post("/api/vehicles/{vid}/trajectory", tags=["control"])
    def upload(vid: str, console: Operator, req: UploadRequest):
        """Plan (or take a planned trajectory), validate against the vehicle's airframe and geofence, load it.

        Infeasible: 422 with every violation, nothing sent. The vehicle's airframe and geofence always apply: a
        request naming another airframe or geofence gets 422 naming both."""
        v = vehicle(vid)
        spec = gcs.launcher.spec(vid) if gcs.launcher else None
        airframe = (v.status or {}).get("airframe") or (spec.airframe if spec else None) or "xwing-naca0015"
        fence = tuple(spec.geofence) if spec and spec.geofence is not None else None
        if not mission.known_airframe(airframe):
            raise HTTPException(409, detail=f"vehicle '{vid}' reports airframe '{_excerpt(str(airframe), 64)}', "
                                             f"not one this gcs knows ({', '.join(mission.AIRFRAMES)})")
        if req.airframe is not None and req.airframe != airframe:
            raise HTTPException(422, detail=f"airframe: the request names '{req.airframe}' but vehicle '{vid}' "
                                            f"flies '{airframe}'; its own airframe always applies (omit the field)")
        if req.geofence is not None and not _same_box(req.geofence, fence):
            raise HTTPException(422, detail=f"geofence: the request gives {list(req.geofence)} but vehicle '{vid}' "
                                            f"has {list(fence) if fence else 'none'}; its own geofence always "
                                            "applies (omit the field)")
        fields = {name: getattr(req, name) for name in mission.PlanRequest.model_fields}
        own = mission.PlanRequest.model_construct(**{**fields, "airframe": airframe, "geofence": fence})
        if req.trajectory is not None:
            if req.builtin or req.waypoints or req.text:
                raise HTTPException(422, detail="give a trajectory or a plan request, not both")
            resp = _planned(gcs, "check", {"request": own, "trajectory": req.trajectory}, True)
        else:
            resp = _planned(gcs, "plan", {"request": own}, True)
        if not resp["report"]["feasible"]:
            raise HTTPException(422, detail={"reason": f"infeasible for {airframe}: nothing was sent",
                                             "violations": resp["report"]["violations"], "report": resp["report"]})
        reply = _reply_or_raise(command(vid, "load", console, {"trajectory": resp["trajectory"]}))
        gcs.trajectories[vid] = resp
        if gcs.recorder is not None:
            gcs.recorder.on_trajectory(vid, resp["trajectory"])
        if gcs.scene is not None:
            gcs.scene.set_path(vid, resp["preview"]["position"])
        return {**reply, "name": resp["name"], "duration": resp["duration"], "report": resp["report"],
                "preview": resp["preview"]}

    @app.post("/api/vehicles/{vid}/params", tags=["parameters"])
    def params_set(vid: str, console: Operator, req: ParamsRequest):
        """Validated here and on the vehicle, applied together, on the ground only."""
        vehicle(vid)
        if not (req.controller or req.supervisor):
            raise HTTPException(422, detail="give controller and/or supervisor parameters")
        prev = gcs.params.get(vid, {})
        merged_c = {**prev.get("controller", {}), **req.controller}
        merged_s = {**prev.get("supervisor", {}), **req.supervisor}
        try:
            controller_params(**merged_c)
            SupervisorParams(**merged_s)
        except ControllerParamsError as err:
            raise HTTPException(422, detail=str(err)) from None
        except ValidationError as err:
            e = err.errors()[0]
            raise HTTPException(422, detail=f"supervisor parameter '{e['loc'][0]}': {e['msg']} "
                                            f"(got {e.get('input')!r})") from None
        args = {k: v for k, v in (("controller", req.controller), ("supervisor", req.supervisor)) if v}
        reply = _reply_or_raise(command(vid, "params", console, args))
        gcs.params[vid] = {"controller": merged_c, "supervisor": merged_s}
        return reply

    @app.post("/api/vehicles/{vid}/sim", tags=["simulation"])
    def sim_control(vid: str, console: Operator, req: S.SimControl):
        """Wind, gusts and faults of a simulated vehicle."""
        vehicle(vid)
        control(vid, console)
        spec = gcs.launcher.spec(vid) if gcs.launcher else None
        if spec is not None and not spec.simulated:
            raise HTTPException(409, detail=f"vehicle '{vid}' flies a real FC link: no simulator to control")
        try:
            return _reply_or_raise(gcs.fleet.sim_control(vid, req))
        except CommandTimeout as err:
            raise HTTPException(504, detail=str(err)) from None

    @app.post("/api/vehicles/{vid}/source", tags=["simulation"])
    def source(vid: str, console: Operator, req: SourceRequest):
        """Switch a vehicle between simulated airframes, or between the simulator and a real FC link.

        Only on the ground and disarmed; the vehicle's processes restart."""
        v = vehicle(vid)
        control(vid, console)
        if gcs.launcher is None or gcs.launcher.spec(vid) is None:
            raise HTTPException(409, detail=f"vehicle '{vid}' was not started by this gcs")
        if (v.status or {}).get("armed") or (v.status or {}).get("mode") not in ("disarmed", None):
            raise HTTPException(409, detail=f"vehicle '{vid}' is {v.status.get('mode')}: switch only when disarmed")
        old = gcs.launcher.spec(vid)
        airframe = req.airframe or old.airframe  # a registered name (SourceRequest) or the one it flies
        fc = old.fc
        if req.simulated is True:
            fc = None
        elif req.fc is not None:
            if not (req.fc.startswith("udp:") or req.fc.startswith("serial:")):
                raise HTTPException(422, detail="fc: expected udp:HOST:PORT or serial:DEVICE:BAUD")
            fc = req.fc
        spec = VehicleSpec(vid, airframe, req.controller or old.controller, fc, old.geofence, old.seed)
        gcs.launcher.replace(spec)
        gcs.fleet.forget(vid)
        gcs.trajectories.pop(vid, None)
        gcs.params.pop(vid, None)
        if gcs.scene is not None:
            gcs.scene.remove_vehicle(vid)
            gcs.scene.add_vehicle(vid, get_airframe(airframe))
        if gcs.fleet.wait_for(vid, 30.0) is None:
            raise HTTPException(504, detail=f"vehicle '{vid}' did not come back within 30 s; see its process log")
        return {"vehicle": vid, "airframe": airframe, "simulated": spec.simulated, "fc": fc,
                "controller": spec.controller}

    @app.post("/api/vehicles/{vid}/heartbeat", tags=["control"])
    def heartbeat(vid: str, console: Operator, on: Annotated[bool, Body(embed=True)]):
        """Stop or resume the gcs heartbeat to this vehicle (tests the vehicle's heartbeat failsafe)."""
        v = vehicle(vid)
        control(vid, console)
        v.heartbeat = on
        return {"vehicle": vid, "heartbeat": on}

    # ---- logs ---------------------------------------------------------------------------------------
    def log_files() -> dict[str, Path]:
        out = {}
        for d in gcs.log_dirs:
            if d.is_dir():
                for p in sorted(d.iterdir()):
                    if p.is_file() and p.suffix in (".log", ".mcap", ".xwlog"):
                        out[p.name] = p
        return out

    @app.get("/api/logs", tags=["logs"])
    def logs():
        """Every log. A flight log cut short by a crash (a SIGKILLed gcs) is repaired on this first listing into a
        valid indexed MCAP, the original kept as NAME.mcap.cut (a file still being recorded is left alone)."""
        if gcs.recorder is not None:
            repair_cut_logs(gcs.recorder.log_dir, busy=gcs.recorder.recording())
        return [{"name": n, "size": p.stat().st_size, "modified": p.stat().st_mtime}
                for n, p in log_files().items()]

    @app.get("/api/logs/{name}", tags=["logs"])
    def log_download(name: str):
        p = log_files().get(name)
        if p is None:
            raise HTTPException(404, detail=f"no log '{_excerpt(name, 64)}'")
        return FileResponse(p, filename=name, media_type="application/octet-stream")

    def flight_log(name: str):
        """A listed flight log parsed for replay (cached); ReplayInputError with the status HTTP would give.

        Only names the listing holds: a path ('..', '/') never matches one, so nothing outside the log
        folders is reachable."""
        p = log_files().get(name)
        if p is None or p.suffix != ".mcap":
            raise replay.ReplayInputError("log", f"no flight log '{_excerpt(name, 64)}' (an .mcap listed by "
                                                 "GET /api/logs)", 404)
        try:
            return gcs.log_cache.get(p)
        except LogError as err:
            raise replay.ReplayInputError("log", f"log '{name}': {err}") from None
        except OSError as err:
            raise replay.ReplayInputError("log", f"log '{name}': {err.strerror}", 404) from None

    @app.get("/api/logs/{name}/replay", tags=["logs"])
    def log_replay(name: str, rate: Annotated[float, Query(
            ge=replay.RATE_MIN, le=replay.RATE_MAX,
            description="states and telemetry per second at most [Hz]")] = replay.RATE_DEFAULT):
        """A recorded flight for replay: states and telemetry decimated to ``rate``, events, the trajectories'
        paths and the metadata; ``t`` [s] counts from the first state (``t0``, UNIX s)."""
        try:
            data = flight_log(name)
        except replay.ReplayInputError as err:
            raise HTTPException(err.status, detail=err.detail) from None
        return replay.replay_json(data, rate)

    @app.get("/api/replay", tags=["logs"])
    async def replay_sessions():
        """The consoles' replay sessions: log, clock (t, speed, playing) and the ghost's pose in the 3D scene."""
        now = time.monotonic()
        return [s.summary(now) for s in gcs.replays.all()]

    # ---- the 3D view's session ------------------------------------------------------------------------
    @app.post("/api/viser/session", tags=["server"], status_code=204, response_class=Response)
    async def viser_session(request: Request):
        """A session cookie for the 3D view (``xwing_viser``: HttpOnly, SameSite=Strict, Path=/viser, 12 h); a
        viewer or operator token in the header. The /viser proxy refuses any request without a live one."""
        if role(request) not in (OPERATOR, VIEWER):
            raise HTTPException(401, detail="the 3D view needs the viewer or operator token "
                                            "(Authorization: Bearer TOKEN)", headers={"WWW-Authenticate": "Bearer"})
        if gcs.scene is None:
            raise HTTPException(404, detail="3D view off (the gcs runs with --no-3d)")
        sessions = gcs.viser_sessions
        out = Response(status_code=204)
        out.set_cookie(VISER_COOKIE, sessions.issue(time.monotonic()), max_age=int(sessions.lifetime),
                       path="/viser", httponly=True, samesite="strict", secure=request.url.scheme == "https")
        return out

    # ---- live streams -------------------------------------------------------------------------------
    async def ws_allowed(ws: WebSocket) -> bool:
        """The handshake checks of every WebSocket: an allowed origin and a viewer or operator token (an offered
        subprotocol ``xwing-token.T`` or the Authorization header; a query token never reaches here)."""
        origin = ws.headers.get("origin")
        if origin is not None and origin not in gcs.allowed_origins:
            await ws.close(code=1008, reason="origin not allowed")
            return False
        if gcs.tokens.role(_ws_token(ws)) not in (OPERATOR, VIEWER):
            await ws.close(code=1008, reason="token required: subprotocol xwing-token.TOKEN or Authorization")
            return False
        return True

    @app.websocket("/api/vehicles/{vid}/stream")
    async def stream(ws: WebSocket, vid: str, rate: float = 50.0):
        """state, telemetry, status and events of one vehicle as JSON text frames; a viewer or operator token
        required (the subprotocols ``xwing`` + ``xwing-token.TOKEN``, or ``Authorization: Bearer TOKEN``).

        ``rate`` caps the state and telemetry frames per second (status and events always pass). A viewer gets
        the newest frame of each stream when it is free to take one (never a backlog; gcs/streams.py); while
        the event loop is late, viewers that are not an operator's console drop to 5 per second."""
        if not await ws_allowed(ws):
            return
        await ws.accept(subprotocol=_ws_subprotocol(ws))
        hub = app.state.streams
        if hub is None:  # made on the event loop, at the first viewer
            hub = app.state.streams = StreamHub(gcs.fleet)
        viewer = hub.viewer(vid, max(1.0, min(rate, 200.0)) if math.isfinite(rate) else 50.0,
                            privileged=gcs.tokens.role(_ws_token(ws)) == OPERATOR)
        receiver = asyncio.ensure_future(ws.receive_text())
        try:
            while True:
                viewer.wake.clear()
                frames, retry = viewer.frames(time.monotonic())
                for text in frames:  # the newest of each stream, every event: nothing queues up for a slow page
                    await ws.send_text(text)
                waiter = asyncio.ensure_future(viewer.wake.wait())
                timeout = None if retry is None else max(0.0, retry - time.monotonic())
                done, _ = await asyncio.wait({waiter, receiver}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
                if waiter not in done:
                    waiter.cancel()
                if receiver in done:
                    receiver.result()  # raises WebSocketDisconnect when the viewer left
                    receiver = asyncio.ensure_future(ws.receive_text())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            viewer.close()
            receiver.cancel()

    @app.websocket("/api/replay")
    async def replay_socket(ws: WebSocket, console: str = "console"):
        """One console's replay session while the socket is open; a viewer or operator token required (as for the
        stream: subprotocol ``xwing-token.TOKEN`` or the Authorization header).

        The console sends ReplayControl messages; the gcs runs the playback clock, moves the session's ghost
        (``replay.<n>``) through the 3D scene at 30 Hz and answers each message, and 15 times a second while
        playing, with ``{kind: "replay", t, duration, speed, playing, position, q_wxyz, mode, sent_ms, ...}``
        (``sent_ms``: the gcs's UNIX time of sending [ms], so the page measures how late it shows it). A refused
        message gets ``{kind: "error", status, field, detail}`` (status as HTTP would: 422 bad input, 404 no
        such log, 409 nothing loaded); the answer to a message carries ``ack: true``."""
        if not await ws_allowed(ws):
            return
        session = gcs.replays.open(_safe_label(console), gcs.scene)
        if session is None:
            await ws.close(code=1013, reason=f"{gcs.replays.max_sessions} replays run already; try later")
            return
        await ws.accept(subprotocol=_ws_subprotocol(ws))
        loop = asyncio.get_running_loop()

        def error(field_name: str, detail: str, status: int = 422) -> str:
            return json.dumps({"kind": "error", "status": status, "field": field_name, "detail": detail})

        async def handle(text: str) -> str:
            if len(text) > 4096:
                return error("body", "message longer than 4096 characters")
            try:
                req = ReplayControl.model_validate_json(text)
            except ValidationError as err:
                e = err.errors()[0]
                where = ".".join(str(x) for x in e["loc"]) or "body"
                return error(where, f"{where}: {e['msg']}")
            try:
                if req.log is not None:
                    session.load(await asyncio.to_thread(flight_log, req.log), time.monotonic())
                if req.speed is not None or req.t is not None or req.playing is not None:
                    session.apply(time.monotonic(), t=req.t, speed=req.speed, playing=req.playing)
            except replay.ReplayInputError as err:
                return error(err.field, err.detail, err.status)
            return json.dumps({**session.message(time.monotonic()), "ack": True, "sent_ms": _wall_ms()})

        receiver = asyncio.ensure_future(ws.receive_text())
        try:
            next_tick = loop.time()
            while True:
                playing = session.clock is not None and session.clock.playing
                timeout = max(0.0, next_tick - loop.time()) if playing else None
                done, _ = await asyncio.wait({receiver}, timeout=timeout)
                if receiver in done:
                    text = receiver.result()  # raises WebSocketDisconnect when the console left
                    receiver = asyncio.ensure_future(ws.receive_text())
                    await ws.send_text(await handle(text))
                    next_tick = loop.time() + replay.TICK
                    continue
                next_tick = max(next_tick + replay.TICK, loop.time())  # a stalled loop skips, never bunches
                now = time.monotonic()
                session.draw(now)
                session.ticks += 1
                if session.ticks % replay.PUSH_EVERY == 0 or not session.clock.playing:
                    await ws.send_text(json.dumps({**session.message(now), "sent_ms": _wall_ms()}))
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            receiver.cancel()
            gcs.replays.close(session)

    # ---- the console --------------------------------------------------------------------------------
    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js():
        # Served from the installed plotly package: no CDN at run time, no third-party code in the repo.
        import plotly

        return FileResponse(Path(plotly.__file__).parent / "package_data" / "plotly.min.js",
                            media_type="application/javascript", headers={"Cache-Control": "max-age=86400"})

    if (WEB_DIR / "index.html").exists():
        app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def index():
            return FileResponse(WEB_DIR / "index.html", media_type="text/html")
    else:
        @app.get("/", include_in_schema=False)
        def index_missing():
            return RedirectResponse("/docs")

    return app


def _same_box(a, b) -> bool:
    """Whether two geofence boxes (x0, y0, z0, x1, y1, z1) [m] are the same (to 1 um); None is no fence."""
    if a is None or b is None:
        return a is None and b is None
    return all(abs(float(x) - float(y)) <= 1e-6 for x, y in zip(a, b, strict=True))

