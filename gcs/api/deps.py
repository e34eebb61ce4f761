"""The routes' dependencies (``Annotated[..., Depends(...)]``): the gcs's state, who is asking, the vehicle, and
an operator's control of it.

- :data:`GcsDep`: the :class:`~gcs.server.Gcs` of the app (``app.state.gcs``; :data:`WsGcsDep` for a WebSocket).
- :data:`Role`: the role of the request's token (operator, viewer or None); :data:`Operator`: the console id of
  an operator request, 401 without a token and 403 for a viewer. Both declare the two header schemes
  (``Authorization: Bearer``, ``X-Xwing-Token``) so the OpenAPI shows them; the token is read as gcs/auth.py
  says (headers only: gcs/guards.py refuses one in the query string before any route).
- :data:`VehicleDep`: the vehicle of the path's ``vid`` (404), for routes without a body.
- :data:`Commander`: an operator's control of the vehicles (404, the lease's 409, commands and their 409/504).
  Routes with a body use it inside the route, so a bad body is a 422 before any 404 or 409: FastAPI runs
  dependencies before it validates the body.

Each is an ``async def``: a few dict reads and a lock taken for microseconds, so it runs on the event loop
(FastAPI hands a plain ``def`` dependency to the thread pool, about a millisecond a hop on this machine, and
``GET /api/health`` is answered on the loop itself).
- :func:`ws_allowed`: the handshake checks of every WebSocket (origin, token).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request, Security, WebSocket
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from gcs.api.errors import refuse
from gcs.auth import OPERATOR, VIEWER
from gcs.fleet import CommandTimeout, VehicleView
from gcs.server import Gcs, console_id, excerpt, request_token, ws_token

bearer = HTTPBearer(auto_error=False, scheme_name="bearer",
                    description="the operator token (every state-changing route) or the viewer token")
x_token = APIKeyHeader(name="X-Xwing-Token", auto_error=False, scheme_name="xwingToken",
                       description="the same token in a header of its own, for clients that cannot send "
                                   "Authorization")


async def get_gcs(request: Request) -> Gcs:
    return request.app.state.gcs


async def get_ws_gcs(websocket: WebSocket) -> Gcs:
    return websocket.app.state.gcs


GcsDep = Annotated[Gcs, Depends(get_gcs)]
WsGcsDep = Annotated[Gcs, Depends(get_ws_gcs)]
_Bearer = Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]
_XToken = Annotated[str | None, Security(x_token)]


async def get_role(request: Request, gcs: GcsDep, _bearer: _Bearer, _x_token: _XToken) -> str | None:
    """The role of the request's token: ``operator``, ``viewer`` or None (no token, or not one of this gcs)."""
    return gcs.tokens.role(request_token(request))


Role = Annotated[str | None, Depends(get_role)]


async def require_operator(request: Request, role: Role) -> str:
    """The console id of an operator request; 401 without a token, 403 for a viewer."""
    if role is None:
        refuse(401, "unauthorized", "this route changes state: send the operator token "
                                    "(Authorization: Bearer TOKEN)", headers={"WWW-Authenticate": "Bearer"})
    if role != OPERATOR:
        refuse(403, "forbidden", "a viewer token is read-only; this route needs the operator token")
    return console_id(request)


Operator = Annotated[str, Depends(require_operator)]


def vehicle_or_404(gcs: Gcs, vid: str) -> VehicleView:
    v = gcs.fleet.get(vid)
    if v is None:
        refuse(404, "not_found", f"no vehicle '{excerpt(vid, 64)}' (known: {', '.join(gcs.fleet.ids()) or 'none'})")
    return v


async def get_vehicle(vid: str, gcs: GcsDep) -> VehicleView:
    """The vehicle of the path's ``vid``; 404 naming the known ones."""
    return vehicle_or_404(gcs, vid)


VehicleDep = Annotated[VehicleView, Depends(get_vehicle)]


def reply_or_refuse(reply: dict) -> dict:
    """A vehicle's reply when accepted; else 409 ``refused`` with its reason, mode and failing checks."""
    if not reply.get("accepted", False):
        reason = str(reply.get("reason", "refused"))
        refuse(409, "refused", reason, reason=reason, mode=reply.get("mode"), failing=reply.get("failing", []))
    return reply


@dataclass
class Control:
    """An operator console's hold on the vehicles, for one request."""

    gcs: Gcs
    console: str

    def vehicle(self, vid: str) -> VehicleView:
        return vehicle_or_404(self.gcs, vid)

    def take(self, vid: str, takeover: bool = False) -> None:
        """Take control of ``vid`` for this console (kept if it holds it); 409 while another console does."""
        h = self.gcs.leases.acquire(vid, self.console, takeover)
        if h is not None:
            since = time.strftime("%H:%M:%S", time.localtime(h.since))
            text = (f"vehicle '{vid}' is controlled by console '{h.console}' since {since}; take over explicitly "
                    f"(POST /api/vehicles/{vid}/control with takeover: true)")
            refuse(409, "controlled_by_other", text, reason=text, holder=h.console)

    def command(self, vid: str, verb: str, args: dict | None = None) -> dict:
        """Send ``verb`` (the vehicle and control checked first): the vehicle's reply, accepted or not; 504 when
        it does not answer. Every command is recorded with its reply."""
        self.vehicle(vid)
        self.take(vid)
        reply = None
        try:
            reply = self.gcs.fleet.command(vid, verb, args, operator=self.console)
            return reply
        except CommandTimeout as err:
            refuse(504, "timeout", str(err))
        finally:
            if self.gcs.recorder is not None:
                shown = {k: ("<trajectory>" if k == "trajectory" else a) for k, a in (args or {}).items()}
                self.gcs.recorder.on_command(vid, {"verb": verb, "operator": self.console, "args": shown}, reply)


async def get_control(gcs: GcsDep, console: Operator) -> Control:
    return Control(gcs, console)


Commander = Annotated[Control, Depends(get_control)]


async def ws_allowed(ws: WebSocket, gcs: Gcs) -> bool:
    """The handshake checks of every WebSocket: an allowed origin and a viewer or operator token (an offered
    subprotocol ``xwing-token.T`` or the Authorization header; a query token never reaches here). A refused
    socket is closed (1008) before it is accepted."""
    origin = ws.headers.get("origin")
    if origin is not None and origin not in gcs.allowed_origins:
        await ws.close(code=1008, reason="origin not allowed")
        return False
    if gcs.tokens.role(ws_token(ws)) not in (OPERATOR, VIEWER):
        await ws.close(code=1008, reason="token required: subprotocol xwing-token.TOKEN or Authorization")
        return False
    return True
