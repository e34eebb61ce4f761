"""The ground server's shared state and the pieces of its API that are not routes.

The routes are in ``gcs/api/`` (one router per tag, their dependencies in ``gcs/api/deps.py``, the app and its
guards wired in ``gcs/api/app.py``: ``gcs.api.build_app(gcs)``). Here: :class:`Gcs`, everything the routes
share; the request bodies (pydantic, validated before a route runs); the console's limits; and the small
helpers (tokens from headers, excerpts of hostile input, the log listing). Anything that would reach a vehicle
is validated first, so a refused request sends nothing.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from fastapi import Request, WebSocket
from pydantic import BaseModel, ConfigDict, Field

from flight import schemas as S
from flight.airframe import get_airframe
from flight.supervisor import SupervisorParams
from gcs import guards, mission, replay
from gcs.analyze import LogError
from gcs.auth import OPERATOR, WS_PROTOCOL, WS_TOKEN_PREFIX, ControlLeases, Tokens
from gcs.fleet import Fleet
from gcs.launcher import Launcher
from gcs.plan_workers import PlanWorkers
from gcs.trim_curves import WING_BORNE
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
    view_port: int | None = None
    """The 3D view's own port (``xwing up --view-port``), or None: it is served under /viser on this port."""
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
    foxglove: Any = None
    """gcs.foxglove.LiveServer, or None (``--foxglove``)."""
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


class HeartbeatRequest(BaseModel):
    on: bool = Field(description="send the gcs heartbeat to the vehicle (false: stop it)")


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
    max_thrust_per_motor: float | None = Field(
        None, description="the airframe's thrust per motor at full command and the nominal voltage [N] (null: an "
                          "airframe this gcs does not know); the instruments' thrust bars are shares of it")
    wing_lift_share_borne: float = Field(
        WING_BORNE, description="share of the weight on the wings from which the console calls the vehicle "
                                "wing-borne [-]")
    geofence: tuple[float, float, float, float, float, float] | None = Field(
        None, description="the vehicle's geofence box x0, y0, z0, x1, y1, z1 [m] (null: none known); the 2D map "
                          "draws it")


def console_limits(vid: str, airframe: str | None, supervisor: dict, geofence=None) -> ConsoleLimits:
    """The limits of vehicle ``vid`` flying ``airframe`` with the supervisor parameters set through the gcs, and
    its geofence (x0, y0, z0, x1, y1, z1 [m] or None)."""
    sp = SupervisorParams(**supervisor)
    known = mission.known_airframe(airframe)
    af = get_airframe(airframe) if known else None
    cells = af.params.battery.cells if af else None

    def age(name: str, bad: float) -> Band:
        return Band(warn=min(AGE_WARN[name], bad), bad=bad)

    return ConsoleLimits(vehicle=vid, cells=cells, cell_empty=sp.battery_low_cell, cell_full=CELL_FULL,
                         fc_link_age=age("fc_link_age", sp.fc_heartbeat_timeout),
                         mocap_age=age("mocap_age", sp.estimate_timeout), gcs_age=age("gcs_age", sp.gcs_timeout),
                         indi_residual=Band(warn=INDI_RESIDUAL_WARN, bad=INDI_RESIDUAL_BAD),
                         max_thrust_per_motor=af.thrust_map.max_thrust(af.params.rotor.v_ref) if af else None,
                         geofence=tuple(geofence) if geofence is not None else None)


# ---- helpers the routes share (no route here: gcs/api/) ---------------------------------------------------
def header_token(authorization: str | None, x_token: str | None) -> str | None:
    """The token of ``Authorization: Bearer T`` or else of ``X-Xwing-Token: T``; never from the query string."""
    auth = authorization or ""
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return x_token or None


def request_token(request: Request) -> str | None:
    return header_token(request.headers.get("authorization"), request.headers.get("x-xwing-token"))


