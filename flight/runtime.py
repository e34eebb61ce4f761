"""``xwing flight``: the onboard process. Each IMU sample from the FC drives estimator -> supervisor ->
reference -> controller -> motor command; Zenoh carries mocap in and state, telemetry, status and events
out, and answers commands under ``xwing/<vehicle>/cmd/<verb>``.

Threads: the main loop owns the estimator, controller and supervisor; Zenoh callbacks (mocap, gcs
heartbeat, commands) only take the lock, record, and (commands) ask the supervisor for a reply.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import NamedTuple

from flight import schemas as S
from flight.airframe import GRAVITY, Airframe
from flight.bus import Bus
from flight.control.controller import Controller
from flight.control.estimator import Estimator
from flight.control.params import controller_params
from flight.mavlink_bridge import (
    FLIGHT_COMPONENT_ID,
    FLIGHT_SYSTEM_ID,
    BatteryMsg,
    EscMsg,
    HeartbeatMsg,
    ImuMsg,
    MavCodec,
    open_link,
)
from flight.onboard_log import OnboardLog
from flight.supervisor import Action, Mode, Supervisor, SupervisorInputs, attitude_signals
from flight.traj import builtins
from flight.traj.trajectory import Trajectory, TrajectoryFormatError

TAKEOFF_HEIGHT = 1.0
"""Takeoff climbs this far above the start [m]."""
HOLD_DECEL = 3.0
"""Peak deceleration of a hold entered in motion [m/s^2] (about 0.3 g: no sag, no overshoot)."""
IMU_PERIOD = 0.002
TICK_BUDGET = IMU_PERIOD
"""A control tick that takes longer than one IMU period is an overrun (counted, worst kept, in the status)."""


class _PendingReference(NamedTuple):
    """A reference being built beside the control loop for the mode entered at FC time ``t_request``."""

    generation: int
    mode: Mode
    t_request: float
    future: Future
    fallback: object
    """What to fly if the build fails (builtins.Still or builtins.Descent: analytic, cannot fail)."""


EVENT_LEVELS = {"failsafe": "warning", "security": "warning", "error": "error"}
"""The level of a supervisor event by its kind (the rest are info)."""

class FlightProcess:
    def __init__(self, airframe: Airframe, vehicle: str, fc: str, bus: Bus, controller: str = "indi",
                 signing_key: bytes | None = None, geofence=None, log_dir: str | None = None):
        """``fc``: the FC link, ``udp:HOST:PORT`` or ``serial:DEVICE:BAUD``; ``log_dir``: the onboard log's."""
        self.af = airframe
        self.vehicle = vehicle
        self.link = open_link(fc)
        self.codec = MavCodec(FLIGHT_SYSTEM_ID, FLIGHT_COMPONENT_ID, signing_key)
        self.bus = bus
        self.est = Estimator()
        self.ctrl = Controller(airframe, controller_params(variant=controller))
        self.sup = Supervisor()
        self.geofence = geofence
        """flight.traj.feasibility.Geofence or None (no fence: always inside)."""
        self.onboard = OnboardLog(log_dir, vehicle, {"airframe": airframe.name, "controller": controller}) \
            if log_dir else None
        self._mode_index = {m: float(i) for i, m in enumerate(Mode)}
        self.lock = threading.RLock()
        """Held by the control loop's thread (a command runs inside a tick); the callbacks never take it."""
        self._inbox: deque = deque()
        """Closures from the Zenoh callbacks (mocap, commands), run by the control loop at its next tick."""
        self.running = True
        self.seq = 0
        self.t0 = time.monotonic()
        # Link and sensor state.
        self.fc_hb_t = None
        self.imu_t = None
        self.rpm_t = None
        self.gcs_t = None
        self.krpm = (0.0, 0.0, 0.0, 0.0)
        self.voltage = 0.0
        self.current = 0.0
        self.last_imu = None
        self.mocap_t = None
        self.fc_armed = False
        self.last_accel = (0.0, 0.0, GRAVITY)
        self._arm_sent_t = -math.inf
        # Reference state.
        self.trajectory: Trajectory | None = None
        self.ref_traj: Trajectory | None = None
        self.ref_t0 = 0.0
        self.fc_now = 0.0
        """Latest FC timestamp [s]: the clock of the references."""
        self.ref_mode = None
        self._ref_generation = 0
        self._pending: _PendingReference | None = None
        # Planning (takeoff, brake, landing) never runs in the control loop's thread: it can take longer than
        # the FC's 100 ms command timeout on a slow or busy computer. The loop flies what it has meanwhile.
        self._planner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reference")
        self.commands = (0.0, 0.0, 0.0, 0.0)
        self.last_out = None
        # Loop statistics.
        self.proc_times: deque = deque(maxlen=2500)
        self.tick_overruns = 0
        self.tick_worst = 0.0
        """Longest control tick since start [s]."""
        self.tick_errors = 0
        """Control ticks that raised (each one lands or kills the vehicle; the process flies on)."""
        self._tick_fault = False
        self.imu_backlog = 0
        """IMU samples integrated but not controlled: the loop was behind and flew the newest one instead."""
        self.imu_received = 0
        self.imu_missed = 0
        self.last_fc_t = None
        self.energy = 0.0
        self.publish_errors = 0
        self._last_status = None
        self._next = {"state": 0.0, "tel": 0.0, "status": 0.0, "hb": 0.0, "loop": 0.0}
        self._loop_pct = (0.0, 0.0)
        """Control tick time p50, p99 [ms] over the last 2500 ticks."""
        self.keys = {k: S.key(vehicle, k) for k in ("state", "telemetry", "status", "events")}
        # Only the key's holders are heard: a foreign command is refused (and counted) before it is parsed, a
        # foreign heartbeat cannot keep a vehicle out of its failsafe, a foreign pose cannot steer it.
        self._refused_reported = 0
        bus.subscribe(S.key(vehicle, "mocap"), self._on_mocap, verify=True)
        bus.subscribe(S.key(vehicle, "heartbeat/gcs"), self._on_gcs, verify=True)
        for verb in S.COMMAND_VERBS:
            bus.serve(S.key(vehicle, f"cmd/{verb}"), self._on_command, refuse=self._refuse_foreign)

    def now(self) -> float:
        return time.monotonic() - self.t0

    # ---- Zenoh callbacks ------------------------------------------------------------------------
    # They run on Zenoh's threads and never touch the estimator, supervisor or controller: they decode and
    # validate there (a trajectory can take longer to parse than a tick), then hand the control loop a closure
    # through the inbox, which the loop runs at its next tick. No lock is shared with the loop, so a busy loop
    # cannot starve them (a heartbeat waiting on the lock once looked like a lost gcs) nor they the loop.
    def _on_mocap(self, _key, payload):
        m = S.decode(S.Mocap, payload, "mocap")
        arrived = self.now()
        self._inbox.append(lambda: self._apply_mocap(m, arrived))

    def _apply_mocap(self, m: S.Mocap, arrived: float) -> None:
        # Sim and FC share a clock (the plant's); a real mocap system's stamps are mapped on arrival.
        t_cap = m.t_capture if abs(m.t_capture - self.est.t) < 0.5 or not self.est.initialised else self.est.t
        self.est.correct(t_cap, m.position, m.q_wxyz)  # held if it overtook the IMU stream
        self.mocap_t = arrived

    def _on_gcs(self, _key, payload):
        S.decode(S.Heartbeat, payload, "heartbeat")
        self.gcs_t = self.now()  # one float stored: the supervisor reads it at its next tick

    def _drain_inbox(self) -> None:
        inbox = self._inbox
        while inbox:
            inbox.popleft()()

    def _reply(self, verb: str, accepted: bool, reason: str, failing=()) -> bytes:
        return S.CommandReply(verb=verb, accepted=accepted, reason=reason, mode=self.sup.mode.value,
                              failing=list(failing)).model_dump_json().encode()

    def _refuse_foreign(self, key: str, reason: str) -> bytes:
        return self._reply(key.rsplit("/", 1)[-1], False, f"not from the gcs: {reason}")

    def _bus_refused(self) -> int:
        auth = self.bus.auth
        return sum(auth.refused.values()) if auth is not None else 0

    def _report_refused(self, t: float) -> None:
        """An event when messages were refused since the last report (at most one per status period)."""
        n = self._bus_refused()
        if n > self._refused_reported:
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(self.bus.auth.refused.items()))
            self.sup.events.append((t, "security", f"refused {n - self._refused_reported} message(s) not sealed "
                                                   f"with the bus key ({n} since start: {reasons})"))
            self._refused_reported = n

    def _on_command(self, key: str, payload: bytes) -> bytes:
        verb = key.rsplit("/", 1)[-1]
        try:
            req = S.decode(S.CommandRequest, payload or b'{"verb": "%s"}' % verb.encode(), f"cmd/{verb}")
        except S.SchemaError as err:
            return self._reply(verb, False, str(err))
        if req.verb != verb:
            return self._reply(verb, False, f"verb '{req.verb}' sent to cmd/{verb}")
        prepared = None
        if verb == "load":
            try:
                prepared = Trajectory.from_dict(req.args.get("trajectory", {}), "load")
            except TrajectoryFormatError as err:
                return self._reply(verb, False, str(err))
        elif verb == "params":
            prepared = self._prepare_params(req.args)
            if isinstance(prepared, bytes):
                return prepared
        return self._in_loop(verb, lambda: self._execute(verb, req, prepared))

    def _in_loop(self, verb: str, fn, timeout: float = 2.0) -> bytes:
        """Run ``fn`` in the control loop and return its reply; refused, and never run, if the loop does not
        take it within ``timeout`` (the wall clock)."""
        gate, done, box = threading.Lock(), threading.Event(), []

        def job():
            if gate.acquire(blocking=False):  # not cancelled
                try:
                    box.append(fn())
                except Exception as err:  # noqa: BLE001
                    box.append(self._reply(verb, False, f"internal error: {str(err)[:300]}"))
                done.set()

        self._inbox.append(job)
        if not done.wait(timeout):
            if gate.acquire(blocking=False):
                return self._reply(verb, False, f"the control loop did not take '{verb}' within {timeout:g} s; "
                                                "not applied")
            done.wait()  # the loop took it just now: its answer is a moment away
        return box[0]

    def _execute(self, verb: str, req: S.CommandRequest, prepared) -> bytes:
        """A command, in the control loop (``prepared``: what the callback already parsed and validated)."""
        with self.lock:
            t = self.now()
            inp = self._inputs(t)
            if verb == "load":
                if self.sup.mode == Mode.TRACKING:
                    return self._reply(verb, False, "tracking: hold before loading another trajectory")
                self.trajectory = prepared
                return self._reply(verb, True, f"loaded '{prepared.metadata.get('name', 'trajectory')}', "
                                               f"{prepared.duration:.1f} s")
            if verb == "params":
                return self._apply_params(*prepared)
            if verb == "start" and self.trajectory is not None:
                start = self.trajectory.reference(0.0).position
                d = math.dist(start, self.est.p)
                if d > 0.5:
                    return self._reply(verb, False, f"{d:.2f} m from the trajectory start (limit 0.5 m)")
            if verb == "arm" and self.fc_armed and self.sup.mode == Mode.DISARMED:
                return self._reply(verb, False, "arming refused: the FC reports armed while the flight process is "
                                                "disarmed (disarm command sent; wait for its heartbeat)",
                                   ["fc_armed: the FC is armed behind the flight process"])
            before = self.sup.mode
            r = self.sup.command(t, verb, inp)
            if r.accepted:
                if verb in ("disarm", "kill"):
                    self._stop_motors()  # first: nothing (closing the onboard log, a new reference) goes before it
                self._enter(self.sup.mode, before, t)
                if verb == "arm":
                    self.link.send(self.codec.arm(True))
                    self._arm_sent_t = t
            return self._reply(verb, r.accepted, r.reason, r.failing)

    def _prepare_params(self, args: dict):
        """Controller and supervisor parameters validated together (beside the loop): (controller, supervisor
        params, changed names), or the refusal as reply bytes."""
        from flight.control.params import ControllerParamsError
        from flight.supervisor import SupervisorParams

        unknown = sorted(set(args) - {"controller", "supervisor"})
        if unknown or not args:
            return self._reply("params", False, f"args must hold 'controller' and/or 'supervisor' (got {unknown})")
        try:
            cp = controller_params(**{**self.ctrl.p.model_dump(), **args.get("controller", {})})
            sp = SupervisorParams(**{**self.sup.params.model_dump(), **args.get("supervisor", {})})
            ctrl = Controller(self.af, cp)
        except (ControllerParamsError, ValueError) as err:
            return self._reply("params", False, str(err).splitlines()[0][:400])
        changed = [f"controller.{k}" for k in args.get("controller", {})] + \
                  [f"supervisor.{k}" for k in args.get("supervisor", {})]
        return ctrl, sp, changed

    def _apply_params(self, ctrl: Controller, sp, changed: list[str]) -> bytes:
        """Applied together, on the ground only (in the control loop)."""
        if self.sup.mode not in (Mode.DISARMED, Mode.ARMED):
            return self._reply("params", False, f"parameters change only on the ground (mode {self.sup.mode.value})")
        self.ctrl = ctrl
        self.sup.params = sp
        return self._reply("params", True, "set " + ", ".join(changed))

    # ---- references -----------------------------------------------------------------------------
    def _enter(self, mode: Mode, before: Mode, t: float) -> None:
        if mode in (Mode.DISARMED, Mode.KILLED):
            self.last_out = None  # telemetry must not show the last flight's thrusts on the ground
        if mode == Mode.DISARMED:
            self._tick_fault = False  # judged again on the next tick
        if self.onboard is not None:  # one onboard log per flight, arm to disarm
            if before == Mode.DISARMED:
                self.onboard.open()
            elif mode in (Mode.DISARMED, Mode.KILLED):
                self.onboard.close()
        p = tuple(self.est.p)
        if not all(math.isfinite(c) for c in p):
            # A lost estimate: every reference below is built around the origin (finite, meaningless); the
            # supervisor's estimate failsafe flies the blind descent on the IMU attitude, not this position.
            p = (0.0, 0.0, 0.0)
        w, x, y, z = self.est.q
        yaw_deg = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))  # keep the heading
        if not math.isfinite(yaw_deg):
            yaw_deg = 0.0
        # Entered in motion (a hold or a landing from tracking): brake smoothly to a stop first.
        v0, a0 = tuple(self.est.v), (0.0, 0.0, 0.0)
        if self.ref_traj is not None and before in (Mode.TRACKING, Mode.TAKEOFF, Mode.LANDING, Mode.HOLD,
                                                    Mode.FAILSAFE_HOLD):
            a0 = self.ref_traj.reference(self.fc_now - self.ref_t0).acceleration
        self._ref_generation += 1
        self._pending = None
        self.ref_mode = mode
        build = fallback = None
        if mode == Mode.TAKEOFF:
            build = lambda: builtins.takeoff(height=TAKEOFF_HEIGHT, speed=0.5, position=p, yaw_deg=yaw_deg)  # noqa: E731
            fallback = builtins.Still(p, yaw_deg)
        elif mode in (Mode.HOLD, Mode.FAILSAFE_HOLD):
            build = lambda: builtins.brake(p, v0, HOLD_DECEL, yaw_deg=yaw_deg, acceleration=a0)  # noqa: E731
            fallback = builtins.Still(p, yaw_deg)
        elif mode in (Mode.LANDING, Mode.FAILSAFE_LAND):
            ground = self.af.params.geometry.chord * 0.75 + 0.02 - 0.05
            ground = min(ground, p[2] - 0.06)
            build = lambda: builtins.land(position=p, ground=ground, speed=0.4, yaw_deg=yaw_deg,  # noqa: E731
                                          velocity=v0, acceleration=a0, decel=HOLD_DECEL)
            fallback = builtins.Descent(p, ground, 0.3, yaw_deg)
        # The reference runs on the FC's clock (the vehicle's physical time): a host that falls behind
        # real time (a busy simulator) then delays the reference with it instead of leaving it behind.
        if mode == Mode.TRACKING:
            self.ref_traj, self.ref_t0 = self.trajectory, self.fc_now
        elif build is None:
            self.ref_traj = None
        else:
            if self.ref_traj is None or mode == Mode.TAKEOFF:
                # Nothing to fly on meanwhile: stay where it is (a takeoff waits on the ground for its plan).
                try:
                    self.ref_traj, self.ref_t0 = builtins.Still(p, yaw_deg), self.fc_now
                except Exception:  # noqa: BLE001 - a non-finite estimate: the fallback is all there is
                    self.ref_traj, self.ref_t0 = fallback, self.fc_now
            # else: the previous reference is flown on until the new one is swapped in (a few ms).
            self._pending = _PendingReference(self._ref_generation, mode, self.fc_now, self._planner.submit(build),
                                              fallback)

    def _swap_reference(self) -> None:
        """In the control loop: take a reference the planner thread finished, if it is still the mode's."""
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
            self.sup.events.append((self.now(), "error", f"{pend.mode.value} reference could not be planned "
                                                         f"({str(err)[:200]}): flying {traj.metadata['name']}"))
        # From the state it was planned for: the reference's clock starts at the request.
        self.ref_traj, self.ref_t0 = traj, pend.t_request

    def _on_fc_armed(self, armed: bool) -> None:
        """The FC's own armed flag: armed while this process is disarmed (a MAVLink tool on the FC's link, a
        stale FC state) is disarmed at once and reported; arming waits until both agree."""
        with self.lock:
            behind_back = armed and self.sup.mode in (Mode.DISARMED, Mode.KILLED)
            if behind_back and not self.fc_armed:
                self.sup.events.append((self.now(), "error", "the FC reports armed while the flight process is "
                                                             f"{self.sup.mode.value}: disarming the FC"))
            self.fc_armed = armed
            if behind_back:
                self.link.send(self.codec.arm(False))
            t = self.now()
            if not armed and self.sup.mode not in (Mode.DISARMED, Mode.KILLED) and t - self._arm_sent_t > 1.5:
                # The FC disarmed by itself (a restarted FC, its own failsafe): its motors are off, whatever this
                # process believes; flying on would spin them up again the moment it re-arms.
                before = self.sup.mode
                self.sup.force_disarm(t, f"the FC reports disarmed while the flight process is {before.value}")
                self._stop_motors()
                self._enter(self.sup.mode, before, t)

    def _stop_motors(self) -> None:
        self.commands = (0.0, 0.0, 0.0, 0.0)
        self.link.send(self.codec.arm(False))

    def _inside(self) -> bool:
        if self.geofence is None or not self.est.initialised:
            return True
        return self.geofence.contains(*self.est.p)

    def _inputs(self, t: float) -> SupervisorInputs:
        est = self.est
        traj_done = False
        if self.ref_traj is not None and self._pending is None:
            traj_done = (self.fc_now - self.ref_t0) >= self.ref_traj.duration
        valid = (self.trajectory is not None)
        out_ok = (self.last_out is None or self.last_out.valid) and not self._tick_fault
        o = self.last_out
        flying = o is not None and o.valid and self.sup.action() == Action.FLY
        tilt, tilt_error, force = attitude_signals(est.q, o.q_cmd if flying else None, self.last_accel)
        return SupervisorInputs(
            fc_heartbeat_t=self.fc_hb_t, imu_t=self.imu_t, rpm_t=self.rpm_t,
            estimate_valid=est.initialised and self.mocap_t is not None,
            estimate_t=self.mocap_t, position=tuple(est.p), velocity=tuple(est.v), omega=tuple(est.w),
            innovation=est.last_innovation, battery_voltage=self.voltage, cells=self.af.params.battery.cells,
            gcs_heartbeat_t=self.gcs_t, inside_geofence=self._inside(), trajectory_loaded=self.trajectory is not None,
            trajectory_valid=valid, controller_finite=out_ok, reference_done=traj_done, tilt_error=tilt_error,
            tilt=tilt, specific_force=force)

    # ---- the loop -------------------------------------------------------------------------------
    def _common(self) -> dict:
        self.seq += 1
        return {"vehicle": self.vehicle, "seq": self.seq, "t": self.now(), "wall": time.time()}

    def _on_imu(self, msg: ImuMsg, newest: bool = True) -> None:
        """One IMU sample. ``newest`` False: a sample the loop fell behind on (a newer one is already here):
        the estimator and the controller's filters take it (they run at the IMU rate), but no command is
        sent for it and the supervisor and the publishing wait for the newest: a late loop catches up on
        the FC's present instead of sending one stale command per stale sample."""
        t0 = time.perf_counter()
        t = self.now()
        self.imu_received += 1
        if self.last_fc_t is not None:
            gap = msg.t - self.last_fc_t
            if gap > 1.5 * IMU_PERIOD:
                self.imu_missed += int(round(gap / IMU_PERIOD)) - 1
        self.last_fc_t = msg.t
        self.fc_now = msg.t
        self.imu_t = t
        with self.lock:
            try:
                self._control_tick(msg, t, newest)
            except Exception as err:  # noqa: BLE001 - the loop never dies of its own tick: it lands or kills
                self._tick_failed(err, t)
        dt = time.perf_counter() - t0
        self.proc_times.append(dt)
        if dt > TICK_BUDGET:
            self.tick_overruns += 1
        if dt > self.tick_worst:
            self.tick_worst = dt
        if newest:
            self._safe_publish(t)
        else:
            self.imu_backlog += 1

    def _control_tick(self, msg: ImuMsg, t: float, newest: bool) -> None:
        est = self.est
        est.predict(msg.t, msg.gyro, msg.accel)
        self.last_accel = msg.accel
        if newest:
            self._supervise(t)
        action = self.sup.action()
        if action in (Action.FLY, Action.BLIND_DESCENT) and est.initialised and self.ref_traj is not None:
            ref = self.ref_traj.reference(msg.t - self.ref_t0)
            if action == Action.BLIND_DESCENT:
                ref = ref._replace(position=tuple(est.p), velocity=(0.0, 0.0, -0.3))
            out = self.ctrl.update(est.p, est.v, est.q, msg.gyro, msg.accel, self.krpm, self.voltage, ref)
            self.last_out = out
            if self.onboard is not None:
                self._log_tick(msg, out, ref)
            self.commands = out.commands if out.valid else (0.0, 0.0, 0.0, 0.0)
            if newest:
                self.link.send(self.codec.motors(msg.t, self.commands))
        elif action == Action.IDLE:
            self.ctrl.reset()
            self.last_out = None
            self.commands = (0.0, 0.0, 0.0, 0.0)
            if newest:
                self.link.send(self.codec.motors(msg.t, self.commands))

    def _supervise(self, t: float) -> None:
        """Once per newest sample (or idle period): commands and mocap from the inbox, a finished reference,
        then the supervisor; a mode change stops the motors first when it must."""
        self._drain_inbox()
        self._swap_reference()
        self._update_mode(t)

    def _update_mode(self, t: float) -> None:
        before = self.sup.mode
        mode = self.sup.update(t, self._inputs(t))
        if mode != before:
            if mode in (Mode.KILLED, Mode.DISARMED):
                self._stop_motors()
            self._enter(mode, before, t)

    def _tick_failed(self, err: Exception, t: float) -> None:
        """An exception in the control tick: no command for it; the supervisor sees a non-finite controller
        (failsafe-land in the air, killed on the ground) and the operator an event. The first few are
        reported with their message, then every hundredth."""
        self.tick_errors += 1
        self._tick_fault = True
        self.commands = (0.0, 0.0, 0.0, 0.0)
        if self.tick_errors <= 3 or self.tick_errors % 100 == 0:
            self.sup.events.append((t, "error", f"control tick failed ({type(err).__name__}: {str(err)[:200]}); "
                                                f"{self.tick_errors} so far"))
        try:
            self._update_mode(t)
        except Exception:  # noqa: BLE001 - even the failsafe failed: stop the motors
            self._stop_motors()

    def _log_tick(self, msg, out, ref) -> None:
        est = self.est
        f_f = self.ctrl.f_f or (0.0, 0.0, 0.0, 0.0)
        try:
            self.onboard.write((msg.t, self._mode_index[self.sup.mode], *est.p, *est.v, *est.q, *msg.gyro,
                                *msg.accel, *out.omega_dot_f, *f_f, *out.tau_f, *out.residual, *out.aero_accel,
                                *out.thrust, *out.commands, *ref.position, self.voltage))
        except (OSError, ValueError):
            self.onboard.close()  # a full disk ends the log, never the flight
            self.onboard = None

    def _safe_publish(self, t: float) -> None:
        """Publishing must never stop the control loop: a failure is counted and reported once."""
        try:
            self._publish(t)
        except Exception as err:  # noqa: BLE001
            self.publish_errors += 1
            if self.publish_errors == 1:
                print(f"xwing flight: publishing failed ({err}); flying on", flush=True)

    def _publish(self, t: float) -> None:
        nx = self._next
        est = self.est
        bus = self.bus
        if t >= nx["state"]:
            nx["state"] = t + 0.01
            ref = self.ref_traj.reference(self.fc_now - self.ref_t0) if self.ref_traj else None
            if ref is not None and not all(map(math.isfinite, (*ref.position, *ref.velocity, ref.yaw))):
                ref = None  # a broken reference is the supervisor's business; the wire carries finite numbers
            rp = ref.position if ref else tuple(est.p)
            bus.publish(self.keys["state"], S.encode(S.State(
                **self._common(), position=tuple(est.p), velocity=tuple(est.v), q_wxyz=tuple(est.q),
                omega_body=tuple(est.w), ref_position=rp, ref_velocity=ref.velocity if ref else (0.0, 0.0, 0.0),
                ref_yaw=ref.yaw if ref else 0.0, position_error=math.dist(rp, est.p), mode=self.sup.mode.value,
                traj_time=(self.fc_now - self.ref_t0) if ref else None)))
        if t >= nx["tel"]:
            nx["tel"] = t + 0.02
            o = self.last_out if (self.last_out is not None and self.last_out.valid) else None
            if t >= nx["loop"]:  # sorting 2500 tick times costs ~0.2 ms: twice a second is enough
                nx["loop"] = t + 0.5
                pt = sorted(self.proc_times) or [0.0]
                self._loop_pct = (1e3 * pt[len(pt) // 2], 1e3 * pt[min(len(pt) - 1, int(0.99 * len(pt)))])
            bus.publish(self.keys["telemetry"], S.encode(S.Telemetry(
                **self._common(), motor_command=self.commands, motor_rpm=tuple(k * 1000 for k in self.krpm),
                motor_thrust=o.thrust if o else (0.0,) * 4, saturated=o.saturated if o else (False,) * 4,
                battery_voltage=self.voltage, battery_current=self.current, power=self.voltage * self.current,
                energy=self.energy, aero_accel=o.aero_accel if o else (0.0,) * 3,
                indi_residual=o.residual if o else (0.0,) * 3,
                # The share of the weight the air carries, from the controller's aero estimate (6.3): on the
                # real vehicle as in the sim, no wing model needed (it includes the small body-drag part).
                wing_lift_share=o.aero_accel[2] / GRAVITY if o and o.aero_active else None,
                loop_p50_ms=self._loop_pct[0], loop_p99_ms=self._loop_pct[1], imu_missed=self.imu_missed,
                imu_received=self.imu_received)))
        # Events first: the event that explains a change of mode leaves before the status that shows it.
        with self.lock:
            if t >= nx["status"]:
                self._report_refused(t)
            events = self.sup.drain_events()
        for _ev_t, kind, text in events:
            bus.publish(self.keys["events"], reliable=True, payload=S.encode(S.Event(
                **self._common(), level=EVENT_LEVELS.get(kind, "info"), topic=kind,
                text=text)))
        status_key = (self.sup.mode, tuple(sorted(self.sup.latched)))
        if t >= nx["status"] or status_key != self._last_status:
            nx["status"] = t + 0.2
            self._last_status = status_key
            with self.lock:
                fails = self.sup.arming_failures(t, self._inputs(t)) if self.sup.mode == Mode.DISARMED else []
            age = lambda s: None if s is None else t - s  # noqa: E731
            bus.publish(self.keys["status"], reliable=True, payload=S.encode(S.Status(
                **self._common(), mode=self.sup.mode.value, armed=self.sup.mode not in (Mode.DISARMED, Mode.KILLED),
                arming_failures=fails, latched=sorted(self.sup.latched), fc_link_age=age(self.fc_hb_t),
                imu_age=age(self.imu_t),
                mocap_age=age(self.mocap_t), gcs_age=age(self.gcs_t), airframe=self.af.name,
                controller=self.ctrl.p.variant,
                trajectory=self.trajectory.metadata.get("name") if self.trajectory else None,
                tick_overruns=self.tick_overruns, tick_worst_ms=1e3 * self.tick_worst, tick_errors=self.tick_errors,
                imu_backlog=self.imu_backlog, bus_auth=bus.auth is not None, bus_refused=self._bus_refused())))
        if t >= nx["hb"]:
            nx["hb"] = t + 1.0
            self.link.send(self.codec.heartbeat(self.sup.mode not in (Mode.DISARMED, Mode.KILLED)))

    def run(self, duration: float | None = None) -> None:
        sock = self.link.sock
        self.link.send(self.codec.heartbeat(False))
        end = None if duration is None else self.now() + duration
        last_energy_t = self.now()
        while self.running and (end is None or self.now() < end):
            ready, _, _ = select.select([sock], [], [], 0.01)
            if not ready:
                # No FC traffic: keep the supervisor ticking (FC link loss) and the status flowing.
                t = self.now()
                with self.lock:
                    try:
                        self._supervise(t)
                    except Exception as err:  # noqa: BLE001 - as in a control tick
                        self._tick_failed(err, t)
                self._safe_publish(t)
                continue
            msgs = [m for pkt in self.link.recv_all() for m in self.codec.feed(pkt)]
            last_imu = max((i for i, m in enumerate(msgs) if isinstance(m, ImuMsg)), default=-1)
            for i, msg in enumerate(msgs):
                if isinstance(msg, ImuMsg):
                    self._on_imu(msg, newest=i == last_imu)
                elif isinstance(msg, EscMsg):
                    self.krpm = tuple(r * 1e-3 for r in msg.rpm)
                    self.voltage, self.current = msg.voltage, msg.current
                    self.rpm_t = self.now()
                    now = self.rpm_t
                    self.energy += self.voltage * self.current * (now - last_energy_t)
                    last_energy_t = now
                elif isinstance(msg, HeartbeatMsg):
                    self.fc_hb_t = self.now()
                    self._on_fc_armed(msg.armed)
                elif isinstance(msg, BatteryMsg):
                    if self.voltage <= 0.0:
                        self.voltage = msg.voltage
        self._planner.shutdown(wait=False, cancel_futures=True)
        self.link.close()
        if self.onboard is not None:
            self.onboard.close()

