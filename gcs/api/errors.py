"""One error body for every 4xx and 5xx of the API: ``{"detail": {"code", "message", ...}}``.

``code`` is for programs (one of :data:`ErrorCode`), ``message`` is the one line a person reads; a refusal adds
what it knows (``reason``, ``mode`` and ``failing`` of a vehicle's refusal, ``holder`` of a control lease,
``violations`` and ``report`` of an infeasible plan, ``errors`` of a validation failure). :func:`refuse` raises
it; the handlers here turn FastAPI's own errors (validation, unknown routes) and crashes into it, and
gcs/guards.py writes the same shape. :func:`documented` lists a route's error responses for the OpenAPI.
"""

from __future__ import annotations

import json
from typing import Any, Literal, NoReturn

from fastapi import HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from gcs.api.models import Report, Violation
from gcs.server import EXCERPT, excerpt, json_safe, short_input

ErrorCode = Literal["unauthorized", "forbidden", "not_found", "method_not_allowed", "controlled_by_other",
                    "refused", "conflict", "infeasible", "invalid", "over_budget", "too_large", "rate_limited",
                    "internal", "unavailable", "timeout"]
"""What went wrong, for programs (docs/gcs.md lists when each is given)."""

CODE_OF_STATUS: dict[int, ErrorCode] = {401: "unauthorized", 403: "forbidden", 404: "not_found",
                                        405: "method_not_allowed", 409: "conflict", 413: "too_large",
                                        422: "invalid", 429: "rate_limited", 500: "internal", 503: "unavailable",
                                        504: "timeout"}
"""The code of an error raised without one (FastAPI's own 404 and 405, a plain HTTPException)."""


class ValidationItem(BaseModel):
    """One failed check of a request (pydantic's error, its input cut to a short excerpt)."""

    loc: list[str | int] = Field(description="where: 'body', 'query' or 'path', then the field names")
    msg: str
    type: str
    input: Any = Field(None, description="the value refused, or its first 200 characters")
    ctx: dict[str, Any] | None = Field(None, description="the check's parameters, when plain JSON")


class ErrorDetail(BaseModel):
    """What was refused and why. Only ``code`` and ``message`` are always there; the rest when they apply."""

    code: ErrorCode
    message: str = Field(description="one line for a person: what was refused, the limit, what to do instead")
    reason: str | None = Field(None, description="the vehicle's reason (refused) or the plan's (infeasible)")
    mode: str | None = Field(None, description="the vehicle's mode after a refused command")
    failing: list[str] | None = Field(None, description="every failing arming check of a refused command")
    holder: str | None = Field(None, description="the console that holds control (controlled_by_other)")
    violations: list[Violation] | None = Field(None, description="every violated limit (infeasible)")
    report: Report | None = Field(None, description="the whole feasibility report (infeasible)")
    errors: list[ValidationItem] | None = Field(None, description="every failed check, at most 20 (invalid)")


class ErrorBody(BaseModel):
    """The body of every 4xx and 5xx answer of the API."""

    detail: ErrorDetail


def error_body(code: ErrorCode, message: str, **extra: Any) -> dict:
    """The JSON of an error: ``{"detail": {"code", "message", ...extra}}`` (None-valued extras left out)."""
    return {"detail": {"code": code, "message": message, **{k: v for k, v in extra.items() if v is not None}}}


def refuse(status: int, code: ErrorCode, message: str, headers: dict[str, str] | None = None,
           **extra: Any) -> NoReturn:
    """Answer the request with ``status`` and the one error body (``extra``: reason, holder, violations, ...)."""
    raise HTTPException(status, detail=error_body(code, message, **extra)["detail"], headers=headers)


# ---- what a route documents ----------------------------------------------------------------------------
DESCRIPTIONS = {401: "no token, or not a token of this gcs", 403: "a viewer token on a route that changes state",
                404: "no such vehicle, log or route", 409: "refused: another console holds control, the vehicle "
                "refused, or the vehicle's state does not allow it", 413: "request body over the route's limit",
                422: "invalid input, or an infeasible plan", 429: "too many plans without the operator token",
                500: "planner error", 503: "every planner is busy", 504: "the vehicle did not answer in time"}


def documented(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` of a route that can answer these error statuses, each with the one error model."""
    return {s: {"model": ErrorBody, "description": DESCRIPTIONS[s]} for s in statuses}


OPERATOR_ERRORS = (401, 403)
"""What every operator route can answer before it looks at anything else."""
BODY_ERRORS = (413, 422)
"""What every route with a JSON body can answer (the body guard, then validation)."""


# ---- handlers ------------------------------------------------------------------------------------------
def _item(e: dict) -> dict:
    item = {"loc": list(e.get("loc", ())), "msg": excerpt(str(e.get("msg", "")), 500),
            "type": e.get("type", "value_error")}
    if "input" in e:
        item["input"] = short_input(e["input"])
    ctx = e.get("ctx")
    if ctx is not None and json_safe(ctx) and len(json.dumps(ctx)) <= EXCERPT:
        item["ctx"] = ctx
    return item


def _where(loc: list) -> str:
    return ".".join(str(x) for x in loc if x != "body") or "body"


async def validation_error(_request: Request | None, exc: RequestValidationError) -> JSONResponse:
    """422 ``invalid``: pydantic's list as ``errors`` (``input`` cut to a short excerpt, ``ctx`` only when it is
    plain JSON: a 10 MB field never comes back whole) and ``message`` naming each field."""
    items = [_item(e) for e in exc.errors()[:20]]
    message = excerpt("; ".join(f"{_where(i['loc'])}: {i['msg']}" for i in items) or "invalid request", 2000)
    return JSONResponse(error_body("invalid", message, errors=items), status_code=422)


async def http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
    """Any HTTPException in the one shape: a :func:`refuse` body as it is, a plain text detail (FastAPI's own
    404 and 405) with the code of its status."""
    detail = exc.detail
    if not (isinstance(detail, dict) and "code" in detail and "message" in detail):
        detail = error_body(CODE_OF_STATUS.get(exc.status_code, "invalid" if exc.status_code < 500 else "internal"),
                            str(detail))["detail"]
    return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=exc.headers)


async def server_error(_request: Request, exc: Exception) -> JSONResponse:
    """A bug: 500 ``internal`` naming the exception's type only (its text may hold anything)."""
    return JSONResponse(error_body("internal", f"internal error ({type(exc).__name__}); see the gcs log"),
                        status_code=500)
