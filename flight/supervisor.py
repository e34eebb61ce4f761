"""Supervisor: modes, arming checks and failsafes as a pure state machine (time is an argument).

Modes: disarmed, armed (motors idle on the ground), takeoff, hold, tracking, landing, failsafe-hold,
failsafe-land, killed. ``command`` answers operator commands with accepted/rejected and a reason;
``update`` applies the failsafes every tick. Nothing here reads a clock or a socket: the runtime passes
``SupervisorInputs`` and acts on the returned mode and ``Action``.

Failsafes (thresholds in :class:`SupervisorParams`), most severe first:
- kill (operator): motors stopped, final until disarm + reset;
- non-finite controller output: motors stopped on the ground, failsafe-land in the air;
- estimate lost or diverging, FC link lost, battery critical: failsafe-land at once (estimate lost: blind
  descent on the IMU attitude);
- battery low: failsafe-land; gcs heartbeat lost longer than ``gcs_land_after`` more: failsafe-land;
- gcs heartbeat lost, geofence breach: failsafe-hold (a breach lands after ``fence_land_after``).
Crash and attitude-failure detection (before the failsafes, in every flying mode): an attitude error above
``crash_tilt_error_deg`` or a body upside down beyond ``crash_inverted_deg`` for ``crash_tilt_time`` (net of a
quarter of the time back within the limit: a tumble swings through it), or an
impact (specific force above ``crash_impact_accel`` at ``crash_impact_speed`` or more, then still on the
ground within ``crash_impact_window``), cut the motors and disarm, latched as "crash" until reset. A landing
that makes no progress (no 5 cm of descent in ``land_progress_timeout``) or sits on the ground without
settling for ``land_ground_timeout`` disarms; a takeoff whose reference ended with the vehicle still on the
ground disarms instead of holding.
A failsafe never lowers the severity of the mode already in force; a latched failsafe blocks arming until
it is cleared by disarming with its cause gone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, Field

from flight.schemas import Mode

FLYING = {Mode.TAKEOFF, Mode.HOLD, Mode.TRACKING, Mode.LANDING, Mode.FAILSAFE_HOLD, Mode.FAILSAFE_LAND}
# A landing already does what a hold would lead to: the gcs link lost or a fence touched while landing, it
# lands on (it used to stop and hover, in failsafe-hold, until the next failsafe landed it anyway).
SEVERITY = {Mode.DISARMED: 0, Mode.ARMED: 0, Mode.TAKEOFF: 0, Mode.HOLD: 0, Mode.TRACKING: 0, Mode.LANDING: 2,
            Mode.FAILSAFE_HOLD: 2, Mode.FAILSAFE_LAND: 3, Mode.KILLED: 4}


class Action(StrEnum):
    OFF = "off"
    """Motors stopped (no commands sent: the FC's 100 ms timeout stops them too)."""
    IDLE = "idle"
    """Armed on the ground, motors at idle."""
    FLY = "fly"
    """The controller flies the mode's reference."""
    BLIND_DESCENT = "blind-descent"
    """No position estimate: level on the IMU attitude, sink slowly."""


class SupervisorParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    fc_link_timeout: float = Field(0.5, ge=0.05, le=5.0, description="FC IMU stream silent -> link lost [s]")
    fc_heartbeat_timeout: float = Field(1.5, ge=0.5, le=10.0, description="FC heartbeat (1 Hz) fresh within [s]")
    imu_timeout: float = Field(0.05, ge=0.005, le=1.0, description="IMU fresh within [s]")
    rpm_timeout: float = Field(0.1, ge=0.005, le=2.0, description="ESC telemetry fresh within [s]")
    estimate_timeout: float = Field(0.25, ge=0.01, le=2.0, description="mocap-corrected estimate fresh within [s]")
    estimate_divergence: float = Field(0.5, ge=0.05, le=10.0, description="mocap-estimate innovation limit [m]")
    gcs_timeout: float = Field(0.5, ge=0.1, le=10.0, description="gcs heartbeat lost -> hold within [s]")
    gcs_land_after: float = Field(5.0, ge=0.0, le=120.0, description="then land after this much more [s]")
    fence_land_after: float = Field(2.0, ge=0.0, le=60.0, description="geofence breach: hold, then land [s]")
    battery_arm_min_cell: float = Field(3.7, ge=3.0, le=4.3, description="arming needs this per cell [V]")
    battery_low_cell: float = Field(3.5, ge=3.0, le=4.2, description="land below this per cell [V]")
    battery_critical_cell: float = Field(3.3, ge=2.8, le=4.0, description="land at once below this [V]")
    battery_filter_time: float = Field(1.0, ge=0.0, le=10.0, description="low/critical must last this long [s]")
    ground_height: float = Field(0.35, ge=0.0, le=2.0, description="on the ground below this CG height [m]")
    still_speed: float = Field(0.15, ge=0.0, le=2.0, description="still below this speed [m/s]")
    still_rate: float = Field(0.2, ge=0.0, le=5.0, description="still below this body rate [rad/s]")
    # Crash and attitude-failure detection (docs/safety.md sets them beside PX4's and ArduPilot's).
    crash_detection: bool = Field(True, description="cut the motors and disarm on a crash (below)")
    crash_tilt_error_deg: float = Field(45.0, ge=20.0, le=180.0,
                                        description="thrust axis this far from the commanded one ... [deg]")
    crash_inverted_deg: float = Field(120.0, ge=90.0, le=180.0,
                                      description="... or body z this far from up (upside down) ... [deg]")
    crash_tilt_time: float = Field(0.25, ge=0.02, le=5.0,
                                   description="... for this long, net of a quarter of the time back within the "
                                               "limit (a tumble swings in and out): crash [s]")
    crash_impact_accel: float = Field(80.0, ge=20.0, le=1000.0,
                                      description="an impact: specific force above this ... [m/s^2]")
    crash_impact_speed: float = Field(2.0, ge=0.0, le=50.0,
                                      description="... while moving faster than this ... [m/s]")
    crash_impact_window: float = Field(1.0, ge=0.1, le=10.0,
                                       description="... then still on the ground within this: crash [s]")
    land_ground_timeout: float = Field(3.0, ge=0.5, le=60.0,
                                       description="landing on the ground this long without settling, its "
                                                   "descent reference ended: disarm [s]")
    land_progress_timeout: float = Field(10.0, ge=1.0, le=120.0,
                                         description="landing with no 5 cm of descent for this long: disarm [s]")


class SupervisorInputs(NamedTuple):
    """What the runtime knows at time t (None: never received)."""

    fc_heartbeat_t: float | None
    imu_t: float | None
    rpm_t: float | None
    estimate_valid: bool
    estimate_t: float | None
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    omega: tuple[float, float, float]
    innovation: float
    """Last mocap-minus-estimate distance [m]."""
    battery_voltage: float
    cells: int
    gcs_heartbeat_t: float | None
    inside_geofence: bool
    trajectory_loaded: bool
    trajectory_valid: bool
    controller_finite: bool
    reference_done: bool
    """The mode's reference (takeoff, trajectory, landing) has reached its end."""
    tilt_error: float | None = None
    """Angle between the commanded and the estimated thrust axis [rad] (None: the controller is not flying)."""
    tilt: float = 0.0
    """Angle of the body z axis from the world's up [rad]."""
    specific_force: float = 9.81
    """Magnitude of the accelerometer's specific force [m/s^2]."""


class Reply(NamedTuple):
    accepted: bool
    reason: str
    mode: Mode
    failing: tuple[str, ...] = ()


def held(since: dict, key: str, cond: bool, t: float, duration: float) -> bool:
    """True once ``cond`` has held continuously for ``duration`` (``since``: key -> when it began to hold)."""
    if not cond:
        since.pop(key, None)
        return False
    return t - since.setdefault(key, t) >= duration


def settled(p: SupervisorParams, position, velocity, omega) -> bool:
    """On the ground (CG below ``ground_height``) and still (speed and body rate below their limits)."""
    return (position[2] <= p.ground_height and math.hypot(*velocity) <= p.still_speed
            and math.hypot(*omega) <= p.still_rate)


def attitude_signals(q_wxyz, q_cmd_wxyz, accel) -> tuple[float, float | None, float]:
    """What the crash detector watches: (tilt of body z from up [rad], angle between the estimated and the
    commanded body z [rad] (None without a command), specific-force magnitude [m/s^2]). Plain floats: per tick."""
    w, x, y, z = q_wxyz
    up = 1.0 - 2.0 * (x * x + y * y)  # world z of the body z axis
    tilt = math.acos(max(-1.0, min(1.0, up))) if math.isfinite(up) else math.pi
    err = None
    if q_cmd_wxyz is not None:
        cw, cx, cy, cz = q_cmd_wxyz
        dot = (2.0 * (x * z + w * y) * 2.0 * (cx * cz + cw * cy) + 2.0 * (y * z - w * x) * 2.0 * (cy * cz - cw * cx)
               + up * (1.0 - 2.0 * (cx * cx + cy * cy)))
        err = math.acos(max(-1.0, min(1.0, dot))) if math.isfinite(dot) else math.pi
    ax, ay, az = accel
    return tilt, err, math.sqrt(ax * ax + ay * ay + az * az)


@dataclass
class CrashDetector:
    """Attitude failure and impact detection, pure (time is an argument): the supervisor's in flight, in the
    lockstep experiments too, since they fly the same autopilot (sim/lab/experiment.py)."""

    _bad: dict = field(default_factory=dict)
    """key -> (time beyond the limit net of RECOVERY_WEIGHT x the time within it [s], last update t)."""
    _impact_t: float | None = None

    RECOVERY_WEIGHT = 0.25
    """A second back within the limit takes a quarter second off the time beyond it: a tumbling vehicle, which
    swings through the limit and back every few tenths of a second, adds up; a recovered one clears."""

    def _beyond(self, key: str, cond: bool, t: float, duration: float) -> bool:
        """True once ``cond`` has held for ``duration``, net of RECOVERY_WEIGHT of the time it did not."""
        acc, last = self._bad.get(key, (0.0, t))
        dt = max(0.0, t - last)
        acc = acc + dt if cond else max(0.0, acc - self.RECOVERY_WEIGHT * dt)
        self._bad[key] = (acc, t)
        return cond and acc >= duration - 1e-9

    def update(self, t: float, p: SupervisorParams, tilt_error: float | None, tilt: float, specific_force: float,
               landing: bool, settled: bool, speed: float = 0.0) -> str | None:
        """Why this is a crash, or None (PX4's attitude failure detector and ArduPilot's crash check, for a
        vehicle that legitimately flies with its thrust axis up to ~88 deg from vertical: the tilt ERROR).
        ``settled``: on the ground and still; ``speed``: the estimated speed when the spike arrives (a touch of
        the floor at a walking pace is no impact) [m/s]."""
        err = tilt_error
        bad = err is not None and not (err <= math.radians(p.crash_tilt_error_deg))
        if self._beyond("tilt", bad, t, p.crash_tilt_time):
            return (f"crash: thrust axis {math.degrees(err):.0f} deg from the commanded one for "
                    f"{p.crash_tilt_time:g} s (limit {p.crash_tilt_error_deg:g} deg)")
        if self._beyond("inverted", tilt > math.radians(p.crash_inverted_deg), t, p.crash_tilt_time):
            return f"crash: upside down ({math.degrees(tilt):.0f} deg from up for {p.crash_tilt_time:g} s)"
        if specific_force > p.crash_impact_accel and not landing and speed >= p.crash_impact_speed:
            self._impact_t = t
        if self._impact_t is not None:
            if t - self._impact_t > p.crash_impact_window:
                self._impact_t = None
            elif settled:
                self._impact_t = None
                return f"crash: an impact above {p.crash_impact_accel:g} m/s^2, then still on the ground"
        return None


@dataclass
class Supervisor:
    params: SupervisorParams = field(default_factory=SupervisorParams)
    mode: Mode = Mode.DISARMED
    latched: set = field(default_factory=set)
    events: list = field(default_factory=list)
    """(t, kind, text) since the last ``drain_events``."""
    _since: dict = field(default_factory=dict)
    _mode_t: float = 0.0
    crash: CrashDetector = field(default_factory=lambda: CrashDetector())
    _land_low: tuple[float, float] | None = None
    """(lowest height, when) of the landing in force."""

    # ---- helpers --------------------------------------------------------------------------------
    def _fresh(self, t: float, stamp: float | None, limit: float) -> bool:
        return stamp is not None and (t - stamp) <= limit

    def on_ground(self, inp: SupervisorInputs) -> bool:
        return inp.position[2] <= self.params.ground_height

    def still(self, inp: SupervisorInputs) -> bool:
        p = self.params
        return (math.hypot(*inp.velocity) <= p.still_speed) and (math.hypot(*inp.omega) <= p.still_rate)

    def _set(self, t: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self._land_low = None
            self._since.pop("land_ground", None)
            self.events.append((t, "mode", f"{self.mode.value} -> {mode.value}: {why}"))
            self.mode = mode
            self._mode_t = t

    def _held(self, key: str, cond: bool, t: float, duration: float) -> bool:
        return held(self._since, key, cond, t, duration)

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev

    def action(self, inp: SupervisorInputs | None = None) -> Action:
        if self.mode in (Mode.DISARMED, Mode.KILLED):
            return Action.OFF
        if self.mode == Mode.ARMED:
            return Action.IDLE
        if self.mode == Mode.FAILSAFE_LAND and "estimate_lost" in self.latched:
            return Action.BLIND_DESCENT
        return Action.FLY

    # ---- arming checks --------------------------------------------------------------------------
    def arming_failures(self, t: float, inp: SupervisorInputs) -> list[str]:
        p = self.params
        fails = []
        if not self._fresh(t, inp.fc_heartbeat_t, p.fc_heartbeat_timeout):
            fails.append(f"fc_link: no FC heartbeat within {p.fc_heartbeat_timeout:.2f} s")
        if not self._fresh(t, inp.imu_t, p.imu_timeout):
            fails.append(f"imu: no IMU sample within {p.imu_timeout:.3f} s")
        if not self._fresh(t, inp.rpm_t, p.rpm_timeout):
            fails.append(f"rpm: no ESC telemetry within {p.rpm_timeout:.3f} s")
        if not (inp.estimate_valid and self._fresh(t, inp.estimate_t, p.estimate_timeout)):
            fails.append(f"estimate: no valid position estimate (mocap) within {p.estimate_timeout:.2f} s")
        cell = inp.battery_voltage / max(inp.cells, 1)
        if not (cell >= p.battery_arm_min_cell):
            fails.append(f"battery: {cell:.2f} V per cell, below the arming minimum {p.battery_arm_min_cell:.2f} V")
        if not inp.inside_geofence:
            fails.append("geofence: vehicle outside the geofence")
        if not self.on_ground(inp):
            fails.append(f"ground: CG at {inp.position[2]:.2f} m, above {p.ground_height:.2f} m (not on the ground)")
        if not self.still(inp):
            fails.append("still: vehicle moving")
        if not self._fresh(t, inp.gcs_heartbeat_t, p.gcs_timeout):
            fails.append(f"gcs: no ground-station heartbeat within {p.gcs_timeout:.1f} s")
        if self.latched:
            fails.append("failsafe latched: " + ", ".join(sorted(self.latched)))
        if inp.trajectory_loaded and not inp.trajectory_valid:
            fails.append("trajectory: loaded but not validated")
        return fails

    # ---- operator commands ----------------------------------------------------------------------
    def command(self, t: float, name: str, inp: SupervisorInputs) -> Reply:
        m = self.mode
        if name == "kill":
            self.latched.add("killed")
            self._set(t, Mode.KILLED, "kill commanded")
            return Reply(True, "motors stopped", self.mode)
        if name == "reset":
            if m == Mode.KILLED:
                return Reply(False, "disarm first", m)
            if m != Mode.DISARMED:
                return Reply(False, f"reset only when disarmed (mode {m.value})", m)
            self.latched.clear()
            return Reply(True, "failsafes cleared", m)
        if name == "disarm":
            if m in FLYING and not self.on_ground(inp):
                return Reply(False, "airborne: land first (or kill)", m)
            self._set(t, Mode.DISARMED, "disarm commanded")
            self._clear_latches(t, inp)
            return Reply(True, "disarmed", self.mode)
        if name == "arm":
            if m != Mode.DISARMED:
                return Reply(False, f"already {m.value}", m)
            fails = self.arming_failures(t, inp)
            if fails:
                return Reply(False, "arming refused: " + "; ".join(fails), m, tuple(fails))
            self._set(t, Mode.ARMED, "arm commanded, all checks passed")
            return Reply(True, "armed", self.mode)
        if name == "takeoff":
            if m != Mode.ARMED:
                return Reply(False, f"takeoff needs armed (mode {m.value})", m)
            self._set(t, Mode.TAKEOFF, "takeoff commanded")
            return Reply(True, "taking off", self.mode)
        if name == "start":
            if m not in (Mode.HOLD, Mode.TRACKING):
                return Reply(False, f"start needs hold (mode {m.value})", m)
            if not (inp.trajectory_loaded and inp.trajectory_valid):
                return Reply(False, "no validated trajectory loaded", m)
            self._set(t, Mode.TRACKING, "start commanded")
            return Reply(True, "tracking", self.mode)
        if name == "hold":
            if m == Mode.FAILSAFE_HOLD:
                gcs_ok = self._fresh(t, inp.gcs_heartbeat_t, self.params.gcs_timeout)
                if not (gcs_ok and inp.inside_geofence):
                    return Reply(False, "failsafe-hold: its cause (gcs link or geofence) persists", m)
                self.latched -= {"gcs_lost", "geofence"}
            elif m not in (Mode.TAKEOFF, Mode.TRACKING, Mode.LANDING, Mode.HOLD):
                return Reply(False, f"hold needs flight (mode {m.value})", m)
            self._set(t, Mode.HOLD, "hold commanded")
            return Reply(True, "holding", self.mode)
        if name == "land":
            if m in (Mode.FAILSAFE_LAND, Mode.LANDING):
                return Reply(True, "already landing", m)
            if m not in FLYING:
                return Reply(False, f"land needs flight (mode {m.value})", m)
            self._set(t, Mode.LANDING, "land commanded")
            return Reply(True, "landing", self.mode)
        return Reply(False, f"unknown command '{name}'", m)

    def _clear_latches(self, t: float, inp: SupervisorInputs) -> None:
        keep = set()
        keep |= self.latched & {"killed", "crash"}  # only reset clears a kill or a crash
        p = self.params
        cell = inp.battery_voltage / max(inp.cells, 1)
        if "battery_critical" in self.latched and cell < p.battery_critical_cell:
            keep.add("battery_critical")
        if "battery_low" in self.latched and cell < p.battery_low_cell:
            keep.add("battery_low")
        if "estimate_lost" in self.latched and not inp.estimate_valid:
            keep.add("estimate_lost")
        if "fc_link_lost" in self.latched and not self._fresh(t, inp.fc_heartbeat_t, p.fc_heartbeat_timeout):
            keep.add("fc_link_lost")
        self.latched = keep

    # ---- crash and stuck landings ---------------------------------------------------------------
    def _crash(self, t: float, inp: SupervisorInputs) -> str | None:
        return self.crash.update(t, self.params, inp.tilt_error, inp.tilt, inp.specific_force,
                                 self.mode in (Mode.LANDING, Mode.FAILSAFE_LAND),
                                 settled(self.params, inp.position, inp.velocity, inp.omega),
                                 math.hypot(*inp.velocity))

    def _landing_stuck(self, t: float, inp: SupervisorInputs) -> str | None:
        p = self.params
        # Timed from the end of the descent reference (or in a blind descent, which has none): the reference runs
        # on the FC's clock, which a starved host slows, while this timer runs on the process's; a vehicle that
        # touched down early waits for its reference to end before it can settle as "landed".
        done = inp.reference_done or self.action() == Action.BLIND_DESCENT
        if self._held("land_ground", self.on_ground(inp) and done, t, p.land_ground_timeout):
            return f"landing: on the ground {p.land_ground_timeout:g} s without settling"
        z = inp.position[2]
        low = self._land_low
        if low is None or z < low[0] - 0.05 or not math.isfinite(z):
            self._land_low = (z, t)
        elif t - low[1] > p.land_progress_timeout:
            return f"landing made no progress (no 5 cm of descent in {p.land_progress_timeout:g} s)"
        return None

    def force_disarm(self, t: float, why: str, latch: str | None = None) -> None:
        """Disarm whatever the mode (the runtime's word: the FC itself disarmed, say); ``latch`` blocks arming."""
        if latch:
            self.latched.add(latch)
        self.events.append((t, "failsafe", why))
        self._set(t, Mode.DISARMED, why)

    # ---- the tick -------------------------------------------------------------------------------
    def update(self, t: float, inp: SupervisorInputs) -> Mode:
        m = self.mode
        flying = m in FLYING
        if self._crashed_or_stuck(t, inp, flying) or self._progress(t, inp):
            return self.mode
        if not flying and m != Mode.ARMED:
            return self.mode
        demands = self._failsafe_demands(t, inp, flying)
        if demands is None:
            return self.mode
        wanted, reasons = demands
        if m == Mode.ARMED:
            # On the ground, any failsafe simply disarms.
            if reasons:
                self._set(t, Mode.DISARMED, "; ".join(reasons))
            return self.mode
        if reasons and SEVERITY[wanted] > SEVERITY[self.mode]:
            self._set(t, wanted, "; ".join(reasons))
        return self.mode

    def _crashed_or_stuck(self, t: float, inp: SupervisorInputs, flying: bool) -> bool:
        """A crash (in any flying mode) or a stuck landing: disarmed at once. True if it disarmed."""
        m = self.mode
        if flying and self.params.crash_detection:
            why = self._crash(t, inp)
            if why:
                self.latched.add("crash")
                self.events.append((t, "failsafe", why))
                self._set(t, Mode.DISARMED, why + ": motors cut")
                return True
        if m in (Mode.LANDING, Mode.FAILSAFE_LAND):
            why = self._landing_stuck(t, inp)
            if why:
                self.events.append((t, "failsafe", why))
                self._set(t, Mode.DISARMED, why + ": disarmed")
                self._clear_latches(t, inp)
                return True
        return False

    def _progress(self, t: float, inp: SupervisorInputs) -> bool:
        """Mode progress at the end of a reference: takeoff and trajectory to hold, a landing to disarmed (a
        takeoff still on the ground disarms). True if it disarmed (the tick ends there)."""
        m = self.mode
        if m == Mode.TAKEOFF and inp.reference_done and self.on_ground(inp):
            why = f"takeoff did not leave the ground (CG at {inp.position[2]:.2f} m at the reference's end)"
            self.events.append((t, "failsafe", why))
            self._set(t, Mode.DISARMED, why + ": disarmed")
            return True
        if m == Mode.TAKEOFF and inp.reference_done:
            self._set(t, Mode.HOLD, "takeoff complete")
        elif m == Mode.TRACKING and inp.reference_done:
            self._set(t, Mode.HOLD, "trajectory complete")
        elif m in (Mode.LANDING, Mode.FAILSAFE_LAND) and self.on_ground(inp) and self.still(inp) and (
                inp.reference_done or self.action() == Action.BLIND_DESCENT):
            self._set(t, Mode.DISARMED, "landed")
            self._clear_latches(t, inp)
            return True
        return False

    def _failsafe_demands(self, t: float, inp: SupervisorInputs, flying: bool) -> tuple[Mode, list[str]] | None:
        """The most severe mode the failsafes ask for and every reason, the new ones latched and announced;
        None when a non-finite output on the ground killed the motors (the tick ends there)."""
        p = self.params
        wanted = Mode.HOLD  # placeholder: least severe
        reasons = []

        def want(mode: Mode, latch: str, text: str) -> None:
            nonlocal wanted
            if latch not in self.latched:
                self.events.append((t, "failsafe", text))
            self.latched.add(latch)
            reasons.append(text)
            if SEVERITY[mode] > SEVERITY[wanted]:
                wanted = mode

        cell = inp.battery_voltage / max(inp.cells, 1)
        if not inp.controller_finite:
            if not flying or self.on_ground(inp):
                self.latched.add("nonfinite")
                self._set(t, Mode.KILLED, "non-finite controller output on the ground: motors stopped")
                return None
            want(Mode.FAILSAFE_LAND, "nonfinite", "non-finite controller output: landing")
        fc_ok = self._fresh(t, inp.fc_heartbeat_t, p.fc_heartbeat_timeout) and self._fresh(t, inp.imu_t,
                                                                                          p.fc_link_timeout)
        if not fc_ok:
            want(Mode.FAILSAFE_LAND, "fc_link_lost", "FC link lost: the FC's 100 ms timeout stops the motors")
        est_ok = inp.estimate_valid and self._fresh(t, inp.estimate_t, p.estimate_timeout)
        if not est_ok:
            want(Mode.FAILSAFE_LAND, "estimate_lost", "position estimate lost: blind descent on the IMU attitude")
        elif inp.innovation > p.estimate_divergence:
            want(Mode.FAILSAFE_LAND, "estimate_lost", f"estimate diverging ({inp.innovation:.2f} m): landing")
        if self._held("bat_crit", cell < p.battery_critical_cell, t, p.battery_filter_time):
            want(Mode.FAILSAFE_LAND, "battery_critical", f"battery critical ({cell:.2f} V/cell): landing now")
        elif self._held("bat_low", cell < p.battery_low_cell, t, p.battery_filter_time):
            want(Mode.FAILSAFE_LAND, "battery_low", f"battery low ({cell:.2f} V/cell): landing")
        gcs_ok = self._fresh(t, inp.gcs_heartbeat_t, p.gcs_timeout)
        if not gcs_ok and flying:
            silent = t - (inp.gcs_heartbeat_t if inp.gcs_heartbeat_t is not None else -math.inf)
            if silent > p.gcs_timeout + p.gcs_land_after:
                want(Mode.FAILSAFE_LAND, "gcs_lost", "gcs heartbeat lost: landing")
            else:
                want(Mode.FAILSAFE_HOLD, "gcs_lost", "gcs heartbeat lost: holding")
        if flying and self._held("fence", not inp.inside_geofence, t, 0.0):
            if self._held("fence_land", not inp.inside_geofence, t, p.fence_land_after):
                want(Mode.FAILSAFE_LAND, "geofence", "geofence breach: landing")
            else:
                want(Mode.FAILSAFE_HOLD, "geofence", "geofence breach: holding")
        return wanted, reasons
