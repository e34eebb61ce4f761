"""The live stream of a vehicle (``/api/vehicles/{vid}/stream``, a WebSocket): state, telemetry, status and
events as JSON text frames, through gcs/streams.py's hub. A viewer or operator token required."""

from __future__ import annotations

import asyncio
import json
import math
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from gcs.api.deps import WsGcsDep, ws_allowed
from gcs.auth import OPERATOR
from gcs.server import Gcs, ws_subprotocol, ws_token
from gcs.streams import StreamHub

router = APIRouter(tags=["streams"])


def _hub(ws: WebSocket, gcs: Gcs) -> StreamHub:
    """The app's hub of live viewers, made on the event loop at the first viewer."""
    state = ws.app.state
    if state.streams is None:
        state.streams = StreamHub(gcs.fleet)
    return state.streams


PING_MAX_CHARS = 64
"""A longer frame from the page is no ping (and is not parsed)."""


def _pong(text: str) -> str | None:
    """The reply to a page's clock ping, None for anything else."""
    if len(text) > PING_MAX_CHARS:
        return None
    try:
        ping = json.loads(text).get("ping")
    except (ValueError, AttributeError):
        return None
    if isinstance(ping, bool) or not isinstance(ping, int | float) or not math.isfinite(ping):
        return None
    return json.dumps({"kind": "clock", "ping": ping, "wall": time.time()})


@router.websocket("/api/vehicles/{vid}/stream")
async def stream(ws: WebSocket, gcs: WsGcsDep, vid: str, rate: float = 50.0) -> None:
    """state, telemetry, status and events of one vehicle as JSON text frames; a viewer or operator token
    required (the subprotocols ``xwing`` + ``xwing-token.TOKEN``, or ``Authorization: Bearer TOKEN``).

    ``rate`` caps the state and telemetry frames per second (status and events always pass). A viewer gets
    the newest frame of each stream when it is free to take one (never a backlog; gcs/streams.py); while
    the event loop is late, viewers that are not an operator's console drop to 5 per second.

    Clock: a text frame ``{"ping": X}`` from the page (X a finite number, its own clock) is answered at once
    with ``{"kind": "clock", "ping": X, "wall": T}``, T the gcs's UNIX time [s]: the page takes its offset to
    the gcs's clock from the fastest of these round trips (NTP's way) and shows each state's measured age, not
    one that assumes synchronised clocks. Anything else the page sends is ignored."""
    if not await ws_allowed(ws, gcs):
        return
    await ws.accept(subprotocol=ws_subprotocol(ws))
    viewer = _hub(ws, gcs).viewer(vid, max(1.0, min(rate, 200.0)) if math.isfinite(rate) else 50.0,
                                  privileged=gcs.tokens.role(ws_token(ws)) == OPERATOR)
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
                pong = _pong(receiver.result())  # raises WebSocketDisconnect when the viewer left
                if pong is not None:
                    await ws.send_text(pong)
                receiver = asyncio.ensure_future(ws.receive_text())
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        viewer.close()
        receiver.cancel()
