"""What the REST routes answer, typed: the response models behind /openapi.json and web/types/wire.d.ts.

Each is what the route returned as a plain dict before it had a model; the console's types are generated from
these (gcs/webtypes.py RECEIVED). A number the gcs cannot vouch for (a planned trajectory's non-finite peak,
a log's missing reading) is ``null``, never NaN.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from flight import schemas as S

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


# ---- server ----------------------------------------------------------------------------------------------
class BusCounts(BaseModel):
    """What the gcs refused on the bus."""

    authenticated: bool = Field(description="whether the bus key is on (unsigned messages dropped)")
    malformed: int = Field(description="messages dropped as malformed")
    refused: dict[str, int] = Field(description="unauthenticated messages dropped, by reason")


class Health(BaseModel):
    ok: bool
    uptime: float = Field(description="since the gcs started [s]")
    vehicles: list[str]
    bus: BusCounts


class WhoAmI(BaseModel):
    role: Literal["operator", "viewer"] | None = Field(description="the token's role; null without a token")
    console: str = Field(description="this console's id (X-Xwing-Console)")


class ViewSession(BaseModel):
    """Where the 3D view is, once its session cookie is set."""

    port: int | None = Field(description="the view's own port (a separate origin: the browser draws it in a process "
                                          "of its own); null: this port")
    path: str = Field(description="its path, e.g. /viser/")


# ---- vehicles --------------------------------------------------------------------------------------------
class VehicleSummary(BaseModel):
    """One vehicle as GET /api/vehicles lists it (gcs/fleet.py VehicleView.summary, control and processes)."""

    id: str
    online: bool
    age: float = Field(description="since the last message [s]")
    mode: str | None
    armed: bool | None
    airframe: str | None
    controller: str | None
    trajectory: str | None
    arming_failures: list[str]
    latched: list[str]
    bus_auth: bool | None
    bus_refused: int | None
    battery_voltage: float | None = Field(description="[V]")
    position_error: float | None = Field(description="[m]")
    controlled_by: str | None = Field(description="the console that holds control, or null")
    processes: dict[str, Any] | None = Field(description="the vehicle's local processes (gcs/launcher.py status), "
                                                         "null for a vehicle this gcs did not start")


class Violation(BaseModel):
    """A failed check of a plan (flight/traj/feasibility.py Violation, with its message)."""

    check: str
    limit: float | None
    worst: float | None
    time: float | None = Field(description="[s]")
    unit: str
    message: str


class Report(BaseModel):
    """A plan's feasibility report (feasibility.Report.as_dict; non-finite numbers as null)."""

    feasible: bool
    duration: float | None = Field(description="[s]")
    peak_speed: float | None = Field(description="[m/s]")
    peak_accel_g: float | None = Field(description="[g]")
    peak_thrust_share: float | None = Field(description="required thrust per motor over the maximum [-]")
    peak_tilt_deg: float | None = Field(description="[deg]")
    peak_body_rate: float | None = Field(description="[rad/s]")
    min_altitude: float | None = Field(description="[m]")
    min_fence_margin: float | None = Field(description="[m]; null without a geofence")
    violations: list[Violation]


class Preview(BaseModel):
    """Evenly spaced samples of a plan (gcs/mission.py preview)."""

    t: list[float] = Field(description="[s]")
    position: list[Vec3] = Field(description="[m]")
    speed: list[float] = Field(description="[m/s]")
    accel_g: list[float] = Field(description="[g]")
    yaw: list[float] | None = Field(description="[rad]")


class LoadedTrajectory(BaseModel):
    """The trajectory last uploaded to a vehicle through the gcs."""

    name: str | None
    duration: float = Field(description="[s]")
    report: Report
    preview: Preview


class VehicleDetail(VehicleSummary):
    """One vehicle with the latest of each stream (null before the first); ``trajectory`` here is the plan last
    uploaded through the gcs (the summary's name of the vehicle's trajectory is in ``status.trajectory``)."""

    trajectory: LoadedTrajectory | None  # type: ignore[assignment]
    status: S.Status | None
    state: S.State | None
    telemetry: S.Telemetry | None
    events: list[S.Event] = Field(description="the last 50")
    heartbeat: bool = Field(description="whether the gcs sends this vehicle its heartbeat")


class Airframe(BaseModel):
    name: str
    description: str
    mass: float = Field(description="[kg]")
    cells: int
    max_thrust_per_motor: float = Field(description="[N]")


class TrimPoint(BaseModel):
    """The minimum-power steady level flight at one speed (the plant's own trim, at the default air density)."""

    speed: float = Field(description="airspeed [m/s]")
    power: float = Field(description="battery power, avionics included [W]")
    lift_share: float = Field(description="the wings' vertical force over the weight [-]")
    tilt_deg: float = Field(description="angle of the thrust axis from the vertical [deg]")
    branch: Literal["hover", "quad-like", "wing-borne"] = Field(
        description="wing-borne from a lift share of 0.7 (the console's branch cell uses the same threshold)")


class TrimCurve(BaseModel):
    """The trim's power against speed for an airframe: what the console draws beside the measured power."""

    airframe: str
    air_density: float = Field(description="[kg/m^3]")
    points: list[TrimPoint | None] = Field(description="0, 1, ... 16 m/s; null where no steady level flight exists")


