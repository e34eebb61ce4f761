"""Every message on the Zenoh bus, one module for flight, sim and gcs (DESIGN section 8).

Key expressions live under ``xwing/<vehicle>/``: ``state``, ``telemetry``, ``status``, ``events``, ``mocap``
(into flight), ``truth`` (sim only), ``cmd/<verb>`` (queryables answering :class:`CommandReply`),
``heartbeat/gcs``, ``sim/control`` (sim queryable). Every message carries the vehicle id, a sequence
number and two times: ``t`` (the sender's monotonic clock) and ``wall`` (UNIX time, for logs). Payloads are
JSON; a non-finite number or an unknown field is refused with the field named (:func:`decode`).
"""

from __future__ import annotations

import json
import math
import re
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

VEHICLE_ID = r"^[a-z0-9][a-z0-9_-]{0,31}$"
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Motors = tuple[float, float, float, float]
COMMAND_VERBS = ("arm", "disarm", "takeoff", "land", "hold", "kill", "reset", "load", "start", "params")
"""Every command a vehicle answers under ``xwing/<vehicle>/cmd/<verb>``: the one list (gcs routes, flight
queryables, the wire's ``Verb``)."""
Verb = Literal[COMMAND_VERBS]  # type: ignore[valid-type]


class Mode(StrEnum):
    """The supervisor's modes (flight/supervisor.py has the transitions); on the wire as their values."""

    DISARMED = "disarmed"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    TRACKING = "tracking"
    LANDING = "landing"
    FAILSAFE_HOLD = "failsafe-hold"
    FAILSAFE_LAND = "failsafe-land"
    KILLED = "killed"


class SchemaError(ValueError):
    """A message that does not match its schema; the message names the field."""


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    vehicle: Annotated[str, Field(pattern=VEHICLE_ID)]
    seq: int = Field(..., ge=0)
    t: float = Field(..., description="sender's monotonic time [s]")
    wall: float = Field(..., description="UNIX time [s]")


class State(_Msg):
    """Estimate, reference and errors: 100 Hz."""

    kind: Literal["state"] = "state"
    position: Vec3
    velocity: Vec3
    q_wxyz: Quat
    omega_body: Vec3
    ref_position: Vec3
    ref_velocity: Vec3
    ref_yaw: float
    position_error: float = Field(..., ge=0.0)
    mode: Mode
    traj_time: float | None = None


class Telemetry(_Msg):
    """Motors, battery, energy, aero estimate, INDI health, loop timing: 50 Hz."""

    kind: Literal["telemetry"] = "telemetry"
    motor_command: Motors
    motor_rpm: Motors
    motor_thrust: Motors
    saturated: tuple[bool, bool, bool, bool]
    battery_voltage: float
    battery_current: float
    power: float
    energy: float
    aero_accel: Vec3
    indi_residual: Vec3
    wing_lift_share: float | None = None
    loop_p50_ms: float = Field(..., ge=0.0)
    loop_p99_ms: float = Field(..., ge=0.0)
    imu_missed: int = Field(..., ge=0)
    imu_received: int = Field(..., ge=0)


class Status(_Msg):
    """Mode, arming readiness, failsafes, link ages: 5 Hz and on every change."""

    kind: Literal["status"] = "status"
    mode: Mode
    armed: bool
    arming_failures: list[str]
    latched: list[str]
    fc_link_age: float | None
    imu_age: float | None = None
    mocap_age: float | None
    gcs_age: float | None
    airframe: str
    controller: str
    trajectory: str | None = None
    tick_overruns: int = Field(0, ge=0, description="control ticks longer than one IMU period (2 ms)")
    tick_worst_ms: float = Field(0.0, ge=0.0, description="the longest control tick since start [ms]")
    tick_errors: int = Field(0, ge=0, description="control ticks that raised (each lands or kills)")
    imu_backlog: int = Field(0, ge=0, description="IMU samples integrated without a command: the loop was behind")
    bus_auth: bool = Field(False, description="commands are checked against the bus key (False: --insecure-bus)")
    bus_refused: int = Field(0, ge=0, description="messages refused as not authentic (commands, heartbeats, mocap)")


class Event(_Msg):
    kind: Literal["event"] = "event"
    level: Literal["info", "warning", "error"] = "info"
    topic: str = Field(..., max_length=40)
    text: str = Field(..., max_length=500)


