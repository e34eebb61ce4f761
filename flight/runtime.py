"""``xwing flight``: the onboard process, the I/O shell around the autopilot (flight/autopilot.py). Each IMU
sample from the FC drives the autopilot's tick (estimator -> supervisor -> reference -> controller -> motor
command); Zenoh carries mocap in and state, telemetry, status and events out, and answers commands under
``xwing/<vehicle>/cmd/<verb>``.

Threads: the main loop owns the autopilot; Zenoh callbacks (mocap, gcs heartbeat, commands) decode and
validate, then hand the loop a closure through the autopilot's inbox, which it runs at its next tick.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

from flight import schemas as S
from flight.airframe import GRAVITY, Airframe
from flight.autopilot import Autopilot, Reply, Tick
from flight.bus import Bus
from flight.control.controller import Controller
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
from flight.mavlink_wire import DEFS, mavlink
from flight.onboard_log import OnboardLog
from flight.supervisor import Mode
from flight.traj.trajectory import Trajectory, TrajectoryFormatError

IMU_PERIOD = 0.002
TICK_BUDGET = IMU_PERIOD
"""A control tick that takes longer than one IMU period is an overrun (counted, worst kept, in the status)."""
STATE_PERIOD = 0.01
"""State on the bus at 100 Hz (docs/logs.md) [s]."""
TELEMETRY_PERIOD = 0.02
"""Telemetry at 50 Hz [s]."""
HEARTBEAT_PERIOD, HEARTBEAT_PERIOD_SILENT = 1.0, 0.1
"""The heartbeat to the FC [s]: 1 Hz, 10 Hz while no IMU sample came for 0.2 s (a restarted FC hears it soon)."""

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
        # Planning (takeoff, brake, landing) never runs in the control loop's thread: it can take longer than
        # the FC's 100 ms command timeout on a slow or busy computer. The loop flies what it has meanwhile.
        self._planner = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reference")
        self.ap = Autopilot(airframe, controller_params(variant=controller), geofence=geofence,
                            builder=self._planner)
        self.onboard = OnboardLog(log_dir, vehicle, {"airframe": airframe.name, "controller": controller}) \
            if log_dir else None
        self._mode_index = {m: float(i) for i, m in enumerate(Mode)}
        self.lock = threading.RLock()
        """Held by the control loop's thread (a command runs inside a tick); the callbacks never take it."""
        self.running = True
        self.seq = 0
        self.t0 = time.monotonic()
        # Loop statistics.
        self.proc_times: deque = deque(maxlen=2500)
        self.tick_overruns = 0
        self.tick_worst = 0.0
        """Longest control tick since start [s]."""
        self.imu_backlog = 0
        """IMU samples integrated but not controlled: the loop was behind and flew the newest one instead."""
        self.imu_received = 0
        self.imu_missed = 0
        self.last_fc_t = None
        self.energy = 0.0
        self.publish_errors = 0
        self._last_status = None
        self._next = {"state": 0.0, "tel": 0.0, "status": 0.0, "loop": 0.0}
        self._hb_sent = -math.inf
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
    # They run on Zenoh's threads and never touch the autopilot: they decode and validate there (a trajectory
    # can take longer to parse than a tick), then hand the control loop a closure through the autopilot's inbox,
    # which the loop runs at its next tick. No lock is shared with the loop, so a busy loop cannot starve them (a
    # heartbeat waiting on the lock once looked like a lost gcs) nor they the loop.
    def _on_mocap(self, _key, payload):
        m = S.decode(S.Mocap, payload, "mocap")
        arrived = self.now()
        self.ap.inbox.append(lambda: self.ap.mocap(arrived, m.t_capture, m.position, m.q_wxyz))

    def _on_gcs(self, _key, payload):
        S.decode(S.Heartbeat, payload, "heartbeat")
        self.ap.gcs_heartbeat(self.now())  # one float stored: the supervisor reads it at its next tick

    def _reply(self, verb: str, accepted: bool, reason: str, failing=()) -> bytes:
        return S.CommandReply(verb=verb, accepted=accepted, reason=reason, mode=self.ap.mode.value,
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
            self.ap.sup.events.append((t, "security", f"refused {n - self._refused_reported} message(s) not "
                                                      f"sealed with the bus key ({n} since start: {reasons})"))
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
        args = req.typed_args()  # S.LoadArgs, S.ParamsArgs: the request's validation already checked them
        if isinstance(args, S.LoadArgs):
            try:
                prepared = Trajectory.from_dict(args.trajectory, "load")
            except TrajectoryFormatError as err:
                return self._reply(verb, False, str(err))
        elif isinstance(args, S.ParamsArgs):
            prepared = self._prepare_params(args)
            if isinstance(prepared, bytes):
                return prepared
        return self._in_loop(verb, lambda: self._execute(verb, prepared))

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

        self.ap.inbox.append(job)
        if not done.wait(timeout):
            if gate.acquire(blocking=False):
                return self._reply(verb, False, f"the control loop did not take '{verb}' within {timeout:g} s; "
                                                "not applied")
            done.wait()  # the loop took it just now: its answer is a moment away
        return box[0]

    def _execute(self, verb: str, prepared) -> bytes:
        """A command, in the control loop (``prepared``: what the callback already parsed and validated)."""
        with self.lock:
            if verb == "params":
                r: Reply = self.ap.set_params(*prepared)
            else:
                r = self.ap.command(self.now(), verb, prepared)
            self._effects()
            return self._reply(verb, r.accepted, r.reason, r.failing)

    def _prepare_params(self, args: S.ParamsArgs):
        """Controller and supervisor parameters validated together (beside the loop): (controller, supervisor
        params, changed names), or the refusal as reply bytes."""
        from flight.control.params import ControllerParamsError
        from flight.supervisor import SupervisorParams

        try:
            cp = controller_params(**{**self.ap.ctrl.p.model_dump(), **args.controller})
            sp = SupervisorParams(**{**self.ap.sup.params.model_dump(), **args.supervisor})
            ctrl = Controller(self.af, cp)
        except (ControllerParamsError, ValueError) as err:
            return self._reply("params", False, str(err).splitlines()[0][:400])
        changed = [f"controller.{k}" for k in args.controller] + [f"supervisor.{k}" for k in args.supervisor]
        return ctrl, sp, changed

    def _effects(self) -> None:
        """What the autopilot asked for: the FC's arm or disarm first (a disarm goes before anything else), then
        the onboard log, one file per flight, arm to disarm."""
        ap = self.ap
        for arm in ap.fc_requests:
            self.link.send(self.codec.arm(arm))
        ap.fc_requests.clear()
        for before, mode in ap.transitions:
            if self.onboard is None:
                continue
            if before == Mode.DISARMED:
                self.onboard.open()
            elif mode in (Mode.DISARMED, Mode.KILLED):
                self.onboard.close()
        ap.transitions.clear()

    # ---- the loop -------------------------------------------------------------------------------
    def _common(self) -> dict:
        self.seq += 1
        return {"vehicle": self.vehicle, "seq": self.seq, "t": self.now(), "wall": time.time()}

    def _on_imu(self, msg: ImuMsg, newest: bool = True) -> None:
        """One IMU sample (``newest`` False: one the loop fell behind on; see ``Autopilot.imu``)."""
        t0 = time.perf_counter()
        t = self.now()
        self.imu_received += 1
        if self.last_fc_t is not None:
            gap = msg.t - self.last_fc_t
            if gap > 1.5 * IMU_PERIOD:
                self.imu_missed += int(round(gap / IMU_PERIOD)) - 1
        self.last_fc_t = msg.t
        with self.lock:
            tick = self.ap.imu(t, msg.t, msg.gyro, msg.accel, newest)
            try:
                self._effects()
                self._send_tick(msg, tick)
            except Exception as err:  # noqa: BLE001 - as a failed tick: it lands or kills, the loop flies on
                self.ap.fail(err, t)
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

    def _send_tick(self, msg: ImuMsg, tick: Tick) -> None:
        if tick.out is not None and self.onboard is not None:
            self._log_tick(msg, tick.out, tick.ref)
        if tick.commands is not None:
            self.link.send(self.codec.motors(msg.t, tick.commands))

    def _log_tick(self, msg, out, ref) -> None:
        ap = self.ap
        est = ap.est
        f_f = ap.ctrl.f_f or (0.0, 0.0, 0.0, 0.0)
        try:
            self.onboard.write((msg.t, self._mode_index[ap.sup.mode], *est.p, *est.v, *est.q, *msg.gyro,
                                *msg.accel, *out.omega_dot_f, *f_f, *out.tau_f, *out.residual, *out.aero_accel,
                                *out.thrust, *out.commands, *ref.position, ap.voltage))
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

    def _due(self, name: str, t: float, period: float) -> bool:
        """True once per ``period`` on a fixed grid: the next slot is a period after the last one, not after the
        tick that served it (with 2 ms ticks, "now + period" published state at 89 Hz, not 100). A loop that fell
        more than a period behind starts a new grid rather than bursting to catch up."""
        slot = self._next[name]
        if t < slot:
            return False
        self._next[name] = slot + period if t - slot < period else t + period
        return True

    def _publish(self, t: float) -> None:
        nx = self._next
        ap = self.ap
        est = ap.est
        bus = self.bus
        if self._due("state", t, STATE_PERIOD):
            ref = ap.reference_now()
            if ref is not None and not all(map(math.isfinite, (*ref.position, *ref.velocity, ref.yaw))):
                ref = None  # a broken reference is the supervisor's business; the wire carries finite numbers
            rp = ref.position if ref else tuple(est.p)
            bus.publish(self.keys["state"], S.encode(S.State(
                **self._common(), position=tuple(est.p), velocity=tuple(est.v), q_wxyz=tuple(est.q),
                omega_body=tuple(est.w), ref_position=rp, ref_velocity=ref.velocity if ref else (0.0, 0.0, 0.0),
                ref_yaw=ref.yaw if ref else 0.0, position_error=math.dist(rp, est.p), mode=ap.mode.value,
                traj_time=(ap.fc_now - ap.ref_t0) if ref else None)))
        if self._due("tel", t, TELEMETRY_PERIOD):
            o = ap.last_out if (ap.last_out is not None and ap.last_out.valid) else None
            if t >= nx["loop"]:  # sorting 2500 tick times costs ~0.2 ms: twice a second is enough
                nx["loop"] = t + 0.5
                pt = sorted(self.proc_times) or [0.0]
                self._loop_pct = (1e3 * pt[len(pt) // 2], 1e3 * pt[min(len(pt) - 1, int(0.99 * len(pt)))])
            bus.publish(self.keys["telemetry"], S.encode(S.Telemetry(
                **self._common(), motor_command=ap.commands, motor_rpm=tuple(k * 1000 for k in ap.krpm),
                motor_thrust=o.thrust if o else (0.0,) * 4, saturated=o.saturated if o else (False,) * 4,
                battery_voltage=ap.voltage, battery_current=ap.current, power=ap.voltage * ap.current,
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
            events = ap.sup.drain_events()
        for _ev_t, kind, text in events:
            bus.publish(self.keys["events"], reliable=True, payload=S.encode(S.Event(
                **self._common(), level=EVENT_LEVELS.get(kind, "info"), topic=kind,
                text=text)))
        status_key = (ap.mode, tuple(sorted(ap.sup.latched)))
        if t >= nx["status"] or status_key != self._last_status:
            nx["status"] = t + 0.2
            self._last_status = status_key
            with self.lock:
                fails = ap.arming_failures(t)
            age = lambda s: None if s is None else t - s  # noqa: E731
            bus.publish(self.keys["status"], reliable=True, payload=S.encode(S.Status(
                **self._common(), mode=ap.mode.value, armed=ap.armed,
                arming_failures=fails, latched=sorted(ap.sup.latched), fc_link_age=age(ap.fc_hb_t),
                imu_age=age(ap.imu_t),
                mocap_age=age(ap.mocap_t), gcs_age=age(ap.gcs_t), airframe=self.af.name,
                controller=ap.ctrl.p.variant,
                trajectory=ap.trajectory.metadata.get("name") if ap.trajectory else None,
                tick_overruns=self.tick_overruns, tick_worst_ms=1e3 * self.tick_worst, tick_errors=ap.tick_errors,
                imu_backlog=self.imu_backlog, bus_auth=bus.auth is not None, bus_refused=self._bus_refused())))
        # 1 Hz, but 10 Hz while the FC is silent: a restarted FC answers the peers it hears, so it hears this
        # process within 0.1 s of its start, not within a second.
        silent = ap.imu_t is None or t - ap.imu_t > 0.2
        if t - self._hb_sent >= (HEARTBEAT_PERIOD_SILENT if silent else HEARTBEAT_PERIOD):
            self._hb_sent = t
            self.link.send(self.codec.heartbeat(ap.armed))

    def run(self, duration: float | None = None) -> None:
        sock = self.link.sock
        ap = self.ap
        self.link.send(self.codec.heartbeat(False))
        # The FC's heartbeat at once (its armed state, its failsafe), not within its 1 s period.
        self.link.send(self.codec.command(mavlink.MAV_CMD_REQUEST_MESSAGE, DEFS["HEARTBEAT"].id))
        end = None if duration is None else self.now() + duration
        last_energy_t = self.now()
        while self.running and (end is None or self.now() < end):
            ready, _, _ = select.select([sock], [], [], 0.01)
            if not ready:
                # No FC traffic: keep the supervisor ticking (FC link loss) and the status flowing.
                t = self.now()
                with self.lock:
                    ap.idle(t)
                    self._effects()
                self._safe_publish(t)
                continue
            msgs = [m for pkt in self.link.recv_all() for m in self.codec.feed(pkt)]
            last_imu = max((i for i, m in enumerate(msgs) if isinstance(m, ImuMsg)), default=-1)
            for i, msg in enumerate(msgs):
                if isinstance(msg, ImuMsg):
                    self._on_imu(msg, newest=i == last_imu)
                elif isinstance(msg, EscMsg):
                    now = self.now()
                    ap.esc(now, msg.rpm, msg.voltage, msg.current)
                    self.energy += ap.voltage * ap.current * (now - last_energy_t)
                    last_energy_t = now
                elif isinstance(msg, HeartbeatMsg):
                    with self.lock:
                        ap.fc_heartbeat(self.now(), msg.armed, msg.failsafe)
                        self._effects()
                elif isinstance(msg, BatteryMsg):
                    ap.battery(msg.voltage)
        self._planner.shutdown(wait=False, cancel_futures=True)
        self.link.close()
        if self.onboard is not None:
            self.onboard.close()
