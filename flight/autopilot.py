"""The autopilot: one pure per-tick pipeline, estimator -> supervisor and mode -> reference -> controller ->
motor commands and health, shared by the onboard flight process (flight/runtime.py, its I/O shell) and the
lockstep runner of the lab (sim/lab/mission.py).

No I/O and no clock of its own: every call takes the time. Two clocks, as on the vehicle: ``t``, the process's
monotonic clock, that the supervisor's link timeouts run on, and ``t_fc``, the FC's timestamps, that the
references run on (a host that falls behind delays the reference with the vehicle's physical time instead of
leaving it behind). In lockstep both are the plant's time.

What the autopilot wants done outside it, it queues: ``fc_requests`` (arm True / disarm False for the FC),
``transitions`` ((before, after) modes: the shell opens and closes its onboard log on them) and the
supervisor's ``events``. Work from other threads (mocap, commands) reaches it through ``inbox``: closures the
pipeline runs at its next supervised tick, so nothing outside the control loop ever touches its state.

References (takeoff, hold, landing) are built by ``builder``: the flight process builds them beside the control
loop (a thread pool: a plan can take longer than the FC's 100 ms command timeout) and flies what it has until
one is swapped in; the lockstep runner builds them at once (``ImmediateBuilder``).
"""

from __future__ import annotations

import math
from collections import deque
from concurrent.futures import Future
from typing import NamedTuple, Protocol

from flight.airframe import GRAVITY, Airframe
from flight.control.controller import Controller, ControlOutput
from flight.control.estimator import Estimator
from flight.control.params import ControllerParams
from flight.supervisor import Action, Mode, Supervisor, SupervisorInputs, attitude_signals
from flight.traj import builtins
from flight.traj.trajectory import FlatReference, Trajectory

TAKEOFF_HEIGHT = 1.0
"""Takeoff climbs this far above the start [m]."""
HOLD_DECEL = 3.0
"""Peak deceleration of a hold entered in motion [m/s^2] (about 0.3 g: no sag, no overshoot)."""
START_DISTANCE_MAX = 0.5
"""A trajectory starts only this close to its first point [m]."""
ZERO = (0.0, 0.0, 0.0, 0.0)
SUPERVISE_PERIOD = 0.01
"""The supervisor's period [s], as PX4's commander (COMMANDER_MONITORING_INTERVAL, 10 ms). Run at every 500 Hz
sample it took a sixth of the flight process's CPU; what must act within a tick does not wait for it: a
non-finite controller output sends zero commands in its own tick, the inbox (commands, mocap) is served every
tick, and the impact detector sees the largest specific force since the last pass."""


class Builder(Protocol):
    def submit(self, fn, /) -> Future: ...


class ImmediateBuilder:
    """Builds a reference at once, in the caller's thread (lockstep: simulated time stands still meanwhile)."""

    def submit(self, fn) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn())
        except Exception as err:  # noqa: BLE001 - the autopilot flies the fallback and reports it
            fut.set_exception(err)
        return fut


class _PendingReference(NamedTuple):
    """A reference being built for the mode entered at FC time ``t_request``."""

    generation: int
    mode: Mode
    t_request: float
    future: Future
    fallback: object
    """What to fly if the build fails (builtins.Still or builtins.Descent: analytic, cannot fail)."""


class Reply(NamedTuple):
    accepted: bool
    reason: str
    failing: tuple[str, ...] = ()


class Tick(NamedTuple):
    """What one IMU sample asks of the motors: ``commands`` to send now (None: send nothing), with the
    controller's output and the reference it flew (both None when it did not fly)."""

    commands: tuple[float, float, float, float] | None
    out: ControlOutput | None
    ref: FlatReference | None