class Mocap(_Msg):
    """A motion-capture pose (into flight): 200 Hz."""

    kind: Literal["mocap"] = "mocap"
    t_capture: float
    position: Vec3
    q_wxyz: Quat


class Truth(_Msg):
    """Simulator ground truth."""

    kind: Literal["truth"] = "truth"
    position: Vec3
    velocity: Vec3
    q_wxyz: Quat
    omega_body: Vec3
    motor_krpm: Motors
    motor_command: Motors
    """What the FC (emulator) applies to the motors."""
    wing_force_body: Vec3
    wind: Vec3
    battery_voltage: float
    battery_soc: float
    on_ground: bool
    overruns: int = Field(0, ge=0)
    """Times the real-time loop fell more than 6 ms behind the wall clock and resynchronised."""
    control_ticks: int = Field(0, ge=0)
    """2 ms inner-loop periods run while armed."""
    stale_ticks: int = Field(0, ge=0)
    """... in which no new motor command had arrived: missed control ticks."""


class Heartbeat(_Msg):
    kind: Literal["heartbeat"] = "heartbeat"
    operator: str = Field("", max_length=64)


class LoadArgs(BaseModel):
    """``load``: the trajectory (the JSON of flight/traj/trajectory.py, validated by the vehicle as it parses it)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    trajectory: dict


class ParamsArgs(BaseModel):
    """``params``: controller and/or supervisor parameters by name (validated with their models, together)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    controller: dict = Field(default_factory=dict)
    supervisor: dict = Field(default_factory=dict)

    @model_validator(mode="after")
    def _some(self):
        if not self.controller and not self.supervisor:
            raise ValueError("args must hold 'controller' and/or 'supervisor'")
        return self


COMMAND_ARGS: dict[str, type[BaseModel]] = {"load": LoadArgs, "params": ParamsArgs}
"""The arguments of the verbs that take some; every other verb takes none."""


class CommandRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    verb: Verb
    args: dict = Field(default_factory=dict)
    operator: str = Field("", max_length=64)

    @field_validator("args")
    @classmethod
    def _finite(cls, v: dict) -> dict:
        def walk(x, path):
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"{path} must be a finite number")
            if isinstance(x, dict):
                for k, y in x.items():
                    walk(y, f"{path}.{k}")
            elif isinstance(x, list):
                for i, y in enumerate(x):
                    walk(y, f"{path}[{i}]")

        walk(v, "args")
        return v

    @model_validator(mode="after")
    def _args_of_the_verb(self):
        model = COMMAND_ARGS.get(self.verb)
        if model is None:
            if self.args:
                raise ValueError(f"'{self.verb}' takes no args (got {', '.join(sorted(self.args)[:5])})")
            return self
        try:
            model.model_validate(self.args)
        except ValidationError as err:
            e = err.errors()[0]
            where = ".".join(str(x) for x in e["loc"])
            raise ValueError(f"args{'.' + where if where else ''}: {str(e['msg']).removeprefix('Value error, ')}") \
                from None
        return self

    def typed_args(self):
        """The args as the verb's model (LoadArgs, ParamsArgs), or None for a verb without args."""
        model = COMMAND_ARGS.get(self.verb)
        return model.model_validate(self.args) if model else None


