"""The ground server's FastAPI app: the routers of gcs/api/, the one error shape, the guards in front of them
and the console's files. ``build_app(gcs)`` is the entry (gcs/up.py, the tests)."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from gcs import guards
from gcs.api import control, logs, parameters, planning, server, simulation, streams, vehicles
from gcs.api.errors import DESCRIPTIONS, http_error, server_error, validation_error
from gcs.server import BODY_MAX, PLAN_RATE, WEB_DIR, Gcs, body_limit, is_operator

ROUTERS = (server.router, vehicles.router, control.router, parameters.router, planning.router,
           simulation.router, logs.router, streams.router)
DESCRIPTION = ("Vehicles, commands, trajectory planning and validation, sim controls, logs. Every state-changing "
               "route needs the operator token in a header (Authorization: Bearer ..., or X-Xwing-Token); reads are "
               "open; the live streams need a viewer or operator token (WebSocket: the subprotocol "
               "xwing-token.TOKEN or the header). Every 4xx and 5xx answers "
               '{"detail": {"code": ..., "message": ..., ...}} (ErrorBody; docs/gcs.md lists the codes).')


def _guard(app: FastAPI, gcs: Gcs) -> None:
    """The guards of gcs/guards.py and CORS. Added innermost first: a request meets the Host check, CORS, the
    query-token refusal, the rate limit and the body limit, in this order, before any route."""
    app.add_middleware(guards.BodyLimit, limit=BODY_MAX, routes=lambda scope: body_limit(gcs, scope))
    app.add_middleware(guards.PlanRateLimit, exempt=lambda scope: is_operator(gcs, scope), rate=PLAN_RATE,
                       burst=PLAN_RATE)
    app.add_middleware(guards.QueryTokenRefusal)
    app.add_middleware(CORSMiddleware, allow_origins=sorted(gcs.allowed_origins), allow_credentials=False,
                       allow_methods=["GET", "POST", "DELETE"], allow_headers=["Authorization", "Content-Type",
                                                                               "X-Xwing-Console", "X-Xwing-Token"])
    app.add_middleware(guards.HostAllowList, hosts=gcs.allowed_hosts)


def _console(app: FastAPI, web: Path = WEB_DIR) -> None:
    """The console's page and files (not in the OpenAPI), and plotly from the installed package."""

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly_js() -> FileResponse:
        # Served from the installed plotly package: no CDN at run time, no third-party code in the repo.
        import plotly

        return FileResponse(Path(plotly.__file__).parent / "package_data" / "plotly.min.js",
                            media_type="application/javascript", headers={"Cache-Control": "max-age=86400"})

    if (web / "index.html").exists():
        app.mount("/static", StaticFiles(directory=web), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(web / "index.html", media_type="text/html")
    else:
        @app.get("/", include_in_schema=False)
        def index_missing() -> RedirectResponse:
            return RedirectResponse("/docs")


def _operation_id(route: APIRoute) -> str:
    """A route's operationId: its function's name (``vehicle_detail``, ``cmd_arm``), what a generated client
    calls it by (FastAPI's default appends the path and method)."""
    return route.name


def _openapi(app: FastAPI) -> dict:
    """FastAPI's OpenAPI with its own 422 model (HTTPValidationError, added to every route with parameters)
    swapped for the one error model, so that every error response refers to ErrorBody; and a route that takes a
    token but documents no 401 (planning, whoami) lists it as optional (``{}``)."""
    if app.openapi_schema is None:
        spec = get_openapi(title=app.title, version=app.version, openapi_version=app.openapi_version,
                           description=app.description, routes=app.routes)
        ref = {"$ref": "#/components/schemas/ErrorBody"}
        for ops in spec["paths"].values():
            for op in ops.values():
                if op.get("security") and "401" not in op["responses"]:
                    op["security"].append({})  # the token is optional here (it lifts a limit, or says who)
                r = op.get("responses", {}).get("422")
                if r and r["content"]["application/json"]["schema"].get("$ref", "").endswith("/HTTPValidationError"):
                    op["responses"]["422"] = {"description": DESCRIPTIONS[422], "content": {"application/json":
                                                                                              {"schema": ref}}}
        schemas = spec["components"]["schemas"]
        for name in ("HTTPValidationError", "ValidationError"):
            schemas.pop(name, None)
        app.openapi_schema = spec
    return app.openapi_schema


def build_app(gcs: Gcs) -> FastAPI:
    """The app serving ``gcs``: the REST and WebSocket routes under /api, the console under /."""
    app = FastAPI(title="xwing ground server", version="0.1.0", description=DESCRIPTION,
                  generate_unique_id_function=_operation_id)
    app.state.gcs = gcs
    app.state.streams = None  # gcs.streams.StreamHub of the live viewers, made on the event loop by the first
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(Exception, server_error)
    _guard(app, gcs)
    for router in ROUTERS:
        app.include_router(router)
    _console(app)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
