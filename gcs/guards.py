"""HTTP guards in front of the gcs's routes, as pure ASGI middleware (they see every request, the /viser proxy
and the WebSockets included, before any route reads a byte of the body):

- :class:`HostAllowList`: a request whose ``Host`` header names another host is refused (421; a WebSocket is
  closed before it is accepted). A page on ``evil.example`` that re-points its own name at 127.0.0.1 (DNS
  rebinding) reaches the gcs's port, but its requests still say ``Host: evil.example``.
- :class:`QueryTokenRefusal`: a token in the query string of an ``/api/`` request is refused (401; close 1008)
  with the header to use instead: query strings end up in logs, histories and Referer headers.
- :class:`PlanRateLimit`: ``POST /api/plan`` without the operator token, per client address, through a
  :class:`TokenBucket` (429 with Retry-After).
- :class:`BodyLimit`: a body larger than its route's limit is refused (413) before the route sees it.
- :class:`ViewPort`: the 3D view's own port serves the 3D view and nothing else (404), each answer marked
  ``Origin-Agent-Cluster: ?1`` (the browser may then draw it in a process of its own).

Each refusal is one line that says what was refused, the limit and what to do instead, in the API's one error
body (``{"detail": {"code", "message"}}``; the 421 is plain text: it answers any path, the console's too).
"""

from __future__ import annotations

import json
import math
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Iterable
from urllib.parse import parse_qs, urlsplit

