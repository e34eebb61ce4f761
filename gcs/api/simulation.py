"""Routes of the ``simulation`` tag: a simulated vehicle's wind, gusts and faults, and switching a vehicle
between airframes or between the simulator and a real FC link. The operator token and control of the vehicle."""

from __future__ import annotations

from fastapi import APIRouter

from flight import schemas as S
from flight.airframe import get_airframe
from gcs.api.control import COMMAND_ERRORS
from gcs.api.deps import Commander, reply_or_refuse
from gcs.api.errors import BODY_ERRORS, documented, refuse
from gcs.api.models import SourceReply
from gcs.fleet import CommandTimeout
from gcs.launcher import VehicleSpec
from gcs.server import SourceRequest

router = APIRouter(tags=["simulation"])


@router.post("/api/vehicles/{vid}/sim", response_model=S.CommandReply,
             responses=documented(*COMMAND_ERRORS, *BODY_ERRORS))
def sim_control(vid: str, ctl: Commander, req: S.SimControl) -> dict:
    """Wind, gusts and faults of a simulated vehicle (every field optional, applied together or not at all)."""
    ctl.vehicle(vid)
    ctl.take(vid)
    spec = ctl.gcs.launcher.spec(vid) if ctl.gcs.launcher else None
    if spec is not None and not spec.simulated:
        refuse(409, "conflict", f"vehicle '{vid}' flies a real FC link: no simulator to control")
    try:
        return reply_or_refuse(ctl.gcs.fleet.sim_control(vid, req))
    except CommandTimeout as err:
        refuse(504, "timeout", str(err))


def _new_spec(old: VehicleSpec, req: SourceRequest) -> VehicleSpec:
    """The vehicle's processes after ``req`` (422 for an FC link that is neither udp: nor serial:)."""
    fc = old.fc
    if req.simulated is True:
        fc = None
    elif req.fc is not None:
        if not (req.fc.startswith("udp:") or req.fc.startswith("serial:")):
            refuse(422, "invalid", "fc: expected udp:HOST:PORT or serial:DEVICE:BAUD")
        fc = req.fc
    airframe = req.airframe or old.airframe  # a registered name (SourceRequest) or the one it flies
    return VehicleSpec(old.id, airframe, req.controller or old.controller, fc, old.geofence, old.seed)


@router.post("/api/vehicles/{vid}/source", response_model=SourceReply,
             responses=documented(*COMMAND_ERRORS, *BODY_ERRORS))
def source(vid: str, ctl: Commander, req: SourceRequest) -> dict:
    """Switch a vehicle between simulated airframes, or between the simulator and a real FC link.

    Only on the ground and disarmed; the vehicle's processes restart (504 when it is not back within 30 s)."""
    v = ctl.vehicle(vid)
    ctl.take(vid)
    gcs = ctl.gcs
    if gcs.launcher is None or gcs.launcher.spec(vid) is None:
        refuse(409, "conflict", f"vehicle '{vid}' was not started by this gcs")
    status = v.status or {}
    if status.get("armed") or status.get("mode") not in ("disarmed", None):
        refuse(409, "conflict", f"vehicle '{vid}' is {status.get('mode')}: switch only when disarmed")
    spec = _new_spec(gcs.launcher.spec(vid), req)
    gcs.launcher.replace(spec)
    gcs.fleet.forget(vid)
    gcs.trajectories.pop(vid, None)
    gcs.params.pop(vid, None)
    if gcs.scene is not None:
        gcs.scene.remove_vehicle(vid)
        gcs.scene.add_vehicle(vid, get_airframe(spec.airframe))
    if gcs.fleet.wait_for(vid, 30.0) is None:
        refuse(504, "timeout", f"vehicle '{vid}' did not come back within 30 s; see its process log")
    return {"vehicle": vid, "airframe": spec.airframe, "simulated": spec.simulated, "fc": spec.fc,
            "controller": spec.controller}
