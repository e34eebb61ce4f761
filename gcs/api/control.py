"""Routes of the ``control`` tag: an operator's control of a vehicle (the lease), its commands, the trajectory
upload and the gcs heartbeat. Every route needs the operator token and control of the vehicle."""

from __future__ import annotations

import time

from fastapi import APIRouter

from flight import schemas as S
from flight.airframe import DEFAULT_AIRFRAME
from gcs import mission
from gcs.api.deps import Commander, reply_or_refuse
from gcs.api.errors import BODY_ERRORS, OPERATOR_ERRORS, documented, refuse
from gcs.api.models import ControlReply, HeartbeatReply, ReleaseReply, UploadReply
from gcs.api.planning import PLAN_ERRORS, planned
from gcs.server import VERBS, ControlRequest, HeartbeatRequest, UploadRequest, excerpt, same_box

router = APIRouter(tags=["control"])
COMMAND_ERRORS = (*OPERATOR_ERRORS, 404, 409, 504)
"""What a command can answer: no or a viewer's token, no such vehicle, another console's control or the
vehicle's refusal, no answer from the vehicle."""


@router.post("/api/vehicles/{vid}/control", response_model=ControlReply,
             responses=documented(*OPERATOR_ERRORS, 404, 409, *BODY_ERRORS))
def take_control(vid: str, ctl: Commander, req: ControlRequest | None = None) -> dict:
    """Take control of the vehicle for this console (``takeover``: from the console that holds it)."""
    ctl.vehicle(vid)
    ctl.take(vid, takeover=bool(req and req.takeover))
    return {"vehicle": vid, "controlled_by": ctl.console}


@router.delete("/api/vehicles/{vid}/control", response_model=ReleaseReply, responses=documented(*OPERATOR_ERRORS,
                                                                                                  404))
def release_control(vid: str, ctl: Commander) -> dict:
    """Release this console's control of the vehicle (``released``: false when it held none)."""
    ctl.vehicle(vid)
    return {"vehicle": vid, "released": ctl.gcs.leases.release(vid, ctl.console)}


def _verb_route(verb: str):
    def route(vid: str, ctl: Commander) -> dict:
        return reply_or_refuse(ctl.command(vid, verb))

    route.__name__ = f"cmd_{verb}"
    route.__doc__ = (f"Send '{verb}' to the vehicle: 200 with its reply when accepted, 409 with the reason (and "
                     "every failing arming check) when refused.")
    return route


for _verb in VERBS:
    router.add_api_route(f"/api/vehicles/{{vid}}/{_verb}", _verb_route(_verb), methods=["POST"],
                         name=f"cmd_{_verb}", response_model=S.CommandReply, responses=documented(*COMMAND_ERRORS))


def _own_request(ctl: Commander, vid: str, req: UploadRequest) -> tuple[str, mission.PlanRequest]:
    """The request with the vehicle's own airframe and geofence; 409 for an airframe this gcs does not know,
    422 when the request names another airframe or geofence."""
    v = ctl.vehicle(vid)
    launcher = ctl.gcs.launcher
    spec = launcher.spec(vid) if launcher else None
    airframe = (v.status or {}).get("airframe") or (spec.airframe if spec else None) or DEFAULT_AIRFRAME
    fence = tuple(spec.geofence) if spec and spec.geofence is not None else None
    if not mission.known_airframe(airframe):
        refuse(409, "conflict", f"vehicle '{vid}' reports airframe '{excerpt(str(airframe), 64)}', not one this "
                                f"gcs knows ({', '.join(mission.AIRFRAMES)})")
    if req.airframe is not None and req.airframe != airframe:
        refuse(422, "invalid", f"airframe: the request names '{req.airframe}' but vehicle '{vid}' flies "
                               f"'{airframe}'; its own airframe always applies (omit the field)")
    if req.geofence is not None and not same_box(req.geofence, fence):
        refuse(422, "invalid", f"geofence: the request gives {list(req.geofence)} but vehicle '{vid}' has "
                               f"{list(fence) if fence else 'none'}; its own geofence always applies (omit the field)")
    fields = {name: getattr(req, name) for name in mission.PlanRequest.model_fields}
    return airframe, mission.PlanRequest.model_construct(**{**fields, "airframe": airframe, "geofence": fence})


@router.post("/api/vehicles/{vid}/trajectory", response_model=UploadReply,
             responses=documented(*COMMAND_ERRORS, *PLAN_ERRORS))
def upload(vid: str, ctl: Commander, req: UploadRequest) -> dict:
    """Plan (or take a planned trajectory), validate against the vehicle's airframe and geofence, load it.

    Infeasible: 422 with every violation, nothing sent. The vehicle's airframe and geofence always apply: a
    request naming another airframe or geofence gets 422 naming both."""
    airframe, own = _own_request(ctl, vid, req)
    if req.trajectory is not None:
        if req.builtin or req.waypoints or req.text:
            refuse(422, "invalid", "give a trajectory or a plan request, not both")
        resp = planned(ctl.gcs, "check", {"request": own, "trajectory": req.trajectory}, True)
    else:
        resp = planned(ctl.gcs, "plan", {"request": own}, True)
    report = resp["report"]
    if not report["feasible"]:
        reason = f"infeasible for {airframe}: nothing was sent"
        refuse(422, "infeasible", reason, reason=reason, violations=report["violations"], report=report)
    reply = reply_or_refuse(ctl.command(vid, "load", {"trajectory": resp["trajectory"]}))
    gcs = ctl.gcs
    gcs.trajectories[vid] = resp
    if gcs.recorder is not None:
        gcs.recorder.on_trajectory(vid, resp["trajectory"])
    if gcs.foxglove is not None:
        gcs.foxglove.on_trajectory(vid, resp["trajectory"], time.time())
    if gcs.scene is not None:
        gcs.scene.set_path(vid, resp["preview"]["position"])
    return {**reply, "name": resp["name"], "duration": resp["duration"], "report": report, "preview": resp["preview"]}


@router.post("/api/vehicles/{vid}/heartbeat", response_model=HeartbeatReply,
             responses=documented(*OPERATOR_ERRORS, 404, 409, *BODY_ERRORS))
def heartbeat(vid: str, ctl: Commander, req: HeartbeatRequest) -> dict:
    """Stop or resume the gcs heartbeat to this vehicle (tests the vehicle's heartbeat failsafe)."""
    v = ctl.vehicle(vid)
    ctl.take(vid)
    v.heartbeat = req.on
    return {"vehicle": vid, "heartbeat": req.on}

