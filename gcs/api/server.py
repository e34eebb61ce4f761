"""Routes of the ``server`` tag: the gcs itself (health, who is asking, the wire's schemas, the 3D view's
session cookie)."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Request, Response

from flight import schemas as S
from gcs.api.deps import GcsDep, Role
from gcs.api.errors import documented, refuse
from gcs.api.models import Health, ViewSession, WhoAmI
from gcs.auth import OPERATOR, VIEWER
from gcs.server import console_id
from gcs.viser_proxy import COOKIE as VISER_COOKIE

router = APIRouter(tags=["server"])


@router.get("/api/health", response_model=Health)
async def health(gcs: GcsDep) -> dict:
    """Uptime and vehicles; answered on the event loop itself (no thread), so it shows the loop's health."""
    return {"ok": True, "uptime": round(time.time() - gcs.started, 1), "vehicles": gcs.fleet.ids(),
            "bus": gcs.fleet.bus_counts()}


@router.get("/api/whoami", response_model=WhoAmI)
def whoami(request: Request, role: Role) -> dict:
    """The role the given token has (operator, viewer or null) and this console's id."""
    return {"role": role, "console": console_id(request)}


@router.get("/api/schemas", response_model=dict[str, dict[str, Any]])
def message_schemas() -> dict:
    """JSON Schemas of every message on the wire (the WebSocket streams carry these), by message name."""
    return S.json_schemas()


@router.post("/api/viser/session", response_model=ViewSession, responses=documented(401, 404))
async def viser_session(request: Request, gcs: GcsDep, role: Role, response: Response) -> dict:
    """A session cookie for the 3D view (``xwing_viser``: HttpOnly, SameSite=Strict, Path=/viser, 12 h; a cookie
    names no port, so the view's own port gets it too) and where the view is; a viewer or operator token in the
    header. The /viser proxy refuses any request without a live one."""
    if role not in (OPERATOR, VIEWER):
        refuse(401, "unauthorized", "the 3D view needs the viewer or operator token (Authorization: Bearer TOKEN)",
               headers={"WWW-Authenticate": "Bearer"})
    if gcs.scene is None:
        refuse(404, "not_found", "3D view off (the gcs runs with --no-3d)")
    sessions = gcs.viser_sessions
    response.set_cookie(VISER_COOKIE, sessions.issue(time.monotonic()), max_age=int(sessions.lifetime),
                        path="/viser", httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return {"port": gcs.view_port, "path": "/viser/"}
