"""The flight-controller emulator: the simulator's side of the MAVLink contract (docs/fc-contract.md).

It arms and disarms on COMMAND_LONG, answers every COMMAND_LONG with a COMMAND_ACK (MAV_RESULT_UNSUPPORTED for what
it does not do), honours REQUEST_MESSAGE and SET_MESSAGE_INTERVAL for its streams, takes SET_ACTUATOR_CONTROL_TARGET
motor commands and, when none arrived for ``command_timeout`` (100 ms) while armed, flies its own failsafe
(sim/fc_failsafe.py: level, heading held, descend, disarm on the ground; HEARTBEAT system_status CRITICAL
meanwhile). The flight process's commands take over again if they come back from the same link within
``resume_window`` (1 s: a stalled loop); after that, or from another link (a restarted flight process), they are
ignored until the FC has landed and disarmed or is told to disarm. Without a failsafe factory the motors stop at the
timeout (the contract's minimum). It produces the FC's streams from the plant: HIGHRES_IMU at 500 Hz (the mean of
the plant's 1 kHz samples since the last one), ESC_TELEMETRY_1_TO_4 at 500 Hz, BATTERY_STATUS at 10 Hz, HEARTBEAT at
1 Hz on the wall clock (and at once when the armed state or the failsafe changes). Time is an argument (plant time
for the streams and the command timeout, the wall clock for the heartbeat, which the flight process checks against
the wall clock); the caller owns the socket.
"""

from __future__ import annotations

import math

from flight.mavlink_bridge import ArmCmdMsg, CommandMsg, MavCodec, MotorCmdMsg
from flight.mavlink_wire import DEFS, mavlink

COMMAND_TIMEOUT = 0.1
"""The FC's failsafe takes over when no motor command arrived for this long [s] (the contract's 100 ms)."""
RESUME_WINDOW = 1.0
"""Commands from the same link within this long after the timeout end the failsafe [s] (PX4's COM_OF_LOSS_T
default: the time an offboard link may be lost before its loss action is final)."""
STREAMS = {DEFS["HIGHRES_IMU"].id: "imu", DEFS["ESC_TELEMETRY_1_TO_4"].id: "esc",
           DEFS["BATTERY_STATUS"].id: "bat", DEFS["HEARTBEAT"].id: "hb"}
"""The FC's messages by MAVLink id: what REQUEST_MESSAGE and SET_MESSAGE_INTERVAL may name."""
DEFAULT_PERIOD = {"imu": 1.0 / 500.0, "esc": 1.0 / 500.0, "bat": 0.1, "hb": 1.0}
"""Each stream's period by default [s]."""
MIN_PERIOD = 0.001
"""SET_MESSAGE_INTERVAL's shortest period [s]: the plant's step (nothing is sampled faster)."""
MAX_PERIOD = 60.0


