"""Routes of the ``vehicles`` tag: what the gcs knows of each vehicle. Open to anyone (read-only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from flight import schemas as S
from gcs.api.deps import GcsDep, VehicleDep
from gcs.api.errors import documented
from gcs.api.models import VehicleDetail, VehicleSummary
from gcs.fleet import VehicleView
from gcs.server import ConsoleLimits, Gcs, console_limits

router = APIRouter(tags=["vehicles"])


def _summary(gcs: Gcs, v: VehicleView, processes: dict | None) -> dict:
    h = gcs.leases.holder(v.id)
    return {**v.summary(), "controlled_by": h.console if h else None, "processes": processes}


@router.get("/api/vehicles", response_model=list[VehicleSummary])
def vehicles(gcs: GcsDep) -> list[dict]:
    """Every vehicle the gcs has heard, with who controls it and its local processes."""
    procs = gcs.launcher.status() if gcs.launcher else {}
    out = []
    for vid in gcs.fleet.ids():
        v = gcs.fleet.get(vid)
        if v is not None:
            out.append(_summary(gcs, v, procs.get(vid)))
    return out


@router.get("/api/vehicles/{vid}", response_model=VehicleDetail, responses=documented(404))
def vehicle_detail(gcs: GcsDep, v: VehicleDep) -> JSONResponse:
    """One vehicle: its summary, the latest status, state and telemetry, its last 50 events, the trajectory last
    uploaded through the gcs and whether the gcs sends it its heartbeat."""
    traj = gcs.trajectories.get(v.id)
    procs = gcs.launcher.status().get(v.id) if gcs.launcher else None
    # Sent as it is, not validated again against VehicleDetail (which documents it): every part was validated
    # when it arrived from the vehicle (flight/schemas.py) or was planned here, and re-checking status, state,
    # telemetry and 50 events cost a console polling at 10 Hz beside 50 viewers 10 ms at p50 and 50 at p99
    # (bench/bench_gcs.py). tests/system/test_gcs.py validates the answers against the model.
    loaded = {k: traj[k] for k in ("name", "duration", "report", "preview")} if traj else None
    return JSONResponse({**_summary(gcs, v, procs), "status": v.status, "state": v.state, "telemetry": v.telemetry,
                         "events": list(v.events)[-50:], "trajectory": loaded, "heartbeat": v.heartbeat})


@router.get("/api/vehicles/{vid}/events", response_model=list[S.Event], responses=documented(404, 422))
def events(v: VehicleDep, limit: Annotated[int, Query(description="the newest this many, 1..500")] = 200) -> list:
    """The vehicle's recent events, oldest first."""
    return list(v.events)[-max(1, min(limit, 500)):]


@router.get("/api/vehicles/{vid}/limits", response_model=ConsoleLimits, responses=documented(404))
def vehicle_limits(gcs: GcsDep, v: VehicleDep) -> ConsoleLimits:
    """What the console colours this vehicle's battery, link ages and INDI residual by, the thrust bars' scale
    and the geofence the 2D map draws (ConsoleLimits)."""
    spec = gcs.launcher.spec(v.id) if gcs.launcher else None
    airframe = (v.status or {}).get("airframe") or (spec.airframe if spec else None)
    return console_limits(v.id, airframe, gcs.params.get(v.id, {}).get("supervisor", {}),
                          spec.geofence if spec else None)