def ws_token(ws: WebSocket) -> str | None:
    """A WebSocket's token: an offered subprotocol ``xwing-token.T`` (browsers), else the Authorization or
    X-Xwing-Token header (scripts)."""
    for proto in ws.scope.get("subprotocols") or ():
        if proto.startswith(WS_TOKEN_PREFIX):
            return proto[len(WS_TOKEN_PREFIX):]
    return header_token(ws.headers.get("authorization"), ws.headers.get("x-xwing-token"))


def ws_subprotocol(ws: WebSocket) -> str | None:
    """The subprotocol to accept with: ``xwing`` when offered (never the token's)."""
    return WS_PROTOCOL if WS_PROTOCOL in (ws.scope.get("subprotocols") or ()) else None


def excerpt(text: str, n: int = EXCERPT) -> str:
    """At most ``n`` characters of ``text`` (the cut marked with an ellipsis)."""
    return text if len(text) <= n else text[:n - 1] + "\u2026"


def short_input(value: Any) -> Any:
    """A 422's ``input``: the value when its JSON is short, else the first :data:`EXCERPT` characters of it."""
    try:
        text = value if isinstance(value, str) else json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        text = repr(value)
    else:
        if len(text) <= EXCERPT:
            return value
    return excerpt(text)


def json_safe(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
        return True
    except (TypeError, ValueError):
        return False


def console_id(request: Request) -> str:
    """The console a request comes from (``X-Xwing-Console``, at most 64 characters; ``default``)."""
    return (request.headers.get("x-xwing-console") or "default")[:64]


def wall_ms() -> float:
    """UNIX time [ms], the stamp a page compares its own clock with (same host, or NTP-close)."""
    return round(time.time() * 1000.0, 1)


def safe_label(text: str) -> str:
    """A console id as shown in the shared 3D view: letters, digits and ``_.-`` only, at most 64."""
    return "".join(c for c in text if c.isascii() and (c.isalnum() or c in "_.-"))[:64] or "console"


def is_operator(gcs: Gcs, scope: dict) -> bool:
    token = header_token(guards.header(scope, b"authorization"), guards.header(scope, b"x-xwing-token"))
    return gcs.tokens.role(token) == OPERATOR


def body_limit(gcs: Gcs, scope: dict) -> int | None:
    """The trajectory upload's larger body limit, for the operator only (others get the default)."""
    if scope.get("method") == "POST" and _UPLOAD_PATH.fullmatch(scope["path"]) and is_operator(gcs, scope):
        return UPLOAD_BODY_MAX
    return None


def log_files(gcs: Gcs) -> dict[str, Path]:
    """Every log the gcs serves, by file name (the listing is the only way to a file: no paths)."""
    out = {}
    for d in gcs.log_dirs:
        if d.is_dir():
            for p in sorted(d.iterdir()):
                if p.is_file() and p.suffix in (".log", ".mcap", ".xwlog"):
                    out[p.name] = p
    return out


def flight_log(gcs: Gcs, name: str) -> replay.ReplayLog:
    """A listed flight log parsed for replay (cached); ReplayInputError with the status HTTP would give.

    Only names the listing holds: a path ('..', '/') never matches one, so nothing outside the log
    folders is reachable."""
    p = log_files(gcs).get(name)
    if p is None or p.suffix != ".mcap":
        raise replay.ReplayInputError("log", f"no flight log '{excerpt(name, 64)}' (an .mcap listed by "
                                             "GET /api/logs)", 404)
    try:
        return gcs.log_cache.get(p)
    except LogError as err:
        raise replay.ReplayInputError("log", f"log '{name}': {err}") from None
    except OSError as err:
        raise replay.ReplayInputError("log", f"log '{name}': {err.strerror}", 404) from None


def same_box(a, b) -> bool:
    """Whether two geofence boxes (x0, y0, z0, x1, y1, z1) [m] are the same (to 1 um); None is no fence."""
    if a is None or b is None:
        return a is None and b is None
    return all(abs(float(x) - float(y)) <= 1e-6 for x, y in zip(a, b, strict=True))