class FcEmulator:
    def __init__(self, codec: MavCodec, imu_rate: float = 500.0, esc_rate: float = 500.0,
                 command_timeout: float = COMMAND_TIMEOUT, failsafe=None, resume_window: float = RESUME_WINDOW):
        """``failsafe(q_wxyz, last_commands, voltage)``: a new :class:`sim.fc_failsafe.FcDescend` (None: the
        motors stop at the timeout)."""
        self.codec = codec
        self.armed = False
        self.commands = (0.0, 0.0, 0.0, 0.0)
        self.last_command_t = -math.inf
        self.command_timeout = command_timeout
        self.failsafe_factory = failsafe
        self.resume_window = resume_window
        self.descend = None
        """The failsafe flying now (an FcDescend), or None."""
        self._descend_t = self._descend_last = 0.0
        """When the failsafe took over, and its last step [s, plant time]."""
        self._command_peer = None
        """Where the newest motor command came from; the failsafe resumes only that link's."""
        self._lost_peer = None
        self.period: dict[str, float | None] = {**DEFAULT_PERIOD, "imu": 1.0 / imu_rate, "esc": 1.0 / esc_rate}
        """Each stream's period [s] (None: off, by SET_MESSAGE_INTERVAL -1)."""
        self._defaults = dict(self.period)
        self._next = {"imu": 0.0, "esc": 0.0, "bat": 0.0}
        self._requested: set[str] = set()
        """Streams asked for once by REQUEST_MESSAGE, sent with the next sample."""
        self._next_heartbeat = -math.inf
        """Wall-clock time of the next heartbeat [s]."""
        self._acc = [0.0] * 6
        self._n = 0
        self.timeouts = 0
        """How many times the command timeout stopped the motors."""
        self.link_lost = False
        """Fault: drop everything in both directions."""
        self._timed_out = False

    def receive(self, data: bytes, now: float, peer=None) -> list[bytes]:
        """Handle bytes from the flight process (``peer``: the address they came from); returns replies (acks)."""
        if self.link_lost:
            return []
        out = []
        for msg in self.codec.feed(data):
            if isinstance(msg, MotorCmdMsg):
                if not all(math.isfinite(c) for c in msg.controls):
                    continue
                if self.descend is not None:
                    if peer != self._lost_peer or now - self._descend_t > self.resume_window:
                        continue  # another link, or too late: the failsafe flies on
                    self._end_failsafe(None)  # the same link back in time: a stall, not a loss
                self.commands = tuple(min(1.0, max(0.0, c)) for c in msg.controls)
                self.last_command_t = now
                self._command_peer = peer
            elif isinstance(msg, ArmCmdMsg):
                if msg.arm and self.descend is not None:
                    out.append(self.codec.ack(400, False))  # not while its own failsafe flies
                    continue
                if msg.arm != self.armed:
                    self.heartbeat_now()  # tell the peer the new state now, not within a second
                self.armed = msg.arm
                if not msg.arm:
                    self.commands = (0.0, 0.0, 0.0, 0.0)
                    self._end_failsafe(None)
                out.append(self.codec.ack(400, True))
            elif isinstance(msg, CommandMsg):
                out.append(self.codec.ack(msg.command, False, self._command(msg)))
        return out

    def _command(self, msg: CommandMsg) -> int:
        """What the FC does with a COMMAND_LONG other than arm/disarm: its MAV_RESULT."""
        if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            stream = STREAMS.get(int(msg.params[0])) if math.isfinite(msg.params[0]) else None
            if stream is None:
                return mavlink.MAV_RESULT_UNSUPPORTED
            if stream == "hb":
                self.heartbeat_now()
            else:
                self._requested.add(stream)
            return mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            p0, p1 = msg.params[0], msg.params[1]
            stream = STREAMS.get(int(p0)) if math.isfinite(p0) else None
            if stream is None:
                return mavlink.MAV_RESULT_UNSUPPORTED
            if not math.isfinite(p1) or (p1 > 0 and not MIN_PERIOD <= p1 * 1e-6 <= MAX_PERIOD) or -1 < p1 < 0 \
                    or p1 < -1:
                return mavlink.MAV_RESULT_DENIED
            if stream == "hb" and p1 == -1:
                return mavlink.MAV_RESULT_DENIED  # the heartbeat is the link's liveness: never off
            self.period[stream] = None if p1 == -1 else self._defaults[stream] if p1 == 0 else p1 * 1e-6
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def heartbeat(self, wall: float) -> bytes | None:
        """The 1 Hz HEARTBEAT when due at wall-clock time ``wall`` [s] (a slowed plant must not starve it)."""
        if self.link_lost or wall < self._next_heartbeat:
            return None
        self._next_heartbeat = wall + (self.period["hb"] or 1.0)
        return self.codec.heartbeat(self.armed, onboard=False, failsafe=self.descend is not None)

    def heartbeat_now(self) -> None:
        """The next :meth:`heartbeat` call sends one, whatever the period."""
        self._next_heartbeat = -math.inf

    def _end_failsafe(self, how: str | None) -> None:
        """``how``: 'landed' or 'upset' (the FC disarms), None (disarmed already, or resumed)."""
        if self.descend is None:
            return
        self.descend = None
        self.heartbeat_now()  # the new state at once
        if how is not None:
            self.armed = False
            self.commands = (0.0, 0.0, 0.0, 0.0)

    def motor_output(self, now: float, plant=None) -> tuple[tuple[float, float, float, float], bool]:
        """(commands, spinning) for the plant at ``now``: the flight process's while fresh; after the timeout
        the failsafe's (with a factory and the ``plant`` to read), else zero and stopped; zero when disarmed."""
        if self.descend is not None:
            if not self.armed:
                self._end_failsafe(None)
            else:
                u = self.descend.step(max(0.0, now - self._descend_last), plant.q, plant.w, plant.v[2],
                                      plant.battery.voltage)
                self._descend_last = now
                if self.descend.done:
                    self._end_failsafe(self.descend.done)
                    return (0.0, 0.0, 0.0, 0.0), False
                return u, True
        fresh = (now - self.last_command_t) <= self.command_timeout
        if self.armed and not fresh and not self._timed_out and self.last_command_t > -math.inf:
            self.timeouts += 1
            self._timed_out = True
            if self.failsafe_factory is not None and plant is not None:
                self.descend = self.failsafe_factory(tuple(plant.q), self.commands, plant.battery.voltage)
                self._descend_t = self._descend_last = now
                self._lost_peer = self._command_peer
                self.heartbeat_now()
                return self.motor_output(now, plant)
        if fresh:
            self._timed_out = False
        if self.armed and fresh:
            return self.commands, True
        return (0.0, 0.0, 0.0, 0.0), False

    def sample(self, plant, now: float) -> list[bytes]:
        """After each plant step: accumulate the IMU and emit whatever stream is due."""
        imu = plant.sensors.imu
        a, g = imu.accel, imu.gyro
        acc = self._acc
        acc[0] += a[0]
        acc[1] += a[1]
        acc[2] += a[2]
        acc[3] += g[0]
        acc[4] += g[1]
        acc[5] += g[2]
        self._n += 1
        if self.link_lost:
            return []
        out = []
        due = self._due(now)
        c = self.codec
        if "imu" in due:
            k = 1.0 / self._n
            out.append(c.imu(now, (acc[0] * k, acc[1] * k, acc[2] * k), (acc[3] * k, acc[4] * k, acc[5] * k)))
            self._acc = [0.0] * 6
            self._n = 0
        if "esc" in due and plant.sensors.esc is not None:
            e = plant.sensors.esc
            out.append(c.esc(e.rpm, e.voltage, e.current))
        if "bat" in due:
            b = plant.battery
            out.append(c.battery(b.voltage, b.current, b.soc))
        return out

    def _due(self, now: float) -> set[str] | tuple[str, ...]:
        """The streams to send after the step at ``now``: their period came (each on its own grid), or a
        REQUEST_MESSAGE asked for one."""
        nx, period = self._next, self.period
        due = ()
        for stream in ("imu", "esc", "bat"):
            p = period[stream]
            if p is not None and now + 1e-9 >= nx[stream]:
                nx[stream] = max(nx[stream] + p, now + 0.5 * p)  # a longer period set meanwhile: no burst
                due = (*due, stream)
        if self._requested:
            due = set(due) | self._requested
            self._requested = set()
        return due
