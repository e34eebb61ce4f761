"""``xwing sim``: the plant in real time, playing the flight controller over MAVLink/UDP.

Every 2 ms of wall clock the loop advances the 1 kHz plant two steps with the FC emulator's motor output,
sends the FC's streams to the flight process, publishes mocap poses (200 Hz) and ground truth (100 Hz) on
Zenoh, and applies sim-control requests (wind, gusts, faults) from its queryable.
"""

from __future__ import annotations

import math
import select
import threading
import time

from flight import schemas as S
from flight.airframe import RHO_AIR, Airframe
from flight.bus import Bus
from flight.mavlink_bridge import FC_COMPONENT_ID, FC_SYSTEM_ID, MavCodec, UdpLink
from flight.rotation import quat_from_euler, quat_yaw
from sim.fc_emulator import FcEmulator
from sim.fc_failsafe import FcDescend
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.wind import Gust, Wind, WindParams


def tilted(q_wxyz, roll: float, pitch: float):
    """The attitude with the heading of ``q_wxyz`` and this roll (right wing down positive) and pitch (nose up
    positive) [rad]: body FLU's pitch about its y axis (left) is nose down, so nose up is its negative."""
    return quat_from_euler(roll, -pitch, quat_yaw(*q_wxyz))


def _reply(accepted: bool, reason: str) -> bytes:
    return S.CommandReply(verb="sim/control", accepted=accepted, reason=reason, mode="sim").model_dump_json().encode()


CATCH_UP_LIMIT = 0.006
"""Largest lag behind the wall clock the loop makes up by stepping without sleeping [s]."""
SYNC_WAIT = 0.010
"""Armed, with no new motor command for a period, the loop waits this long for one with the plant paused [s]:
on a host too slow or too busy for the flight process to answer every 2 ms, the simulated vehicle waits for its
controller (as lockstep does) instead of flying on the stale command (which, repeated, drove INDI into a
roll/pitch limit cycle). A dead flight process still meets the FC's 100 ms timeout, in plant time, after
~0.5 s of wall clock. The real-time factor in the truth stream shows what it cost."""