class CommandReply(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    verb: str
    accepted: bool
    reason: str
    mode: Mode | Literal["sim", "unknown"]
    """The vehicle's mode after the command; ``sim`` from the simulator's control queryable."""
    failing: list[str] = Field(default_factory=list)


AirSpeed = Annotated[float, Field(ge=-30.0, le=30.0)]
"""A wind or gust component [m/s]: beyond 30 m/s the vehicle cannot fly and the plant leaves its model."""
Offset = Annotated[float, Field(ge=-10.0, le=10.0)]


class SimControl(BaseModel):
    """Sim queryable ``xwing/<vehicle>/sim/control``: every field optional, applied together or not at all."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    wind: tuple[AirSpeed, AirSpeed, AirSpeed] | None = Field(None, description="mean wind, world ENU [m/s]")
    turbulence: float | None = Field(None, ge=0.0, le=10.0, description="turbulence intensity (std) [m/s]")
    gust: tuple[Annotated[float, Field(ge=0.05, le=600.0)], AirSpeed, AirSpeed, AirSpeed] | None = Field(
        None, description="(duration s, vx, vy, vz) 1-cos gust")
    gust_step: tuple[AirSpeed, AirSpeed, AirSpeed] | None = Field(None, description="step gust from now [m/s]")
    mocap_lost: bool | None = None
    mocap_offset: tuple[Offset, Offset, Offset] | None = Field(
        None, description="offset added to every mocap position [m]")
    motor_loss: tuple[Annotated[int, Field(ge=1, le=4)], Annotated[float, Field(ge=0.0, le=1.0)]] | None = Field(
        None, description="(motor 1..4, share of thrust lost 0..1)")
    link_lost: bool | None = None
    battery_drain: float | None = Field(None, ge=0.0, le=200.0, description="extra current [A]")
    flip: float | None = Field(None, ge=0.1, le=5.0, description="turn the vehicle upside down now and hold it "
                                                                   "there this long [s] (a forced crash)")
    attitude: tuple[Annotated[float, Field(ge=-60.0, le=60.0)], Annotated[float, Field(ge=-60.0, le=60.0)],
                    Annotated[float, Field(ge=0.1, le=30.0)]] | None = Field(
        None, description="hold the vehicle at this roll and pitch, its heading kept, this long: (roll deg, right "
                          "wing down positive; pitch deg, nose up positive; seconds); for checking instruments")


def key(vehicle: str, topic: str) -> str:
    """The key expression of a topic for a vehicle, e.g. key('x1', 'cmd/arm') -> 'xwing/x1/cmd/arm'."""
    if not re.match(VEHICLE_ID, vehicle):
        raise SchemaError(f"vehicle id '{vehicle}': lower-case letters, digits, '-' or '_', 1-32 characters")
    return f"xwing/{vehicle}/{topic}"


TOPIC_SCHEMAS = {"state": "State", "telemetry": "Telemetry", "status": "Status", "events": "Event",
                 "mocap": "Mocap", "truth": "Truth", "heartbeat/gcs": "Heartbeat"}
"""The message model published on each topic under ``xwing/<vehicle>/``."""
QUERY_SCHEMAS = {"cmd/": ("CommandRequest", "CommandReply"), "sim/control": ("SimControl", "CommandReply")}
"""The queried keys (a prefix ending in '/', or a whole topic): (the query's model, the reply's)."""
ENCODING_PREFIX = "application/json;xwing."
"""A payload's Zenoh encoding: JSON, its schema named (``application/json;xwing.State``): a plain Zenoh
subscriber knows what it got, and ``xwing schema NAME`` or GET /api/schemas gives the JSON Schema."""


def _topic(key_expr: str) -> str | None:
    parts = key_expr.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "xwing" else None


def _query_models(topic: str) -> tuple[str, str] | None:
    for k, models in QUERY_SCHEMAS.items():
        if topic == k or (k.endswith("/") and topic.startswith(k)):
            return models
    return None


def encoding_of(key_expr: str, reply: bool = False) -> str | None:
    """The Zenoh encoding of what is published on ``xwing/<vehicle>/<topic>`` (``reply``: of the answers to a
    query on it), e.g. ``application/json;xwing.State``; None for keys outside the contract."""
    topic = _topic(key_expr)
    if topic is None:
        return None
    q = _query_models(topic)
    if q is not None:
        return ENCODING_PREFIX + q[1 if reply else 0]
    name = TOPIC_SCHEMAS.get(topic)
    return None if name is None or reply else ENCODING_PREFIX + name


def encode(msg: BaseModel) -> bytes:
    return msg.model_dump_json().encode()


def decode(model: type[BaseModel], payload: bytes | str, source: str = "message"):
    """Parse and validate a payload; :class:`SchemaError` names every bad field."""
    try:
        data = json.loads(payload)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SchemaError(f"{source}: not valid JSON ({err})") from None
    try:
        return model.model_validate(data)
    except ValidationError as err:
        msgs = [f"field '{'.'.join(map(str, e['loc'])) or '(message)'}': {e['msg']}" for e in err.errors()[:8]]
        raise SchemaError(f"{source}: " + "; ".join(msgs)) from None


def json_schemas() -> dict[str, dict]:
    """JSON Schema of every message, for loggers (MCAP) and other tools."""
    models = (State, Telemetry, Status, Event, Mocap, Truth, Heartbeat, CommandRequest, CommandReply, SimControl)
    return {m.__name__: m.model_json_schema() for m in models}
