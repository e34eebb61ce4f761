"""Serve a loopback viser server through the gcs under a path prefix (default ``/viser``).

A browser only ever talks to the gcs port. viser's client is one self-contained HTML file (scripts,
styles, fonts and the default environment map are inlined), fetched with ``GET {prefix}/``; it then
opens its WebSocket at its own page URL with the query dropped and the trailing slash removed, so a page
at ``/viser/`` connects to ``ws://<gcs>/viser``. Both that path and any ``{prefix}/...`` are proxied, and
the client's ``viser-v<version>`` subprotocol is passed through (viser refuses a mismatch with close code
1002, which reaches the browser unchanged).

CORS middleware does not cover WebSockets, so the handshake checks the Origin header here: with
``allowed_origins`` given, any other origin (or none) is refused before the upgrade (HTTP 403, close 1008).

With ``agent`` given, viser's page gets that script as its first (``<script src="{prefix}/xwing-agent.js">``
at the top of its head, before viser's own): the console's side of the frame (gcs/up.py VIEW3D_AGENT).

The scene is live: only a browser holding a session cookie (``xwing_viser``, issued by
``POST /api/viser/session`` to a viewer or operator token, :class:`ViserSessions`) gets the page or the
socket; without one HTTP answers 401 saying how to get one, and the WebSocket is closed with 1008 before
it is accepted.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import re
import secrets
import threading
import time
from collections import OrderedDict
from pathlib import Path
from urllib.parse import quote

import fastapi
import websockets
from fastapi import Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed, WebSocketException

UPSTREAM_HOST = "127.0.0.1"
HTTP_TIMEOUT = 10.0
"""Upper bound on one proxied HTTP request to viser [s]."""
MAX_BODY = 64 * 1024 * 1024
"""Largest proxied HTTP body or WebSocket message [bytes] (viser's client page is about 0.8 MB)."""
COOKIE = "xwing_viser"
"""The session cookie's name (HttpOnly, SameSite=Strict, Path=/viser)."""
SESSION_SECONDS = 12 * 3600
"""A session cookie's lifetime [s]."""
MAX_SESSIONS = 256
"""Live session cookies kept at most; issuing one more forgets the oldest."""
NO_SESSION_TEXT = ("401 Unauthorized: the 3D view needs a session cookie: POST /api/viser/session with the viewer "
                   "or operator token (Authorization: Bearer TOKEN); the console does this when it opens\n")
_PATH_SAFE = "/!$&'()*+,;=:@~-._"
AGENT_NAME = "xwing-agent.js"
"""The agent script's file name under the prefix."""
_HEAD = re.compile(rb"<head[^>]*>", re.IGNORECASE)
# Codes a close frame may carry (RFC 6455 7.4): 1005, 1006 and 1015 only describe what happened.
_UNSENDABLE = {1004, 1005, 1006, 1015}


class ViserSessions:
    """The session cookie values that open the 3D view, each with its expiry (monotonic time [s], an argument).

    At most ``max_sessions`` live at once: issuing one more forgets the oldest (its browser asks again)."""

    def __init__(self, lifetime: float = SESSION_SECONDS, max_sessions: int = MAX_SESSIONS):
        if not (lifetime > 0 and max_sessions >= 1):
            raise ValueError(f"lifetime {lifetime} s must be > 0 and max_sessions {max_sessions} >= 1")
        self.lifetime, self.max_sessions = float(lifetime), max_sessions
        self._expiry: OrderedDict[str, float] = OrderedDict()
        self._lock = threading.Lock()

    def issue(self, now: float) -> str:
        """A new random cookie value, valid until ``now + lifetime``."""
        value = secrets.token_urlsafe(32)
        with self._lock:
            self._expiry[value] = now + self.lifetime
            while len(self._expiry) > self.max_sessions:
                self._expiry.popitem(last=False)
        return value

    def valid(self, value: str | None, now: float) -> bool:
        """Whether ``value`` was issued here and has not expired at ``now`` (an expired one is forgotten)."""
        if not value:
            return False
        with self._lock:
            expiry = self._expiry.get(value)
            if expiry is not None and expiry <= now:
                del self._expiry[value]
                expiry = None
        return expiry is not None

    def __len__(self) -> int:
        with self._lock:
            return len(self._expiry)


def mount_viser(
    app: fastapi.FastAPI,
    target_port: int,
    prefix: str = "/viser",
    allowed_origins: set[str] | None = None,
    *,
    sessions: ViserSessions,
    agent: Path | None = None,
) -> None:
    """Proxy ``GET {prefix}/...`` and the viser WebSocket to viser on 127.0.0.1:``target_port``.

    ``{prefix}`` redirects to ``{prefix}/``. ``allowed_origins`` holds origins such as
    ``"http://127.0.0.1:8000"`` (compared case-insensitively); None accepts any origin. Every request needs
    a cookie ``xwing_viser`` that ``sessions`` issued (401, or close 1008 before accept, without one).
    ``agent``: a script put into viser's page ahead of its own (served as ``{prefix}/xwing-agent.js``).
    """
    if not prefix.startswith("/") or prefix.endswith("/"):
        raise ValueError(f"prefix {prefix!r}: must start with '/' and not end with '/'")
    if not 0 < target_port < 65536:
        raise ValueError(f"target_port {target_port}: not a TCP port")
    origins = None if allowed_origins is None else {_norm_origin(o) for o in allowed_origins}

    def no_session() -> Response:
        return Response(NO_SESSION_TEXT, status_code=401, media_type="text/plain")

    def has_session(conn: Request | WebSocket) -> bool:
        return sessions.valid(conn.cookies.get(COOKIE), time.monotonic())

    async def redirect(request: Request) -> Response:
        if not has_session(request):
            return no_session()
        query = request.url.query
        return RedirectResponse(f"{prefix}/" + (f"?{query}" if query else ""), status_code=307)

    tag = f'<script src="{prefix}/{AGENT_NAME}"></script>'.encode()
    pages: dict[bytes, tuple[bytes, bytes]] = {}  # viser's page -> (with the agent, gzipped): one entry per viser

    def with_agent(page: bytes) -> tuple[bytes, bytes]:
        if page not in pages:
            m = _HEAD.search(page)
            out = page[:m.end()] + tag + page[m.end():] if m else tag + page
            pages.clear()
            pages[page] = (out, gzip.compress(out, compresslevel=6))
        return pages[page]

    async def agent_script(request: Request) -> Response:
        if not has_session(request):
            return no_session()
        return Response(agent.read_bytes(), media_type="text/javascript", headers={"cache-control": "no-cache"})

    async def static(request: Request, path: str) -> Response:
        if not has_session(request):
            return no_session()
        target = "/" + quote(path, safe=_PATH_SAFE) + (f"?{request.url.query}" if request.url.query else "")
        gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
        page = agent is not None and path in ("", "index.html")  # viser's page: the agent goes in, unpacked
        try:
            status, headers, body = await asyncio.wait_for(
                _http_get(target_port, target, "gzip" if gzip_ok and not page else "identity"), HTTP_TIMEOUT
            )
        except (OSError, TimeoutError, ValueError, asyncio.IncompleteReadError) as err:
            return Response(f"viser unavailable: {type(err).__name__}\n", status_code=502, media_type="text/plain")
        out = {"vary": "Accept-Encoding", "cache-control": "no-cache"}
        for key in ("content-type", "content-encoding"):
            if key in headers and headers[key] != "identity":
                out[key] = headers[key]
        if page and status == 200 and headers.get("content-encoding", "identity") == "identity":
            plain, packed = with_agent(body)
            body = packed if gzip_ok else plain
            if gzip_ok:
                out["content-encoding"] = "gzip"
        return Response(body, status_code=status, headers=out)

    async def socket(websocket: WebSocket) -> None:
        if origins is not None and _norm_origin(websocket.headers.get("origin", "")) not in origins:
            await websocket.close(code=1008)  # before accept(): the server answers the upgrade with 403
            return
        if not has_session(websocket):
            await websocket.close(code=1008, reason="no 3D view session: POST /api/viser/session first")
            return
        path = websocket.path_params.get("path", "")
        url = f"ws://{UPSTREAM_HOST}:{target_port}/{quote(path, safe=_PATH_SAFE)}"
        await proxy_websocket(websocket, url, list(websocket.scope.get("subprotocols", [])), MAX_BODY)

    app.add_api_route(prefix, redirect, methods=["GET"], include_in_schema=False)
    if agent is not None:
        app.add_api_route(f"{prefix}/{AGENT_NAME}", agent_script, methods=["GET"], include_in_schema=False)
    app.add_api_route(prefix + "/{path:path}", static, methods=["GET"], include_in_schema=False)
    app.add_api_websocket_route(prefix, socket)
    app.add_api_websocket_route(prefix + "/{path:path}", socket)


async def proxy_websocket(client: WebSocket, url: str, subprotocols: list[str], max_size: int) -> None:
    """Open ``url`` upstream with the client's ``subprotocols``, accept the client with the one upstream chose
    and :func:`relay` until either side closes; close 1011 (before accept) if upstream cannot be reached."""
    try:
        upstream = await websockets.connect(
            url,
            subprotocols=subprotocols or None,
            proxy=None,  # never route loopback traffic through an HTTP(S)_PROXY from the environment
            compression=None,
            max_size=max_size,
            open_timeout=HTTP_TIMEOUT,
        )
    except (OSError, TimeoutError, WebSocketException):
        await client.close(code=1011)
        return
    try:
        await client.accept(subprotocol=upstream.subprotocol)
        await relay(client, upstream)
    finally:
        await upstream.close()


def _norm_origin(origin: str) -> str:
    return origin.strip().rstrip("/").lower()


def _sendable(code: int | None, fallback: int) -> int:
    if code is None or code in _UNSENDABLE or not (1000 <= code <= 4999) or 1016 <= code < 3000:
        return fallback
    return code


async def _http_get(port: int, target: str, accept_encoding: str) -> tuple[int, dict[str, str], bytes]:
    """One HTTP/1.1 GET to the loopback viser server: (status, lower-cased headers, body).

    viser's HTTP side answers with a Content-Length and no chunking; anything else is refused.
    """
    reader, writer = await asyncio.open_connection(UPSTREAM_HOST, port)
    try:
        writer.write(
            f"GET {target} HTTP/1.1\r\nHost: {UPSTREAM_HOST}:{port}\r\n"
            f"Accept-Encoding: {accept_encoding}\r\nConnection: close\r\n\r\n".encode("latin-1")
        )
        await writer.drain()
        head = (await reader.readuntil(b"\r\n\r\n")).decode("latin-1").split("\r\n")
        parts = head[0].split(" ", 2)
        if len(parts) < 2 or not parts[0].startswith("HTTP/1."):
            raise ValueError(f"not an HTTP response: {head[0]!r}")
        headers = {}
        for line in head[1:]:
            key, sep, value = line.partition(":")
            if sep:
                headers[key.strip().lower()] = value.strip()
        if "transfer-encoding" in headers:
            raise ValueError("chunked responses are not expected from viser")
        if "content-length" in headers:
            length = int(headers["content-length"])
            if length > MAX_BODY:
                raise ValueError(f"body of {length} bytes exceeds {MAX_BODY}")
            body = await reader.readexactly(length)
        else:
            body = await reader.read(MAX_BODY)
        return int(parts[1]), headers, body
    finally:
        writer.close()
        with contextlib.suppress(OSError):
            await writer.wait_closed()


async def relay(client: WebSocket, upstream: ClientConnection) -> None:
    """Copy messages both ways until one side closes, then close the other with the same code."""

    async def client_to_upstream() -> tuple[str, int | None, str]:
        try:
            while True:
                msg = await client.receive()
                if msg["type"] == "websocket.disconnect":
                    return "client", msg.get("code"), msg.get("reason") or ""
                if msg.get("bytes") is not None:
                    await upstream.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await upstream.send(msg["text"])
        except ConnectionClosed:
            return "upstream", upstream.close_code, upstream.close_reason or ""

    async def upstream_to_client() -> tuple[str, int | None, str]:
        try:
            async for data in upstream:
                if isinstance(data, bytes):
                    await client.send_bytes(data)
                else:
                    await client.send_text(data)
        except ConnectionClosed:
            pass
        except (WebSocketDisconnect, RuntimeError, OSError):
            return "client", 1001, ""
        return "upstream", upstream.close_code, upstream.close_reason or ""

    tasks = [asyncio.create_task(client_to_upstream()), asyncio.create_task(upstream_to_client())]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        first = next(iter(done))
        side, code, reason = ("error", 1011, "") if first.exception() else first.result()
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    reason = reason.encode()[:123].decode(errors="ignore")
    still_open = WebSocketState.CONNECTED == client.client_state == client.application_state
    if side != "client" and still_open:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
            await client.close(code=_sendable(code, 1011 if side == "error" else 1000), reason=reason)
    if side != "upstream":
        await upstream.close(code=_sendable(code, 1001), reason=reason)
