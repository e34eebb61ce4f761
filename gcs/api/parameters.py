"""Routes of the ``parameters`` tag: the controller's and the supervisor's parameters, their schema and the
values a vehicle flies with; setting them needs the operator token and control of the vehicle."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import ValidationError

from flight import schemas as S
from flight.control.params import ControllerParams, ControllerParamsError, controller_params
from flight.supervisor import SupervisorParams
from gcs.api.control import COMMAND_ERRORS
from gcs.api.deps import Commander, GcsDep, VehicleDep, reply_or_refuse
from gcs.api.errors import BODY_ERRORS, documented, refuse
from gcs.api.models import ParamsSchema, ParamsValues
from gcs.server import ParamsRequest

router = APIRouter(tags=["parameters"])


@router.get("/api/params/schema", response_model=ParamsSchema)
def params_schema() -> dict:
    """Every controller and supervisor parameter with its unit, bounds and default (JSON Schema)."""
    return {"controller": ControllerParams.model_json_schema(), "supervisor": SupervisorParams.model_json_schema()}


@router.get("/api/vehicles/{vid}/params", response_model=ParamsValues, responses=documented(404))
def params_get(gcs: GcsDep, v: VehicleDep) -> dict:
    """The parameters the vehicle flies with: the defaults and what was set through this gcs."""
    applied = gcs.params.get(v.id, {})
    return {"controller": {**ControllerParams().model_dump(), **applied.get("controller", {})},
            "supervisor": {**SupervisorParams().model_dump(), **applied.get("supervisor", {})}}


def _checked(prev: dict, req: ParamsRequest) -> tuple[dict, dict]:
    """The parameters after ``req``, merged over ``prev`` and validated as a whole (422 naming the first bad one)."""
    merged_c = {**prev.get("controller", {}), **req.controller}
    merged_s = {**prev.get("supervisor", {}), **req.supervisor}
    try:
        controller_params(**merged_c)
        SupervisorParams(**merged_s)
    except ControllerParamsError as err:
        refuse(422, "invalid", str(err))
    except ValidationError as err:
        e = err.errors()[0]
        refuse(422, "invalid", f"supervisor parameter '{e['loc'][0]}': {e['msg']} (got {e.get('input')!r})")
    return merged_c, merged_s


@router.post("/api/vehicles/{vid}/params", response_model=S.CommandReply,
             responses=documented(*COMMAND_ERRORS, *BODY_ERRORS))
def params_set(vid: str, ctl: Commander, req: ParamsRequest) -> dict:
    """Validated here and on the vehicle, applied together, on the ground only."""
    ctl.vehicle(vid)
    if not (req.controller or req.supervisor):
        refuse(422, "invalid", "give controller and/or supervisor parameters")
    merged_c, merged_s = _checked(ctl.gcs.params.get(vid, {}), req)
    args = {k: v for k, v in (("controller", req.controller), ("supervisor", req.supervisor)) if v}
    reply = reply_or_refuse(ctl.command(vid, "params", args))
    ctl.gcs.params[vid] = {"controller": merged_c, "supervisor": merged_s}
    return reply