class SimProcess:
    def __init__(self, airframe: Airframe, vehicle: str, fc_bind: tuple[str, int], bus: Bus, seed: int = 0,
                 noise: bool = True, signing_key: bytes | None = None, start=(0.0, 0.0), battery_soc: float = 1.0,
                 sync_wait: float = SYNC_WAIT, air_density: float = RHO_AIR):
        self.vehicle = vehicle
        cfg = PlantConfig(seed=seed, sensors=SensorParams() if noise else SensorParams(noise=False),
                          battery_soc=battery_soc, air_density=air_density)
        self.plant = Plant(airframe, cfg)
        p = self.plant
        p.set_state(position=(start[0], start[1], p.rest_height))
        self.link = UdpLink(fc_bind)
        self.fc = FcEmulator(MavCodec(FC_SYSTEM_ID, FC_COMPONENT_ID, signing_key),
                             failsafe=lambda q, last, volts: FcDescend(airframe, q, last, volts))
        self.bus = bus
        self.lock = threading.Lock()
        self.running = True
        self.seq = 0
        self.overruns = 0
        self.control_ticks = 0
        """Inner-loop periods (2 ms) run while armed."""
        self.stale_ticks = 0
        """... of which no new motor command had arrived since the previous period: a missed control tick."""
        self.applied = (0.0, 0.0, 0.0, 0.0)
        self.sync_wait = sync_wait
        self.sync_waits = 0
        """Periods the plant waited for a late motor command."""
        self.keys = {k: S.key(vehicle, k) for k in ("mocap", "truth", "events")}
        # Only the bus key's holders change the simulated world (wind, faults, link loss): the rest is refused.
        bus.serve(S.key(vehicle, "sim/control"), self._control,
                  refuse=lambda _k, why: _reply(False, f"not from the gcs: {why}"))
        self._refused_reported = 0
        self._held: tuple[tuple[float, float, float, float], float] | None = None
        """(attitude, until plant time) of a forced attitude in progress (sim control ``flip`` or ``attitude``)."""

    def _hold_attitude(self) -> None:
        """The vehicle held at a forced attitude (upside down as if caught, or tilted for an instrument check)
        until the time asked for."""
        q, until = self._held
        if self.plant.t >= until:
            self._held = None
            self.plant.held_q = None
            return
        self.plant.held_q = list(q)
        self.plant.set_state(q_wxyz=q, omega_body=(0.0, 0.0, 0.0))

    def _report_refused(self) -> None:
        """An event when sim control queries were refused since the last report (checked once a second)."""
        auth = self.bus.auth
        n = sum(auth.refused.values()) if auth is not None else 0
        if n > self._refused_reported:
            self.bus.publish(self.keys["events"], reliable=True, payload=S.encode(S.Event(
                **self._msg_common(), level="warning", topic="security",
                text=f"sim: refused {n - self._refused_reported} sim control message(s) not sealed with the bus key "
                     f"({n} since start)")))
            self._refused_reported = n

    # ---- sim control (Zenoh thread) -------------------------------------------------------------
    def _control(self, _key: str, payload: bytes) -> bytes:
        try:
            req = S.decode(S.SimControl, payload, "sim/control")
            if req.motor_loss is not None and not (1 <= req.motor_loss[0] <= 4 and 0 <= req.motor_loss[1] <= 1):
                raise S.SchemaError("sim/control: field 'motor_loss': motor 1..4 and share 0..1")
        except S.SchemaError as err:
            return _reply(False, str(err))
        with self.lock:
            p = self.plant
            now = p.t
            if req.wind is not None or req.turbulence is not None:
                old = p.wind.params
                params = WindParams(constant=req.wind if req.wind is not None else tuple(p.wind.constant),
                                    turbulence=req.turbulence if req.turbulence is not None else old.turbulence,
                                    turbulence_time=old.turbulence_time)
                w = Wind(params, seed=self.seq + 17)
                for g in p.wind.gusts:
                    w.add_gust(g)
                p.wind = w
            if req.gust is not None:
                d, gx, gy, gz = req.gust
                p.wind.add_gust(Gust(now, d, (gx, gy, gz)))
            if req.gust_step is not None:
                p.wind.add_gust(Gust(now, 3600.0, tuple(req.gust_step), shape="step"))
            if req.mocap_lost is not None:
                p.sensors.mocap_lost = req.mocap_lost
            if req.mocap_offset is not None:
                p.sensors.mocap_offset = tuple(req.mocap_offset)
            if req.motor_loss is not None:
                p.rotors.thrust_loss[req.motor_loss[0] - 1] = req.motor_loss[1]
            if req.link_lost is not None:
                self.fc.link_lost = req.link_lost
            if req.battery_drain is not None:
                p.battery.drain_extra = req.battery_drain
            if req.flip is not None:
                qw, qx, qy, qz = p.q  # q (x) (0, 1, 0, 0): half a turn about body x
                self._held = ((-qx, qw, qz, -qy), now + req.flip)
            if req.attitude is not None:
                roll, pitch, seconds = req.attitude
                self._held = (tilted(p.q, math.radians(roll), math.radians(pitch)), now + seconds)
        return _reply(True, "applied")

    # ---- the loop -------------------------------------------------------------------------------
    def _msg_common(self) -> dict:
        self.seq += 1
        return {"vehicle": self.vehicle, "seq": self.seq, "t": self.plant.t, "wall": time.time()}

    def _receive(self) -> None:
        fc, link = self.fc, self.link
        for pkt, addr in link.recv_from_all():
            before = fc.codec.stats.received
            for reply in fc.receive(pkt, self.plant.t, addr):
                link.send(reply)
            if fc.codec.stats.received > before:
                # Answer every peer that sent a valid (with signing: signed) packet lately, not the first one
                # ever heard: a restarted flight process gets the FC back on its new port, and a second tool
                # does not take the stream from the flight process.
                if link.hear(addr, time.monotonic()):
                    fc.heartbeat_now()  # a new peer (a restarted flight process) learns the FC's state at once

    def run(self, duration: float | None = None) -> None:
        p = self.plant
        fc = self.fc
        link = self.link
        bus = self.bus
        wall0 = time.perf_counter()
        next_truth = 0.0
        truth_n = 0
        last_command_t = fc.last_command_t
        while self.running:
            self._receive()
            if fc.armed and fc.descend is None and fc.last_command_t == last_command_t and self.sync_wait > 0.0:
                t_wait = time.perf_counter()
                deadline = t_wait + self.sync_wait
                while fc.last_command_t == last_command_t:
                    left = deadline - time.perf_counter()
                    if left <= 0.0:
                        break
                    if select.select([link.sock], [], [], left)[0]:
                        self._receive()
                self.sync_waits += 1
                wall0 += time.perf_counter() - t_wait  # the plant's clock stood still meanwhile
            hb = fc.heartbeat(time.monotonic())
            if hb is not None:
                link.send(hb)
            if fc.armed:
                self.control_ticks += 1
                self.stale_ticks += fc.last_command_t == last_command_t
            last_command_t = fc.last_command_t
            with self.lock:
                for _ in range(2):
                    u, spinning = fc.motor_output(p.t, p)
                    self.applied = u if spinning else (0.0, 0.0, 0.0, 0.0)
                    if self._held is not None:
                        self._hold_attitude()
                    p.step(u, armed=spinning)
                    out = fc.sample(p, p.t)
                    if out:  # one datagram for what is due at this step (IMU + ESC): half the syscalls
                        link.send(out[0] if len(out) == 1 else b"".join(out))
                    if p.sensors.mocap_new:
                        m = p.sensors.mocap
                        bus.publish(self.keys["mocap"], S.encode(S.Mocap(
                            **self._msg_common(), t_capture=m.t, position=m.position, q_wxyz=m.q_wxyz)))
                if p.t + 1e-9 >= next_truth:
                    next_truth += 0.01
                    truth_n += 1
                    if truth_n % 100 == 0:  # once a second
                        self._report_refused()
                    tr = p.truth()
                    bus.publish(self.keys["truth"], S.encode(S.Truth(
                        **self._msg_common(), position=tr.position, velocity=tr.velocity, q_wxyz=tr.q_wxyz,
                        omega_body=tr.omega_body, motor_krpm=tr.motor_krpm, motor_command=self.applied,
                        wing_force_body=tr.wing_force_body,
                        wind=tr.wind, battery_voltage=tr.battery_voltage, battery_soc=tr.battery_soc,
                        on_ground=tr.on_ground)))
            if duration is not None and p.t >= duration:
                break
            lag = (time.perf_counter() - wall0) - p.t
            if lag < 0:
                time.sleep(-lag)
            elif lag > CATCH_UP_LIMIT:
                # Fall behind gracefully: resynchronise instead of racing. A burst of steps would run the
                # plant on motor commands the starved flight process has not had the time to update, so the
                # control delay would grow by the whole lag; slowing the plant's clock keeps it at one tick.
                self.overruns += 1
                wall0 += lag
        link.close()

