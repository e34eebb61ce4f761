"""Routes of the ``logs`` tag: the logs (listing, download, a flight's replay data) and the consoles' replay
sessions (listing, and the ``/api/replay`` WebSocket that runs one). Open to anyone; the WebSocket needs a
viewer or operator token."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Annotated

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse
from pydantic import ValidationError

from gcs import replay
from gcs.api.deps import GcsDep, WsGcsDep, ws_allowed
from gcs.api.errors import documented, refuse
from gcs.api.models import LogEntry, ReplayData, ReplaySummary
from gcs.recorder import repair_cut_logs
from gcs.server import Gcs, ReplayControl, excerpt, flight_log, log_files, safe_label, wall_ms, ws_subprotocol

router = APIRouter(tags=["logs"])
REPLAY_CODES = {404: "not_found", 409: "conflict", 422: "invalid"}


@router.get("/api/logs", response_model=list[LogEntry])
def logs(gcs: GcsDep) -> list[dict]:
    """Every log. A flight log cut short by a crash (a SIGKILLed gcs) is repaired on this first listing into a
    valid indexed MCAP, the original kept as NAME.mcap.cut (a file still being recorded is left alone)."""
    if gcs.recorder is not None:
        repair_cut_logs(gcs.recorder.log_dir, busy=gcs.recorder.recording())
    return [{"name": n, "size": p.stat().st_size, "modified": p.stat().st_mtime} for n, p in log_files(gcs).items()]


@router.get("/api/logs/{name}", response_class=FileResponse, responses={
    200: {"content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
          "description": "the log file as it is on disk"}, **documented(404)})
def log_download(gcs: GcsDep, name: str) -> FileResponse:
    """One log, by its name in the listing."""
    p = log_files(gcs).get(name)
    if p is None:
        refuse(404, "not_found", f"no log '{excerpt(name, 64)}'")
    return FileResponse(p, filename=name, media_type="application/octet-stream")


@router.get("/api/logs/{name}/replay", response_model=ReplayData, responses=documented(404, 422))
def log_replay(gcs: GcsDep, name: str, rate: Annotated[float, Query(
        ge=replay.RATE_MIN, le=replay.RATE_MAX,
        description="states and telemetry per second at most [Hz]")] = replay.RATE_DEFAULT) -> JSONResponse:
    """A recorded flight for replay: states and telemetry decimated to ``rate``, events, the trajectories'
    paths and the metadata; ``t`` [s] counts from the first state (``t0``, UNIX s). (Sent as replay_json makes
    it, not checked against ReplayData again: a long flight is tens of thousands of samples.)"""
    try:
        data = flight_log(gcs, name)
    except replay.ReplayInputError as err:
        refuse(err.status, REPLAY_CODES.get(err.status, "invalid"), err.detail)
    return JSONResponse(replay.replay_json(data, rate))


@router.get("/api/replay", response_model=list[ReplaySummary])
async def replay_sessions(gcs: GcsDep) -> list[dict]:
    """The consoles' replay sessions: log, clock (t, speed, playing) and the ghost's pose in the 3D scene."""
    now = time.monotonic()
    return [s.summary(now) for s in gcs.replays.all()]


def _replay_error(field_name: str, detail: str, status: int = 422) -> str:
    return json.dumps({"kind": "error", "status": status, "field": field_name, "detail": detail})


async def _replay_answer(gcs: Gcs, session: replay.ReplaySession, text: str) -> str:
    """The answer to one ReplayControl message of the console: the session's clock, or an error."""
    if len(text) > 4096:
        return _replay_error("body", "message longer than 4096 characters")
    try:
        req = ReplayControl.model_validate_json(text)
    except ValidationError as err:
        e = err.errors()[0]
        where = ".".join(str(x) for x in e["loc"]) or "body"
        return _replay_error(where, f"{where}: {e['msg']}")
    try:
        if req.log is not None:
            session.load(await asyncio.to_thread(flight_log, gcs, req.log), time.monotonic())
        if req.speed is not None or req.t is not None or req.playing is not None:
            session.apply(time.monotonic(), t=req.t, speed=req.speed, playing=req.playing)
    except replay.ReplayInputError as err:
        return _replay_error(err.field, err.detail, err.status)
    return json.dumps({**session.message(time.monotonic()), "ack": True, "sent_ms": wall_ms()})


async def _run_replay(ws: WebSocket, gcs: Gcs, session: replay.ReplaySession) -> None:
    """Answer the console's messages and, while playing, move the ghost at 30 Hz and push the clock."""
    loop = asyncio.get_running_loop()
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
                await ws.send_text(await _replay_answer(gcs, session, text))
                next_tick = loop.time() + replay.TICK
                continue
            next_tick = max(next_tick + replay.TICK, loop.time())  # a stalled loop skips, never bunches
            now = time.monotonic()
            session.draw(now)
            session.ticks += 1
            if session.ticks % replay.PUSH_EVERY == 0 or not session.clock.playing:
                await ws.send_text(json.dumps({**session.message(now), "sent_ms": wall_ms()}))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        receiver.cancel()


@router.websocket("/api/replay")
async def replay_socket(ws: WebSocket, gcs: WsGcsDep, console: str = "console") -> None:
    """One console's replay session while the socket is open; a viewer or operator token required (as for the
    stream: subprotocol ``xwing-token.TOKEN`` or the Authorization header).

    The console sends ReplayControl messages; the gcs runs the playback clock, moves the session's ghost
    (``replay.<n>``) through the 3D scene at 30 Hz and answers each message, and 15 times a second while
    playing, with ``{kind: "replay", t, duration, speed, playing, position, q_wxyz, mode, sent_ms, ...}``
    (``sent_ms``: the gcs's UNIX time of sending [ms], so the page measures how late it shows it). A refused
    message gets ``{kind: "error", status, field, detail}`` (status as HTTP would: 422 bad input, 404 no
    such log, 409 nothing loaded); the answer to a message carries ``ack: true``."""
    if not await ws_allowed(ws, gcs):
        return
    session = gcs.replays.open(safe_label(console), gcs.scene)
    if session is None:
        await ws.close(code=1013, reason=f"{gcs.replays.max_sessions} replays run already; try later")
        return
    await ws.accept(subprotocol=ws_subprotocol(ws))
    try:
        await _run_replay(ws, gcs, session)
    finally:
        gcs.replays.close(session)