Scope = dict
Receive = Callable[[], Awaitable[dict]]
Send = Callable[[dict], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
"""Host names every gcs answers to (with any port)."""
WILDCARD_BINDS = ("", "0.0.0.0", "::")


# ---- pieces ----------------------------------------------------------------------------------------
def header(scope: Scope, name: bytes) -> str | None:
    """The first value of a request header (``name`` lower case), or None."""
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


def host_name(host: str) -> str | None:
    """The name in a Host header, lower case and without its port: ``LocalHost:8000`` -> ``localhost``,
    ``[::1]:8000`` -> ``[::1]``; None when it is not a host (an empty name, a port that is not a number)."""
    h = host.strip().lower()
    if h.startswith("["):
        end = h.find("]")
        name, rest = (h[:end + 1], h[end + 1:]) if end > 0 else ("", "")
    else:
        name, colon, port = h.partition(":")
        rest = colon + port
    if not name or (rest and not (rest.startswith(":") and rest[1:].isdigit())):
        return None
    return name


def with_port(origin: str, port: int) -> str:
    """``origin`` with another port: ``http://gcs.local:8000`` -> ``http://gcs.local:8001`` (also one that had
    none)."""
    parts = urlsplit(origin.strip().rstrip("/"))
    host = parts.hostname or ""
    if ":" in host:
        host = f"[{host}]"
    return f"{parts.scheme}://{host}:{port}"


def allowed_hosts(bind_host: str, origins: Iterable[str] = (), extra: Iterable[str] = ()) -> set[str]:
    """The Host names a gcs bound to ``bind_host`` answers to: the loopback names, the bind address itself
    unless it is a wildcard (0.0.0.0, ::), the host of each allowed browser origin and ``extra`` names."""
    names = set(LOOPBACK_HOSTS)
    if bind_host not in WILDCARD_BINDS:
        names.add(f"[{bind_host}]" if ":" in bind_host and not bind_host.startswith("[") else bind_host.lower())
    for origin in origins:
        host = urlsplit(origin).hostname
        if host:
            names.add(f"[{host}]" if ":" in host else host)
    names |= {name.lower() for name in extra}
    return names


class TokenBucket:
    """Per-key token buckets: ``rate`` tokens per second up to ``burst``; pure (time is an argument)."""

    def __init__(self, rate: float, burst: float, max_keys: int = 10_000):
        if not (rate > 0 and burst >= 1 and max_keys >= 1):
            raise ValueError(f"rate {rate} must be > 0, burst {burst} >= 1, max_keys {max_keys} >= 1")
        self.rate, self.burst, self.max_keys = float(rate), float(burst), max_keys
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()
        """key -> (tokens, time of that count [s]); least recently used first."""

    def take(self, key: str, now: float) -> float:
        """Take one token for ``key`` at ``now`` [s]: 0.0 when granted, else the wait until one is there [s]."""
        tokens, then = self._buckets.pop(key, (self.burst, now))
        tokens = min(self.burst, tokens + max(0.0, now - then) * self.rate)
        wait = 0.0
        if tokens >= 1.0:
            tokens -= 1.0
        else:
            wait = (1.0 - tokens) / self.rate
        self._buckets[key] = (tokens, now)
        while len(self._buckets) > self.max_keys:  # a flood of addresses forgets the oldest, never grows
            self._buckets.popitem(last=False)
        return wait


async def refuse_http(send: Send, status: int, text: str, headers: Iterable[tuple[str, str]] = (),
                      as_json: bool = True, code: str = "invalid") -> None:
    """Answer with ``status`` and one line: the API's error body ``{"detail": {"code": code, "message": text}}``
    (gcs/api/errors.py ErrorBody) or plain text."""
    body = (json.dumps({"detail": {"code": code, "message": text}}) if as_json else text + "\n").encode()
    head = [(b"content-type", b"application/json" if as_json else b"text/plain; charset=utf-8"),
            (b"content-length", str(len(body)).encode()), (b"connection", b"close")]
    head += [(k.encode("latin-1"), v.encode("latin-1")) for k, v in headers]
    await send({"type": "http.response.start", "status": status, "headers": head})
    await send({"type": "http.response.body", "body": body})


async def refuse_websocket(receive: Receive, send: Send, reason: str, code: int = 1008) -> None:
    """Close a WebSocket before accepting it (the server answers the upgrade with 403)."""
    msg = await receive()
    if msg["type"] == "websocket.connect":
        await send({"type": "websocket.close", "code": code, "reason": reason.encode()[:123].decode(errors="ignore")})


# ---- middleware ------------------------------------------------------------------------------------
class HostAllowList:
    """Refuse any HTTP request or WebSocket whose Host header names none of ``hosts`` (HTTP 421 Misdirected
    Request, plain text; a WebSocket is closed with 1008 before it is accepted)."""

    def __init__(self, app: ASGIApp, hosts: Iterable[str]):
        self.app = app
        self.hosts = {h.lower() for h in hosts}
        if not self.hosts:
            raise ValueError("hosts: give at least one allowed Host name")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        raw = header(scope, b"host")
        name = host_name(raw) if raw is not None else None
        if name in self.hosts:
            return await self.app(scope, receive, send)
        shown = "no Host header" if raw is None else f"Host '{raw[:64]}'"
        reason = (f"{shown} is not a name this gcs serves (allowed: {', '.join(sorted(self.hosts))}; "
                  "add one with xwing up --allowed-host NAME)")
        if scope["type"] == "websocket":
            return await refuse_websocket(receive, send, "host not allowed")
        await refuse_http(send, 421, f"421 Misdirected Request: {reason}", as_json=False)


class QueryTokenRefusal:
    """Refuse ``/api/`` requests that carry ``token`` in the query string: HTTP 401, WebSocket close 1008."""

    HTTP_TEXT = ("a token in the query string is not accepted on the API: send it in a header "
                 "(Authorization: Bearer TOKEN, or X-Xwing-Token: TOKEN)")
    WS_TEXT = "token in the query: offer the subprotocol xwing-token.TOKEN or send Authorization: Bearer"

    def __init__(self, app: ASGIApp, prefix: str = "/api/"):
        self.app, self.prefix = app, prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket") and scope["path"].startswith(self.prefix):
            query = parse_qs(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True)
            if "token" in query:
                if scope["type"] == "websocket":
                    return await refuse_websocket(receive, send, self.WS_TEXT)
                return await refuse_http(send, 401, self.HTTP_TEXT, [("www-authenticate", "Bearer")],
                                         code="unauthorized")
        await self.app(scope, receive, send)


class PlanRateLimit:
    """``POST {path}`` without the operator token: at most ``rate`` per second per client address (bursts of
    ``burst``), through a :class:`TokenBucket`; more gets 429 with Retry-After [s]. ``exempt(scope)`` says
    whether a request is the operator's."""

    def __init__(self, app: ASGIApp, exempt: Callable[[Scope], bool], path: str = "/api/plan", rate: float = 5.0,
                 burst: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.app, self.exempt, self.path, self.clock = app, exempt, path, clock
        self.buckets = TokenBucket(rate, burst)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] == "http" and scope["method"] == "POST" and scope["path"] == self.path
                and not self.exempt(scope)):
            client = (scope.get("client") or ("unknown", 0))[0]
            wait = self.buckets.take(client, self.clock())
            if wait > 0.0:
                retry = max(1, math.ceil(wait))
                text = (f"planning without the operator token: at most {self.buckets.rate:g} requests per second "
                        f"per client address; retry after {retry} s")
                return await refuse_http(send, 429, text, [("retry-after", str(retry))], code="rate_limited")
        await self.app(scope, receive, send)


