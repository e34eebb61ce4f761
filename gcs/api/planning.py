"""Routes of the ``planning`` tag: airframes, built-ins and planning. Pure: nothing here reaches a vehicle, so
anyone may plan (within the limits of gcs/guards.py and the planning budget)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from flight.airframe import get_airframe
from gcs import mission
from gcs.api.deps import GcsDep, Role
from gcs.api.errors import BODY_ERRORS, documented, refuse
from gcs.api.models import Airframe, Builtin, PlanResponse, TrimCurve
from gcs.auth import OPERATOR
from gcs.plan_workers import PlanCrashed, PlanRefused
from gcs.server import Gcs, excerpt

router = APIRouter(tags=["planning"])
PLAN_ERRORS = (*BODY_ERRORS, 429, 500, 503)
"""What a plan can answer: the body's limits, bad or too costly input (422), busy planners (429 without the
operator token, 503 with it) and a planner's crash (500)."""


def planned(gcs: Gcs, task: str, payload: dict, operator: bool, as_json: bool = False) -> dict | bytes:
    """The plan response from a planning worker (``as_json``: its JSON, serialised there); the one error body
    for bad input, cost and busy planners (what needs no parsing is checked here first: an oversized request
    never waits for a worker)."""
    try:
        if task == "plan":
            mission.precheck(payload["request"])
        return gcs.planner.run(task, payload, operator, as_json)
    except mission.MissionError as err:
        refuse(422, "invalid", excerpt(str(err), 2000))
    except PlanRefused as err:
        headers = {"Retry-After": str(err.retry_after)} if err.retry_after else None
        code = {429: "rate_limited", 422: "over_budget"}.get(err.status, "unavailable")
        refuse(err.status, code, err.detail, headers=headers)
    except PlanCrashed as err:
        refuse(500, "internal", f"planner error: {excerpt(str(err), 300)}")


@router.get("/api/airframes", response_model=list[Airframe])
def airframes() -> list[dict]:
    """The airframes a request may name (``airframe`` fields accept only these names)."""
    out = []
    for name in mission.AIRFRAMES:
        af = get_airframe(name)
        out.append({"name": af.name, "description": af.params.description, "mass": af.mass,
                    "cells": af.params.battery.cells,
                    "max_thrust_per_motor": af.thrust_map.max_thrust(af.params.rotor.v_ref)})
    return out


@router.get("/api/airframes/{name}/trim", response_model=TrimCurve, responses=documented(404))
def airframe_trim(name: str) -> dict:
    """The trim's power, lift share and tilt against speed, 0-16 m/s (docs/efficiency.md; gcs/trim_curves.py)."""
    from gcs.trim_curves import curves

    curve = curves().get(name)
    if curve is None:
        refuse(404, "not_found", f"no airframe '{excerpt(name, 64)}'; known: {', '.join(mission.AIRFRAMES)}")
    return curve


@router.get("/api/builtins", response_model=dict[str, Builtin])
def builtin_list() -> dict:
    """Every built-in trajectory by name: its first doc line and its parameters' defaults."""
    return mission.builtin_catalog()


@router.post("/api/plan", response_model=PlanResponse, responses=documented(*PLAN_ERRORS))
def plan(req: mission.PlanRequest, gcs: GcsDep, role: Role) -> Response:
    """Plan a trajectory and check it against the airframe: the feasibility report and preview samples.

    Open to anyone (it changes nothing), within limits: at most mission.MAX_WAYPOINTS waypoints and
    mission.PLAN_SEGMENTS_MAX segments (422), the planning time budget (422), a body of at most 2 MiB
    (413); without the operator token 5 requests per second per client and one plan at a time (429).
    Planned in a worker process: the event loop never waits on it, nor shares its interpreter. The JSON is
    made there too, and passed on as it is."""
    body = planned(gcs, "plan", {"request": req}, role == OPERATOR, as_json=True)
    return Response(body, media_type="application/json")