class Autopilot:
    def __init__(self, airframe: Airframe, params: ControllerParams, geofence=None, builder: Builder | None = None,
                 supervisor: Supervisor | None = None):
        """``geofence``: flight.traj.feasibility.Geofence or None (no fence: always inside)."""
        self.af = airframe
        self.est = Estimator()
        self.ctrl = Controller(airframe, params)
        self.sup = supervisor or Supervisor()
        self.geofence = geofence
        self.builder = builder or ImmediateBuilder()
        self.inbox: deque = deque()
        """Closures from other threads, run at the next supervised tick."""
        self.fc_requests: list[bool] = []
        """Arm (True) / disarm (False) requests for the FC, in order; the shell sends and clears them."""
        self.transitions: list[tuple[Mode, Mode]] = []
        """(before, after) on every change of mode; the shell drains them."""
        # Links and sensors, as last heard (process clock).
        self.fc_hb_t = self.imu_t = self.rpm_t = self.gcs_t = self.mocap_t = None
        self.krpm = (0.0, 0.0, 0.0, 0.0)
        self.voltage = 0.0
        self.current = 0.0
        self.fc_armed = False
        self.fc_failsafe = False
        """The FC's heartbeat says it flies its own failsafe."""
        self.last_accel = (0.0, 0.0, GRAVITY)
        self._peak_force_sq = 0.0
        """The largest squared specific force since the supervisor's last pass [m^2/s^4]."""
        self._next_supervise = -math.inf
        self._arm_sent_t = -math.inf
        # References (FC clock).
        self.trajectory: Trajectory | None = None
        """The loaded trajectory (``start`` flies it)."""
        self.ref_traj = None
        self.ref_t0 = 0.0
        self.fc_now = 0.0
        """Latest FC timestamp [s]."""
        self._ref_generation = 0
        self._pending: _PendingReference | None = None
        # Outputs and health.
        self.commands = ZERO
        self.last_out: ControlOutput | None = None
        self.tick_errors = 0
        """Ticks that raised (each one lands or kills the vehicle; the pipeline flies on)."""
        self._tick_fault = False

    @property
    def mode(self) -> Mode:
        return self.sup.mode

    @property
    def armed(self) -> bool:
        return self.sup.mode not in (Mode.DISARMED, Mode.KILLED)

    def reference_now(self) -> FlatReference | None:
        return self.ref_traj.reference(self.fc_now - self.ref_t0) if self.ref_traj is not None else None

    # ---- sensors and links ----------------------------------------------------------------------------
    def mocap(self, t: float, t_capture: float, position, q_wxyz) -> None:
        """A mocap pose that arrived at ``t`` (call it in the loop: from another thread, through ``inbox``)."""
        # Sim and FC share a clock (the plant's); a real mocap system's stamps are mapped on arrival.
        t_cap = t_capture if abs(t_capture - self.est.t) < 0.5 or not self.est.initialised else self.est.t
        self.est.correct(t_cap, position, q_wxyz)  # held if it overtook the IMU stream
        self.mocap_t = t

    def gcs_heartbeat(self, t: float) -> None:
        self.gcs_t = t

    def esc(self, t: float, rpm, voltage: float, current: float) -> None:
        self.krpm = tuple(r * 1e-3 for r in rpm)
        self.voltage, self.current = voltage, current
        self.rpm_t = t

    def battery(self, voltage: float) -> None:
        """A BATTERY_STATUS voltage: used until the ESC telemetry gives one."""
        if self.voltage <= 0.0:
            self.voltage = voltage

    def fc_heartbeat(self, t: float, armed: bool, failsafe: bool = False) -> None:
        """The FC's heartbeat and its own armed flag: armed while the autopilot is disarmed (a MAVLink tool on the
        FC's link, a stale FC state) is disarmed at once and reported; arming waits until both agree. The FC
        disarmed by itself (restarted, its own failsafe) while flying: disarmed here too.

        ``failsafe``: the FC flies its own failsafe (its motor commands stopped for its timeout: this process
        was restarted or stalled; docs/fc-contract.md). Armed in it is never disarmed from here, whatever this
        process's mode: the FC is descending and a disarm would drop the vehicle; it disarms on the ground."""
        self.fc_hb_t = t
        if failsafe != self.fc_failsafe:
            self.sup.events.append((t, "failsafe", "the FC flies its own failsafe (no motor commands for its "
                                                   "timeout): level, descending, it disarms on the ground"
                                    if failsafe else "the FC's own failsafe ended"))
            self.fc_failsafe = failsafe
        behind_back = armed and not self.armed and not failsafe
        if behind_back and not self.fc_armed:
            self.sup.events.append((t, "error", "the FC reports armed while the flight process is "
                                                f"{self.sup.mode.value}: disarming the FC"))
        self.fc_armed = armed
        if behind_back:
            self.fc_requests.append(False)
        if not armed and self.armed and t - self._arm_sent_t > 1.5:
            # Its motors are off, whatever this process believes; flying on would spin them up again the moment
            # it re-arms.
            before = self.sup.mode
            self.sup.force_disarm(t, f"the FC reports disarmed while the flight process is {before.value}")
            self._stop_motors()
            self._enter(self.sup.mode, before, t)

    # ---- the tick ---------------------------------------------------------------------------------------
    def imu(self, t: float, t_fc: float, gyro, accel, newest: bool = True) -> Tick:
        """One IMU sample. ``newest`` False: a sample the loop fell behind on (a newer one is already here):
        the estimator and the controller's filters take it (they run at the IMU rate), but no command is sent
        for it and the supervisor waits for the newest: a late loop catches up on the FC's present instead of
        sending one stale command per stale sample. Never raises: a failing tick lands or kills."""
        self.fc_now = t_fc
        self.imu_t = t
        try:
            return self._tick(t, t_fc, gyro, accel, newest)
        except Exception as err:  # noqa: BLE001 - the pipeline never dies of its own tick
            self.fail(err, t)
            return Tick(None, None, None)

    def idle(self, t: float) -> None:
        """No FC traffic: the supervisor ticks on (FC link loss) and the inbox is served."""
        try:
            self.supervise(t)
        except Exception as err:  # noqa: BLE001 - as in a tick
            self.fail(err, t)

    def _tick(self, t: float, t_fc: float, gyro, accel, newest: bool) -> Tick:
        est = self.est
        est.predict(t_fc, gyro, accel)
        self.last_accel = accel
        ax, ay, az = accel
        f2 = ax * ax + ay * ay + az * az
        if f2 > self._peak_force_sq:
            self._peak_force_sq = f2
        if newest:
            self.supervise(t)
        action = self.sup.action()
        if action in (Action.FLY, Action.BLIND_DESCENT) and est.initialised and self.ref_traj is not None:
            ref = self.ref_traj.reference(t_fc - self.ref_t0)
            if action == Action.BLIND_DESCENT:
                ref = ref._replace(position=tuple(est.p), velocity=(0.0, 0.0, -0.3))
            out = self.ctrl.update(est.p, est.v, est.q, gyro, accel, self.krpm, self.voltage, ref)
            self.last_out = out
            self.commands = out.commands if out.valid else ZERO
            return Tick(self.commands if newest else None, out, ref)
        if action == Action.IDLE:
            self.ctrl.reset()
            self.last_out = None
            self.commands = ZERO
            return Tick(ZERO if newest else None, None, None)
        return Tick(None, None, None)

    def supervise(self, t: float) -> None:
        """Once per newest sample (or idle period): the inbox and a finished reference; then, every
        SUPERVISE_PERIOD, the supervisor (a mode change stops the motors first when it must)."""
        inbox = self.inbox
        while inbox:
            inbox.popleft()()
        self._swap_reference(t)
        if t >= self._next_supervise:
            # A little short of the period, so a 500 Hz stream passes every 5th sample, not every 6th.
            self._next_supervise = t + SUPERVISE_PERIOD - 2e-4
            self._update_mode(t)

    def _update_mode(self, t: float) -> None:
        before = self.sup.mode
        mode = self.sup.update(t, self.inputs(t))
        self._peak_force_sq = 0.0
        if mode != before:
            if mode in (Mode.KILLED, Mode.DISARMED):
                self._stop_motors()
            self._enter(mode, before, t)

    def fail(self, err: Exception, t: float) -> None:
        """An exception in a tick (or in the shell's I/O for it): no command for the tick; the supervisor sees a
        non-finite controller (failsafe-land in the air, killed on the ground) and the operator an event: the
        first few with their message, then every 100th."""
        self.tick_errors += 1
        self._tick_fault = True
        self.commands = ZERO
        if self.tick_errors <= 3 or self.tick_errors % 100 == 0:
            self.sup.events.append((t, "error", f"control tick failed ({type(err).__name__}: {str(err)[:200]}); "
                                                f"{self.tick_errors} so far"))
        try:
            self._update_mode(t)
        except Exception:  # noqa: BLE001 - even the failsafe failed: stop the motors
            self._stop_motors()

    def _stop_motors(self) -> None:
        self.commands = ZERO
        self.fc_requests.append(False)

    # ---- commands ---------------------------------------------------------------------------------------
    def command(self, t: float, verb: str, trajectory: Trajectory | None = None) -> Reply:
        """An operator's command (``trajectory``: the parsed one of ``load``). ``params`` is ``set_params``."""
        if verb == "load":
            if self.sup.mode == Mode.TRACKING:
                return Reply(False, "tracking: hold before loading another trajectory")
            self.trajectory = trajectory
            return Reply(True, f"loaded '{trajectory.metadata.get('name', 'trajectory')}', "
                               f"{trajectory.duration:.1f} s")
        if verb == "start" and self.trajectory is not None:
            d = math.dist(self.trajectory.reference(0.0).position, self.est.p)
            if d > START_DISTANCE_MAX:
                return Reply(False, f"{d:.2f} m from the trajectory start (limit {START_DISTANCE_MAX:g} m)")
        if verb == "arm" and self.fc_armed and self.sup.mode == Mode.DISARMED:
            return Reply(False, "arming refused: the FC reports armed while the flight process is disarmed "
                                "(disarm command sent; wait for its heartbeat)",
                         ("fc_armed: the FC is armed behind the flight process",))
        before = self.sup.mode
        r = self.sup.command(t, verb, self.inputs(t))
        if r.accepted:
            if verb in ("disarm", "kill"):
                self._stop_motors()  # first: nothing (closing the onboard log, a new reference) goes before it
            self._enter(self.sup.mode, before, t)
            if verb == "arm":
                self.fc_requests.append(True)
                self._arm_sent_t = t
        return Reply(r.accepted, r.reason, tuple(r.failing))

    def set_params(self, ctrl: Controller, supervisor_params, changed: list[str]) -> Reply:
        """A new controller and supervisor parameters (built and validated beside the loop), on the ground only."""
        if self.sup.mode not in (Mode.DISARMED, Mode.ARMED):
            return Reply(False, f"parameters change only on the ground (mode {self.sup.mode.value})")
        self.ctrl = ctrl
        self.sup.params = supervisor_params
        return Reply(True, "set " + ", ".join(changed))

    # ---- references -------------------------------------------------------------------------------------
    def _enter(self, mode: Mode, before: Mode, t: float) -> None:
        self.transitions.append((before, mode))
        if mode in (Mode.DISARMED, Mode.KILLED):
            self.last_out = None  # telemetry must not show the last flight's thrusts on the ground
        if mode == Mode.DISARMED:
            self._tick_fault = False  # judged again on the next tick
        p, yaw_deg = self._here()
        # Entered in motion (a hold or a landing from tracking): brake smoothly to a stop first.
        v0, a0 = tuple(self.est.v), (0.0, 0.0, 0.0)
        if self.ref_traj is not None and before in (Mode.TRACKING, Mode.TAKEOFF, Mode.LANDING, Mode.HOLD,
                                                    Mode.FAILSAFE_HOLD):
            a0 = self.ref_traj.reference(self.fc_now - self.ref_t0).acceleration
        self._ref_generation += 1
        self._pending = None
        if mode == Mode.TRACKING:
            self.ref_traj, self.ref_t0 = self.trajectory, self.fc_now
            return
        plan = self._plan(mode, p, yaw_deg, v0, a0)
        if plan is None:
            self.ref_traj = None
            return
        build, fallback = plan
        if self.ref_traj is None or mode == Mode.TAKEOFF:
            # Nothing to fly on meanwhile: stay where it is (a takeoff waits on the ground for its plan).
            try:
                self.ref_traj, self.ref_t0 = builtins.Still(p, yaw_deg), self.fc_now
            except Exception:  # noqa: BLE001 - a non-finite estimate: the fallback is all there is
                self.ref_traj, self.ref_t0 = fallback, self.fc_now
        # else: the previous reference is flown on until the new one is swapped in (a few ms).
        self._pending = _PendingReference(self._ref_generation, mode, self.fc_now, self.builder.submit(build),
                                          fallback)
        self._swap_reference(t)  # at once when the builder is immediate

    def _here(self) -> tuple[tuple[float, float, float], float]:
        """Where the references of a new mode start: the estimate and its heading, finite."""
        p = tuple(self.est.p)
        if not all(math.isfinite(c) for c in p):
            # A lost estimate: every reference is built around the origin (finite, meaningless); the
            # supervisor's estimate failsafe flies the blind descent on the IMU attitude, not this position.
            p = (0.0, 0.0, 0.0)
        w, x, y, z = self.est.q
        yaw_deg = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))  # keep the heading
        return p, yaw_deg if math.isfinite(yaw_deg) else 0.0

    def _plan(self, mode: Mode, p, yaw_deg: float, v0, a0):
        """(build, fallback) of the reference a mode flies, or None (the mode flies none)."""
        if mode == Mode.TAKEOFF:
            return (lambda: builtins.takeoff(height=TAKEOFF_HEIGHT, speed=0.5, position=p, yaw_deg=yaw_deg),
                    builtins.Still(p, yaw_deg))
        if mode in (Mode.HOLD, Mode.FAILSAFE_HOLD):
            return (lambda: builtins.brake(p, v0, HOLD_DECEL, yaw_deg=yaw_deg, acceleration=a0),
                    builtins.Still(p, yaw_deg))
        if mode in (Mode.LANDING, Mode.FAILSAFE_LAND):
            ground = min(self.af.params.geometry.chord * 0.75 + 0.02 - 0.05, p[2] - 0.06)
            return (lambda: builtins.land(position=p, ground=ground, speed=0.4, yaw_deg=yaw_deg, velocity=v0,
                                          acceleration=a0, decel=HOLD_DECEL),
                    builtins.Descent(p, ground, 0.3, yaw_deg))
        return None

    def _swap_reference(self, t: float) -> None:
        """Take a reference the builder finished, if it is still the mode's."""
        pend = self._pending
        if pend is None or not pend.future.done():
            return
        self._pending = None
        if pend.generation != self._ref_generation:
            return
        err = pend.future.exception()
        if err is None:
            traj = pend.future.result()
        else:
            traj = pend.fallback
            self.sup.events.append((t, "error", f"{pend.mode.value} reference could not be planned "
                                                f"({str(err)[:200]}): flying {traj.metadata['name']}"))
        # From the state it was planned for: the reference's clock starts at the request.
        self.ref_traj, self.ref_t0 = traj, pend.t_request

    # ---- what the supervisor sees -----------------------------------------------------------------------
    def _inside(self) -> bool:
        if self.geofence is None or not self.est.initialised:
            return True
        return self.geofence.contains(*self.est.p)

    def inputs(self, t: float) -> SupervisorInputs:
        est = self.est
        traj_done = False
        if self.ref_traj is not None and self._pending is None:
            traj_done = (self.fc_now - self.ref_t0) >= self.ref_traj.duration
        out_ok = (self.last_out is None or self.last_out.valid) and not self._tick_fault
        o = self.last_out
        flying = o is not None and o.valid and self.sup.action() == Action.FLY
        tilt, tilt_error, force = attitude_signals(est.q, o.q_cmd if flying else None, self.last_accel)
        force = max(force, math.sqrt(self._peak_force_sq))  # an impact's spike between two passes
        return SupervisorInputs(
            fc_heartbeat_t=self.fc_hb_t, imu_t=self.imu_t, rpm_t=self.rpm_t,
            estimate_valid=est.initialised and self.mocap_t is not None,
            estimate_t=self.mocap_t, position=tuple(est.p), velocity=tuple(est.v), omega=tuple(est.w),
            innovation=est.last_innovation, battery_voltage=self.voltage, cells=self.af.params.battery.cells,
            gcs_heartbeat_t=self.gcs_t, inside_geofence=self._inside(), trajectory_loaded=self.trajectory is not None,
            trajectory_valid=self.trajectory is not None, controller_finite=out_ok, reference_done=traj_done,
            tilt_error=tilt_error, tilt=tilt, specific_force=force)

    def arming_failures(self, t: float) -> list[str]:
        return self.sup.arming_failures(t, self.inputs(t)) if self.sup.mode == Mode.DISARMED else []