class BodyLimit:
    """Refuse request bodies larger than ``limit`` bytes (413), or than ``routes[path]`` for a route that needs
    a larger one. The body is read here (up to the limit) and handed on whole, so a route never sees part of
    one; a declared Content-Length over the limit is refused before any of it is read."""

    def __init__(self, app: ASGIApp, limit: int, routes: Callable[[Scope], int | None] | None = None):
        if limit < 1:
            raise ValueError(f"limit {limit}: must be at least 1 byte")
        self.app, self.limit, self.routes = app, limit, routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = (self.routes(scope) if self.routes else None) or self.limit
        declared = header(scope, b"content-length")
        if declared is not None and declared.strip().isdigit() and int(declared) > limit:
            return await refuse_http(send, 413, self._text(int(declared), limit), code="too_large")
        chunks, size = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > limit:
                return await refuse_http(send, 413, self._text(size, limit, more=msg.get("more_body", False)),
                                         code="too_large")
            chunks.append(chunk)
            if not msg.get("more_body"):
                break
        body, handed = b"".join(chunks), False

        async def replay() -> dict:
            nonlocal handed
            if not handed:
                handed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    @staticmethod
    def _text(size: int, limit: int, more: bool = False) -> str:
        got = f"more than {size}" if more else f"{size}"
        return f"request body of {got} bytes exceeds this route's limit of {limit} bytes ({limit / 2**20:.1f} MiB)"


class ViewPort:
    """The app as the 3D view's own port (``port``, named in the refusal) serves it: only paths under ``prefix``
    (404 otherwise: the API and the console live on the console's port), each answer marked
    ``Origin-Agent-Cluster: ?1``. That port is a separate origin of the same site, which Chromium then gives a
    renderer process of its own (measured: a frame busy 80 ms of every 100 ms held its parent page's timers up by
    50 ms p95 same-origin, 3 ms so): software WebGL's frames no longer hold up the console's thread. Only the view
    port's server is given this wrapper (gcs/up.py serve)."""

    def __init__(self, app: ASGIApp, port: int, prefix: str):
        self.app, self.port, self.prefix = app, port, prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        if path != self.prefix and not path.startswith(self.prefix + "/"):
            text = (f"404 Not Found: port {self.port} serves the 3D view only ({self.prefix}/); the console and the "
                    "API are on the console's port")
            if scope["type"] == "websocket":
                await refuse_websocket(receive, send, text[:120])
            else:
                await refuse_http(send, 404, text, code="not_found")
            return

        async def marked(message: dict) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"origin-agent-cluster", b"?1")]}
            await send(message)

        await self.app(scope, receive, marked)
