"""A mission in lockstep: the onboard autopilot (flight/autopilot.py, the same object the flight process runs)
flown against the plant with the flight controller's contract played in-process, as fast as the machine goes.

What the FC emulator and the links do in SITL is done here on the plant's clock, through the plant's public
methods only: the FC arms and disarms on the autopilot's requests and spins the motors only while armed; its
streams are the IMU averaged over each 2 ms period (as the FC emulator averages the 1 kHz samples), the ESC
telemetry every period, the battery at 10 Hz and a heartbeat at 1 Hz (and at once when its armed state
changes); mocap poses arrive through the autopilot's inbox as they do from Zenoh; the gcs heartbeat at 10 Hz.
Faults are switches: ``mocap_lost``, ``gcs_lost``, ``fc_link_lost``, ``battery_drain`` [W], ``motor_loss``.

    m = LockstepMission("xwing-naca0015", geofence=Geofence.box(-1, -1, 0, 1, 1, 3))
    m.airborne()                      # arm, take off, hold
    m.gcs_lost = True
    m.until(lambda: m.mode == Mode.FAILSAFE_HOLD, 2.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flight.airframe import DEFAULT_AIRFRAME, RHO_AIR, get_airframe
from flight.autopilot import Autopilot, Reply, Tick
from flight.control.params import controller_params
from flight.supervisor import Mode, Supervisor, SupervisorParams
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.wind import WindParams

PERIOD = 0.002
"""The FC's IMU period and the autopilot's tick [s]."""
GCS_PERIOD = 0.1
BATTERY_PERIOD = 0.1
HEARTBEAT_PERIOD = 1.0


class MissionError(RuntimeError):
    """The autopilot did not do what the mission asked (a refused command, a mode never reached); the message
    says what and why."""


class LockstepMission:
    def __init__(self, airframe: str = DEFAULT_AIRFRAME, controller: str = "indi", seed: int = 0,
                 noise: bool = True, geofence=None, battery_soc: float = 1.0, start=(0.0, 0.0),
                 wind: WindParams | None = None, supervisor: SupervisorParams | None = None,
                 params: dict | None = None, yaw_deg: float = 0.0, air_density: float = RHO_AIR):
        """On the floor at ``start`` (x, y) [m], heading ``yaw_deg``, disarmed."""
        af = get_airframe(airframe)
        cfg = PlantConfig(seed=seed, sensors=SensorParams() if noise else SensorParams(noise=False),
                          battery_soc=battery_soc, wind=wind or WindParams(), air_density=air_density)
        self.plant = Plant(af, cfg)
        half = math.radians(yaw_deg) / 2.0
        self.plant.set_state(position=(start[0], start[1], self.plant.rest_height),
                             q_wxyz=(math.cos(half), 0.0, 0.0, math.sin(half)))
        self.ap = Autopilot(af, controller_params(**{"variant": controller, **(params or {})}), geofence=geofence,
                            supervisor=Supervisor(supervisor or SupervisorParams()))
        self.steps_per_tick = int(round(PERIOD / self.plant.dt))
        # The FC, played here.
        self.fc_armed = False
        self.fc_commands = (0.0, 0.0, 0.0, 0.0)
        self.gyro = self.accel = (0.0, 0.0, 0.0)
        """The last IMU sample the FC sent (the mean over its period)."""
        self._next = {"gcs": 0.0, "bat": 0.0, "hb": 0.0}
        # Faults.
        self.gcs_lost = False
        self.fc_link_lost = False
        # What happened: (t, kind, text) events and (t, before, after) mode changes.
        self.events: list[tuple[float, str, str]] = []
        self.modes: list[tuple[float, Mode, Mode]] = []

    # ---- the world ------------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def mode(self) -> Mode:
        return self.ap.mode

    @property
    def mocap_lost(self) -> bool:
        return self.plant.sensors.mocap_lost

    @mocap_lost.setter
    def mocap_lost(self, lost: bool) -> None:
        self.plant.sensors.mocap_lost = lost

    @property
    def battery_drain(self) -> float:
        return self.plant.battery.drain_extra

    @battery_drain.setter
    def battery_drain(self, watts: float) -> None:
        self.plant.battery.drain_extra = watts

    def motor_loss(self, motor: int, share: float) -> None:
        """Motor 1..4 loses ``share`` of its thrust from now on."""
        self.plant.rotors.thrust_loss[motor - 1] = share

    # ---- the operator -----------------------------------------------------------------------------------------
    def command(self, verb: str, trajectory=None) -> Reply:
        reply = self.ap.command(self.t, verb, trajectory)
        self._effects()
        return reply

    def airborne(self, timeout: float = 20.0) -> None:
        """Wait for the arming checks, arm, take off and wait for the hold; MissionError naming what failed."""
        if not self.until(lambda: not self.ap.arming_failures(self.t), 5.0):
            raise MissionError(f"arming checks still failing after 5 s: {self.ap.arming_failures(self.t)}")
        for verb in ("arm", "takeoff"):
            self.order(verb)
        self.reach(Mode.HOLD, timeout)

    def order(self, verb: str, trajectory=None) -> Reply:
        """``command``, or MissionError with the autopilot's reason when it refuses."""
        r = self.command(verb, trajectory)
        if not r.accepted:
            raise MissionError(f"{verb} refused: {r.reason} {list(r.failing)}")
        return r

    def reach(self, mode: Mode, timeout: float) -> None:
        """Run until the autopilot is in ``mode``; MissionError with the mode and the last events otherwise."""
        if not self.until(lambda: self.mode == mode, timeout):
            raise MissionError(f"no {mode.value} within {timeout:g} s: {self.mode.value}, {self.events[-3:]}")

    def first(self, mode: Mode) -> float | None:
        """When the autopilot first entered ``mode`` [s of plant time]."""
        return next((t for t, _, after in self.modes if after == mode), None)

    # ---- time -----------------------------------------------------------------------------------------------
    def until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Run until ``done()`` (checked every tick) or ``timeout`` more seconds of plant time."""
        end = self.t + timeout
        while self.t < end - 1e-9:
            if done():
                return True
            self.tick()
        return done()

    def run_for(self, seconds: float) -> None:
        self.until(lambda: False, seconds)

    def tick(self) -> Tick | None:
        """One FC period: the plant steps under the FC's output, then the FC's streams reach the autopilot.
        The autopilot's tick (None while the FC link is down)."""
        p, ap = self.plant, self.ap
        sens = p.sensors
        ax = ay = az = gx = gy = gz = 0.0
        for _ in range(self.steps_per_tick):
            spinning = self.fc_armed and not self.fc_link_lost
            p.step(self.fc_commands if spinning else (0.0, 0.0, 0.0, 0.0), armed=spinning)
            _, (a0, a1, a2), (g0, g1, g2) = sens.imu
            ax += a0
            ay += a1
            az += a2
            gx += g0
            gy += g1
            gz += g2
            if sens.mocap_new:
                m = sens.mocap
                ap.inbox.append(lambda m=m, t=p.t: ap.mocap(t, m.t, m.position, m.q_wxyz))
        t = p.t
        nx = self._next
        if not self.gcs_lost and t + 1e-9 >= nx["gcs"]:
            nx["gcs"] = t + GCS_PERIOD
            ap.gcs_heartbeat(t)
        tick = None
        if self.fc_link_lost:
            ap.idle(t)
        else:
            if t + 1e-9 >= nx["hb"]:
                nx["hb"] = t + HEARTBEAT_PERIOD
                ap.fc_heartbeat(t, self.fc_armed)
            esc = sens.esc
            if esc is not None:
                ap.esc(t, esc.rpm, esc.voltage, esc.current)
            if t + 1e-9 >= nx["bat"]:
                nx["bat"] = t + BATTERY_PERIOD
                ap.battery(p.battery.voltage)
            k = 1.0 / self.steps_per_tick
            self.gyro, self.accel = (gx * k, gy * k, gz * k), (ax * k, ay * k, az * k)
            tick = ap.imu(t, t, self.gyro, self.accel)
            if tick.commands is not None:
                self.fc_commands = tick.commands
        self._effects()
        return tick

    def _effects(self) -> None:
        ap, t = self.ap, self.t
        for arm in ap.fc_requests:
            if arm != self.fc_armed:
                self._next["hb"] = t  # the FC tells its new state at once
            self.fc_armed = arm
            if not arm:
                self.fc_commands = (0.0, 0.0, 0.0, 0.0)
        ap.fc_requests.clear()
        self.modes.extend((t, before, after) for before, after in ap.transitions)
        ap.transitions.clear()
        self.events.extend(ap.sup.drain_events())

    def on_ground(self) -> bool:
        return self.plant.truth().on_ground
