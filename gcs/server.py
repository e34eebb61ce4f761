"""The ground server: REST + WebSocket under /api, the console under /, the 3D scene under /viser.

Routes are thin: they check who is asking (gcs/auth.py), validate the body (pydantic), and hand over to the
fleet (Zenoh), the launcher (local processes), the planning service (gcs/mission.py) or the scene. Anything
that would reach a vehicle is validated first, so a refused request sends nothing.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Body, Depends, FastAPI, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flight import schemas as S
from flight.airframe import AIRFRAME_DIR, get_airframe
from flight.control.params import ControllerParams, ControllerParamsError, controller_params
from flight.supervisor import SupervisorParams
from flight.traj.trajectory import Trajectory, TrajectoryFormatError
from gcs import mission, replay
from gcs.analyze import LogError
from gcs.auth import OPERATOR, VIEWER, ControlLeases, Tokens
from gcs.fleet import CommandTimeout, Fleet
from gcs.launcher import Launcher, VehicleSpec


def _web_dir() -> Path:
    """The console's files: beside the packages in a checkout (or an editable install), else where a wheel
    installs them (``share/xwing/web`` under the environment's prefix, pyproject's data-files)."""
    here = Path(__file__).resolve().parent.parent / "web"
    if (here / "index.html").exists():
        return here
    return Path(sys.prefix) / "share" / "xwing" / "web"


WEB_DIR = _web_dir()
VERBS = ("arm", "disarm", "takeoff", "land", "hold", "kill", "reset", "start")
STREAM_KINDS = ("state", "telemetry", "status", "events")


@dataclass
class Gcs:
    """Everything the routes share."""

    fleet: Fleet
    tokens: Tokens
    launcher: Launcher | None = None
    scene: Any = None
    """gcs.scene.Scene, or None when the 3D view is off."""
    allowed_origins: set[str] = field(default_factory=set)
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
    airframe: str | None = Field(None, description="simulated airframe to switch to")
    controller: Literal["indi", "ndi", "indi-noaero", "ndi-aero"] | None = None
    fc: str | None = Field(None, description="real FC link for flight: udp:HOST:PORT or serial:DEVICE:BAUD; "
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
    """A plan request, or ``trajectory``: an already planned trajectory JSON (``xwing plan -o``)."""

    trajectory: dict | None = None


# ---- helpers ---------------------------------------------------------------------------------------
def _token(request: Request) -> str | None:
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return request.headers.get("x-xwing-token") or request.query_params.get("token")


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


def create_app(gcs: Gcs) -> FastAPI:
    app = FastAPI(title="xwing ground server", version="0.1.0",
                  description="Vehicles, commands, trajectory planning and validation, sim controls, logs. "
                              "Every state-changing route needs the operator token (Authorization: Bearer ...); "
                              "reads are open; the live streams need a viewer or operator token.")
    app.state.gcs = gcs
    app.add_middleware(CORSMiddleware, allow_origins=sorted(gcs.allowed_origins), allow_credentials=False,
                       allow_methods=["GET", "POST", "DELETE"], allow_headers=["Authorization", "Content-Type",
                                                                               "X-Xwing-Console", "X-Xwing-Token"])

    def role(request: Request) -> str | None:
        return gcs.tokens.role(_token(request))

    def vehicle(vid: str):
        v = gcs.fleet.get(vid)
        if v is None:
            raise HTTPException(404, detail=f"no vehicle '{vid}' (known: {', '.join(gcs.fleet.ids()) or 'none'})")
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
    def health():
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

    @app.get("/api/airframes", tags=["planning"])
    def airframes():
        out = []
        for p in sorted(AIRFRAME_DIR.glob("*.toml")):
            af = get_airframe(p.stem)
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
    def plan(req: mission.PlanRequest):
        """Plan a trajectory and check it against the airframe: the feasibility report and preview samples."""
        try:
            traj, report, _ = mission.build(req)
        except mission.MissionError as err:
            raise HTTPException(422, detail=str(err)) from None
        return mission.plan_response(traj, report, req.preview_samples)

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

        Infeasible: 422 with every violation, nothing sent."""
        v = vehicle(vid)
        airframe = req.airframe or (v.status or {}).get("airframe") or "xwing-naca0015"
        spec = gcs.launcher.spec(vid) if gcs.launcher else None
        fence = spec.geofence if spec else None
        try:
            if req.trajectory is not None:
                if req.builtin or req.waypoints or req.text:
                    raise mission.MissionError("give a trajectory or a plan request, not both")
                traj = Trajectory.from_dict(req.trajectory, "trajectory")
                if req.start_at is not None:
                    traj = mission.translated(traj, req.start_at)
                report = mission.check(traj, req, airframe, fence)
            else:
                data = req.model_dump(exclude={"trajectory"})
                traj, report, _ = mission.build(mission.PlanRequest(**data), airframe, fence)
        except (mission.MissionError, TrajectoryFormatError) as err:
            raise HTTPException(422, detail=str(err)) from None
        resp = mission.plan_response(traj, report, req.preview_samples)
        if not report.feasible:
            raise HTTPException(422, detail={"reason": f"infeasible for {airframe}: nothing was sent",
                                             "violations": resp["report"]["violations"], "report": resp["report"]})
        reply = _reply_or_raise(command(vid, "load", console, {"trajectory": traj.to_dict()}))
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
        airframe = req.airframe or old.airframe
        try:
            get_airframe(airframe)
        except Exception as err:  # noqa: BLE001 - the loader's own message names the problem
            raise HTTPException(422, detail=f"airframe: {err}") from None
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
        return [{"name": n, "size": p.stat().st_size, "modified": p.stat().st_mtime}
                for n, p in log_files().items()]

    @app.get("/api/logs/{name}", tags=["logs"])
    def log_download(name: str):
        p = log_files().get(name)
        if p is None:
            raise HTTPException(404, detail=f"no log '{name}'")
        return FileResponse(p, filename=name, media_type="application/octet-stream")

    def flight_log(name: str):
        """A listed flight log parsed for replay (cached); ReplayInputError with the status HTTP would give.

        Only names the listing holds: a path ('..', '/') never matches one, so nothing outside the log
        folders is reachable."""
        p = log_files().get(name)
        if p is None or p.suffix != ".mcap":
            raise replay.ReplayInputError("log", f"no flight log '{name}' (an .mcap listed by GET /api/logs)", 404)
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

    # ---- live streams -------------------------------------------------------------------------------
    async def ws_allowed(ws: WebSocket) -> bool:
        """The handshake checks of every WebSocket: an allowed origin and a viewer or operator token."""
        origin = ws.headers.get("origin")
        if origin is not None and origin not in gcs.allowed_origins:
            await ws.close(code=1008, reason="origin not allowed")
            return False
        if gcs.tokens.role(ws.query_params.get("token")) not in (OPERATOR, VIEWER):
            await ws.close(code=1008, reason="token required")
            return False
        return True

    @app.websocket("/api/vehicles/{vid}/stream")
    async def stream(ws: WebSocket, vid: str, rate: float = 50.0):
        """state, telemetry, status and events of one vehicle as JSON text frames; ``?token=`` required.

        ``rate`` caps the state and telemetry frames per second (status and events always pass)."""
        if not await ws_allowed(ws):
            return
        await ws.accept()
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue = asyncio.Queue(maxsize=256)
        period = 1.0 / max(1.0, min(rate, 200.0))
        last = {"state": 0.0, "telemetry": 0.0}

        def put(item):
            if queue.full():  # a slow viewer loses old frames, never the gcs its memory
                try:
                    queue.get_nowait()
                except asyncio.QueueEmpty:
                    pass
            queue.put_nowait(item)

        def listener(v: str, kind: str, payload: bytes):
            if v != vid:
                return
            if kind in last:
                now = time.monotonic()
                if now - last[kind] < 0.8 * period:  # 0.8: a jittery 100 Hz source still gives the full rate
                    return
                last[kind] = now
            loop.call_soon_threadsafe(put, payload)

        v = gcs.fleet.get(vid)
        if v is not None and v.status is not None:
            await ws.send_text(json.dumps(v.status))
        gcs.fleet.add_listener(listener)
        try:
            receiver = asyncio.ensure_future(ws.receive_text())
            while True:
                getter = asyncio.ensure_future(queue.get())
                done, _ = await asyncio.wait({getter, receiver}, return_when=asyncio.FIRST_COMPLETED)
                if receiver in done:
                    getter.cancel()
                    receiver.result()  # raises WebSocketDisconnect when the viewer left
                    receiver = asyncio.ensure_future(ws.receive_text())
                    continue
                await ws.send_text(getter.result().decode())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            gcs.fleet.remove_listener(listener)
            receiver.cancel()

    @app.websocket("/api/replay")
    async def replay_socket(ws: WebSocket, console: str = "console"):
        """One console's replay session while the socket is open; ``?token=`` (viewer enough) required.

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
        await ws.accept()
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