class Builtin(BaseModel):
    """A built-in trajectory: its first doc line and its parameters' defaults."""

    doc: str
    params: dict[str, bool | int | float | list[float] | str | None]


class ParamsSchema(BaseModel):
    """JSON Schemas of the controller's and the supervisor's parameters (units, bounds, defaults)."""

    controller: dict[str, Any]
    supervisor: dict[str, Any]


class ParamsValues(BaseModel):
    """A vehicle's parameters as set through the gcs (the defaults where none was set)."""

    controller: dict[str, bool | int | float | str]
    supervisor: dict[str, bool | int | float]


# ---- planning and control --------------------------------------------------------------------------------
class PlanResponse(BaseModel):
    """A planned trajectory (gcs/mission.py plan_response)."""

    name: str | None
    duration: float = Field(description="[s]")
    segments: int
    yaw: str
    airframe: str | None
    report: Report
    trajectory: dict[str, Any] = Field(description="the planned trajectory (POST it back as 'trajectory')")
    preview: Preview


class UploadReply(S.CommandReply):
    """The vehicle's reply to the upload's 'load', with the plan that was loaded."""

    name: str | None
    duration: float = Field(description="[s]")
    report: Report
    preview: Preview


class ControlReply(BaseModel):
    vehicle: str
    controlled_by: str


class ReleaseReply(BaseModel):
    vehicle: str
    released: bool = Field(description="false when this console did not hold control")


class SourceReply(BaseModel):
    vehicle: str
    airframe: str
    simulated: bool
    fc: str | None
    controller: str


class HeartbeatReply(BaseModel):
    vehicle: str
    heartbeat: bool


# ---- logs and replay -------------------------------------------------------------------------------------
class LogEntry(BaseModel):
    name: str
    size: int = Field(description="[bytes]")
    modified: float = Field(description="UNIX time [s]")


class ReplayState(BaseModel):
    """A state sample; ``t`` [s] from the first state. Position and attitude are always finite (a sample without
    them is dropped); the rest is null where the log holds no finite number."""

    t: float
    p: Vec3 = Field(description="position [m]")
    v: tuple[float | None, float | None, float | None] = Field(description="velocity [m/s]")
    q: Quat = Field(description="attitude, q_wxyz")
    p_ref: tuple[float | None, float | None, float | None] = Field(description="reference position [m]")
    v_ref: tuple[float | None, float | None, float | None] = Field(description="reference velocity [m/s]")
    err: float | None = Field(description="position error [m]")
    mode: str


class ReplayTelemetry(BaseModel):
    """A telemetry sample: motors and aero always finite (a sample without them is dropped), the rest null
    where the log holds no finite number (``lift`` when it was not estimated)."""

    t: float
    thrust: tuple[float, float, float, float] = Field(description="per motor [N]")
    krpm: tuple[float, float, float, float] = Field(description="per motor [1000 rpm]")
    voltage: float | None = Field(description="[V]")
    current: float | None = Field(description="[A]")
    power: float | None = Field(description="[W]")
    energy: float | None = Field(description="[J]")
    lift: float | None = Field(description="wing lift share [-]")
    indi: tuple[float | None, float | None, float | None] = Field(description="INDI residual [N m]")
    aero: Vec3 = Field(description="aero acceleration estimate [m/s^2]")


class ReplayEvent(BaseModel):
    t: float
    level: str
    topic: str
    text: str


class ReplayMode(BaseModel):
    t: float
    mode: str


class ReplayTrajectory(BaseModel):
    t: float = Field(description="when it was loaded [s]")
    name: str | None
    duration: float = Field(description="[s]")
    path: list[Vec3] = Field(description="positions along it [m]")


class ReplayData(BaseModel):
    """A recorded flight for replay (gcs/replay.py replay_json)."""

    name: str
    vehicle: str | None
    airframe: str | None
    controller: str | None
    complete: bool
    t0: float = Field(description="UNIX time of the first state [s]")
    duration: float = Field(description="[s]")
    rate: float = Field(description="[Hz]")
    state_samples: int
    states: list[ReplayState]
    telemetry: list[ReplayTelemetry]
    modes: list[ReplayMode]
    events: list[ReplayEvent]
    trajectories: list[ReplayTrajectory]


class ScenePose(BaseModel):
    position: Vec3
    q_wxyz: Quat


class ReplaySummary(BaseModel):
    """A console's replay session (gcs/replay.py ReplaySession.summary); the clock null before a log is loaded."""

    session: int
    ghost: str
    log: str | None
    console: str
    vehicle: str | None = None
    t: float | None = None
    duration: float | None = None
    speed: float | None = None
    playing: bool | None = None
    position: Vec3 | None = None
    q_wxyz: Quat | None = None
    mode: str | None = None
    scene: ScenePose | None = None


RECEIVED = (Health, WhoAmI, VehicleSummary, VehicleDetail, Airframe, Builtin, ParamsSchema, ParamsValues,
            PlanResponse, UploadReply, ControlReply, ReleaseReply, SourceReply, HeartbeatReply, LogEntry,
            ReplayData, ReplaySummary, TrimCurve, ViewSession)
"""The REST answers, for gcs/webtypes.py."""
