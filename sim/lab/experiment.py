"""Lockstep experiments: the onboard autopilot against the plant, in one process, faster than real time.

Each experiment is a mission (sim/lab/mission.py: the same ``flight.autopilot.Autopilot`` the flight process
runs, supervisor and failsafes included, the FC's contract played in-process): on the floor under the
trajectory's start and facing its way, arm, take off, fly a straight leg to the start, hold ``PRE_ROLL``, then
load and start the experiment's trajectory. The plant steps at 1 kHz; the autopilot ticks at 500 Hz on the mean
of the last two IMU samples (what the FC emulator sends), the latest ESC telemetry (delayed in the plant) and
every mocap sample as it arrives (200 Hz, delayed). Metrics are taken on the ground truth against the
autopilot's reference, over a stated window of the experiment's reference time; faults and gusts are timed on
that clock too. A failsafe or a crash ends the experiment where it happens (``extra['left_tracking']``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field

from flight.airframe import GRAVITY, RHO_AIR, get_airframe
from flight.control.params import VARIANTS, controller_params
from flight.control.wingmodel import WingModel
from flight.schemas import Mode
from flight.supervisor import SupervisorParams
from flight.traj import builtins, transition
from flight.traj.minsnap import PlanError
from sim.lab.mission import LockstepMission, MissionError
from sim.wind import Gust, WindParams

GUST_T = 1.0
"""Reference time of the gusts of 'gust' (a step) and 'hover' (a 1-cos) [s]: the gust experiment's recovery
counts from it."""
FLIP_HOLD = 1.0
"""How long ``flip_at`` holds the vehicle upside down [s]."""
EXPERIMENTS = ("hover", "step", "circle", "figure8", "lemniscate", "cruise", "gust")
PRE_ROLL = 0.5
"""Seconds of hold at the start point before the experiment's reference starts."""
TRANSIT_SPEED = 0.5
"""Peak speed of the leg from the takeoff hold to the experiment's start [m/s], the takeoff's climb rate. (A 0.3 m
climb at 1 m/s, 0.64 s, flies away, quad included: braking at its top, the collective falls to ~2 N, the yaw takes
two diagonal motors to 0.9 and the vehicle climbs on; a limit of the allocator at low collective, issue 16's notes.)"""
AFTERMATH = 1.0
"""After a failsafe or a crash ended an experiment, the plant is watched this much longer [s] (did it flip?)."""


class ExperimentError(ValueError):
    """Bad experiment request; the message names the option and the limit."""


@dataclass(frozen=True)
class ExperimentSpec:
    name: str = "hover"
    airframe: str = "xwing-naca0015"
    controller: str = "indi"
    seed: int = 0
    noise: bool = True
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: float = 0.0
    air_density: float = RHO_AIR
    """Air density [kg/m^3] (the plant's; the controller does not know it)."""
    accel_g: float = 3.0
    radius: float = 2.5
    laps: float = 3.0
    speed: float = 8.0
    distance: float = 40.0
    size: float = 2.0
    gust: float = 5.0
    """Side gust [m/s] for 'gust' (a step) and 'hover' (a 1-cos gust; 0: none)."""
    duration: float = 6.0
    """Hover/step/gust length [s]."""
    yaw: str = "follow"
    """Yaw law of the curved trajectories: follow (coordinated turn) or fixed."""
    params: dict = field(default_factory=dict)
    motor_loss: tuple[int, float, float] | None = None
    """(motor 1..4, share of its thrust lost 0..1, at this reference time [s]): a fault mid-flight."""
    flip_at: float | None = None
    """Turn the vehicle upside down (180 deg about body x) at this reference time [s] and hold it there for
    ``FLIP_HOLD``: a forced crash (a vehicle caught upside down, say)."""
    """Controller parameter overrides."""


@dataclass(frozen=True)
class ExperimentResult:
    name: str
    airframe: str
    controller: str
    seed: int
    noise: bool
    window: tuple[float, float]
    """Metric window, seconds of reference time."""
    window_note: str
    rms_position_error: float
    max_position_error: float
    rms_altitude_error: float
    max_accel_g: float
    saturation_share: float
    mean_power: float
    energy: float
    energy_per_metre: float | None
    wing_lift_share: float
    indi_residual_rms: float
    final_position_error: float
    sim_seconds: float
    wall_seconds: float
    realtime_factor: float
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def _trajectory(spec: ExperimentSpec):
    n = spec.name
    start = (0.0, 0.0, 1.5)
    if n == "hover":
        return builtins.hover(start, spec.duration), (1.0, spec.duration), "after 1 s of hover"
    if n == "gust":
        return builtins.hover(start, spec.duration), (0.0, spec.duration), "whole run (gust step at 1 s)"
    if n == "step":
        return builtins.step(start, (1.0, 0.0, 0.0), 1.0, spec.duration), (1.0, 1.0 + spec.duration), \
            "from the 1 m step on"
    if n == "circle":
        tr = builtins.circle(accel_g=spec.accel_g, radius=spec.radius, laps=spec.laps, altitude=1.5, yaw=spec.yaw)
    elif n == "figure8":
        tr = builtins.figure8(size=spec.size, speed=spec.speed, laps=spec.laps, altitude=1.5, yaw=spec.yaw)
    elif n == "lemniscate":
        tr = builtins.lemniscate(size=spec.size, speed=spec.speed, laps=spec.laps, altitude=1.5, yaw=spec.yaw)
    elif n == "cruise":
        wing = None
        af = get_airframe(spec.airframe)
        if spec.params.get("wing_guidance") and af.has_wings:
            # The controller's own wing model plans the transitions (flight/traj/transition.py).
            wing = (WingModel(af), af.mass)
        tr = builtins.cruise(speed=spec.speed, distance=spec.distance, altitude=2.0, yaw=spec.yaw,
                             accel=transition.ACCEL if wing else 2.0, wing_model=wing)
        w = tr.metadata["cruise_window"]
        return tr, (w[0], w[1]), "the constant-speed part"
    else:
        raise ExperimentError(f"unknown experiment '{n}' ({', '.join(EXPERIMENTS)})")
    m = tr.metadata
    t_ramp = 2.0 * m["ramp_laps"] * m["perimeter"] / m["speed"]
    return tr, (t_ramp, tr.duration - t_ramp), "the constant-speed laps (ramp in and out excluded)"


def run(spec: ExperimentSpec) -> ExperimentResult:
    """Fly one experiment in lockstep and return its metrics."""
    _validate(spec)
    try:
        traj, window, note = _trajectory(spec)
    except (PlanError, transition.TransitionError) as err:
        raise ExperimentError(str(err)) from None
    gusts = ()
    if spec.name == "gust" and spec.gust > 0:
        gusts = (Gust(GUST_T, 3600.0, (0.0, spec.gust, 0.0), shape="step"),)
    elif spec.name == "hover" and spec.gust > 0:
        gusts = (Gust(GUST_T, 2.0, (0.0, spec.gust, 0.0)),)
    wind = WindParams(constant=spec.wind, turbulence=spec.turbulence, turbulence_time=0.5)
    res = fly(spec, traj, window, note, wind=wind, gusts=gusts)
    if "transition" in traj.metadata:
        res.extra["transition"] = traj.metadata["transition"]
    return res


def _validate(spec: ExperimentSpec) -> None:
    if spec.controller not in VARIANTS:
        raise ExperimentError(f"--controller: unknown '{spec.controller}' ({', '.join(VARIANTS)})")
    if not all(math.isfinite(w) and abs(w) <= 20.0 for w in spec.wind):
        raise ExperimentError(f"--wind: each component must be finite and within 20 m/s (got {spec.wind})")
    if not (math.isfinite(spec.turbulence) and 0.0 <= spec.turbulence <= 5.0):
        raise ExperimentError(f"--turbulence must be in [0, 5] m/s (got {spec.turbulence})")
    if not (math.isfinite(spec.gust) and 0.0 <= spec.gust <= 20.0):
        raise ExperimentError(f"--gust must be in [0, 20] m/s (got {spec.gust})")
    if not (math.isfinite(spec.duration) and 1.0 <= spec.duration <= 600.0):
        raise ExperimentError(f"--duration must be in [1, 600] s (got {spec.duration})")
    get_airframe(spec.airframe)  # KeyError naming the known ones
    controller_params(**{"variant": spec.controller, **spec.params})  # a bad override: its error, before flying


def fly(spec: ExperimentSpec, traj, window, note: str, wind: WindParams | None = None, gusts=(),
        record: list | None = None) -> ExperimentResult:
    """Fly ``traj`` as an experiment (airframe, controller and its overrides, seed, noise and faults from
    ``spec``) and measure it over ``window`` (reference time [s]). ``gusts``: timed on the reference's clock.
    ``record``: a list that gets, per controller tick, what the flight process logs (t, estimated v, q, gyro,
    aero acceleration estimate, kRPM). ExperimentError when the autopilot refuses or never gets there."""
    wall0 = time.perf_counter()
    m = _to_start(spec, traj, wind)
    meter = _Meter(m, window, spec.name == "gust")
    if spec.name == "cruise":
        meter.line_height = traj.metadata["start"][2]  # a straight line: its height, whatever the plan climbs
    faults = _Faults(spec)
    try:
        m.order("load", traj)
        m.order("start")
    except MissionError as err:
        raise ExperimentError(f"{spec.name}: {err}") from None
    ap = m.ap
    t_start = ap.ref_t0  # the reference's clock: FC time, which is the plant's here
    for g in gusts:
        m.plant.wind.add_gust(dataclasses.replace(g, start=t_start + g.start))
    while True:
        tick = m.tick()
        tr = ap.fc_now - t_start
        if m.mode != Mode.TRACKING:  # done (hold) or a failsafe: this tick flew the next mode's reference
            break
        faults.apply(m.plant, tr)
        if tick is None or tick.out is None:
            continue
        meter.flipped(tr)
        if record is not None:
            est = ap.est
            record.append((tr, *est.v, *est.q, *m.gyro, *tick.out.aero_accel, *ap.krpm))
        meter.add(tr, tick.ref, tick.out)
    if m.mode != Mode.HOLD or tr < traj.duration - 1e-6:
        _aftermath(m, meter, t_start)
    return meter.result(spec, ap.ctrl.p.variant, note, time.perf_counter() - wall0)


def _to_start(spec: ExperimentSpec, traj, wind: WindParams | None) -> LockstepMission:
    """On the floor under the trajectory's start, facing its way: arm, take off, fly to the start, hold."""
    ref0 = traj.reference(0.0)
    yaw_deg = math.degrees(ref0.yaw)
    # The step is a discontinuous reference on purpose (the planner refuses it for flight: feasibility.CONTINUITY);
    # the thrust axis cannot follow its jump, which the crash detector takes for a crash (80 deg for 0.25 s).
    sup = SupervisorParams(crash_detection=False) if spec.name == "step" else None
    m = LockstepMission(spec.airframe, spec.controller, seed=spec.seed, noise=spec.noise, wind=wind,
                        params=spec.params, start=ref0.position[:2], yaw_deg=yaw_deg, supervisor=sup,
                        air_density=spec.air_density)
    try:
        m.airborne()
        here = tuple(m.ap.est.p)
        if math.dist(here, ref0.position) >= 0.01:
            m.order("load", builtins.goto(here, ref0.position, TRANSIT_SPEED, yaw_deg))
            m.order("start")
            m.reach(Mode.HOLD, 30.0)
        m.run_for(PRE_ROLL)
    except MissionError as err:
        raise ExperimentError(f"{spec.name}: before the experiment: {err}") from None
    return m


def _aftermath(m: LockstepMission, meter: _Meter, t_start: float) -> None:
    """The experiment left tracking early: say how, and watch the plant a little longer for a flip."""
    crash = next((e for e in m.events if e[2].startswith("crash")), None)
    if crash is not None:
        meter.extra["crash"], meter.extra["crash_t"] = crash[2], crash[0] - t_start
    meter.extra["left_tracking"] = {"mode": m.mode.value, "t": m.t - t_start,
                                    "events": [e[2] for e in m.events[-3:]]}
    end = m.t + AFTERMATH
    while m.t < end - 1e-9:
        m.tick()
        meter.flipped(m.t - t_start)


class _Faults:
    """The spec's faults on the reference's clock: a motor's thrust lost, the vehicle held upside down."""

    def __init__(self, spec: ExperimentSpec):
        self.motor_loss, self.flip_at, self._flipped = spec.motor_loss, spec.flip_at, None

    def apply(self, plant, tr: float) -> None:
        if self.flip_at is not None and tr >= self.flip_at:
            if self._flipped is None:
                qw, qx, qy, qz = plant.q  # q (x) (0, 1, 0, 0): half a turn about body x
                self._flipped = (-qx, qw, qz, -qy)
            plant.set_state(q_wxyz=self._flipped, omega_body=(0.0, 0.0, 0.0))  # held there, as if caught
            if tr >= self.flip_at + FLIP_HOLD:
                self.flip_at = None
        if self.motor_loss is not None and tr >= self.motor_loss[2]:
            plant.rotors.thrust_loss[self.motor_loss[0] - 1] = self.motor_loss[1]
            self.motor_loss = None


class _Meter:
    """The metrics, on the truth against the reference, over the window (reference time)."""

    def __init__(self, m: LockstepMission, window, gust: bool):
        self.m, self.plant, self.window, self.gust = m, m.plant, window, gust
        self.mass_g = m.plant.af.mass * GRAVITY
        self.n = self.sat = 0
        self.se = self.se_z = self.e_max = self.a_max = self.final_e2 = 0.0
        self.dist = self.lift = self.coll = self.need = self.res2 = 0.0
        self.e0 = self.e_last = 0.0
        self.span: tuple[float, float] | None = None
        self.last_p = None
        self.recovered: float | None = None
        self.extra: dict = {"max_deviation": 0.0, "recovered_after": None, "whole_max_error": 0.0,
                            "whole_max_altitude_error": 0.0}
        self.line_height: float | None = None
        """A straight flight's height [m]: ``extra.whole_max_height_deviation`` is the truth's from it (the
        reference's planned climbs and dips included), over the whole reference."""

    def flipped(self, tr: float) -> None:
        if "flipped_t" not in self.extra:
            _, qx, qy, _ = self.plant.q
            if qx * qx + qy * qy > 0.5:  # the true body z axis more than 90 deg from up: the vehicle flipped
                self.extra["flipped_t"] = tr

    def add(self, tr: float, ref, out) -> None:
        pt = self.plant.p
        rp = ref.position
        ex, ey, ez = pt[0] - rp[0], pt[1] - rp[1], pt[2] - rp[2]
        e2 = ex * ex + ey * ey + ez * ez
        self.final_e2 = e2
        extra = self.extra  # over the whole reference, outside the window too (a transition's worst)
        if e2 > extra["whole_max_error"] ** 2:
            extra["whole_max_error"] = math.sqrt(e2)
            extra["whole_max_error_t"] = tr
        if abs(ez) > extra["whole_max_altitude_error"]:
            extra["whole_max_altitude_error"] = abs(ez)
            extra["whole_max_altitude_error_t"] = tr
        if self.line_height is not None:
            dz = abs(pt[2] - self.line_height)
            if dz > extra.get("whole_max_height_deviation", 0.0):
                extra["whole_max_height_deviation"] = dz
                extra["whole_max_height_deviation_t"] = tr
        if self.gust and tr >= GUST_T:
            self._recovery(tr, math.sqrt(e2))
        w0, w1 = self.window
        if not (w0 <= tr <= w1):
            return
        plant = self.plant
        if self.span is None:
            self.span, self.e0 = (tr, tr), plant.energy
        self.span = (self.span[0], tr)
        self.e_last = plant.energy
        self.n += 1
        self.se += e2
        self.se_z += ez * ez
        self.e_max = max(self.e_max, e2)
        a = plant.a
        self.a_max = max(self.a_max, a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        self.sat += True in out.saturated
        self.coll += out.collective
        rax, ray, raz = ref.acceleration
        self.need += math.sqrt(rax * rax + ray * ray + (raz + GRAVITY) * (raz + GRAVITY))
        rx, ry, rz = out.residual
        self.res2 += rx * rx + ry * ry + rz * rz
        if self.last_p is not None:
            self.dist += math.dist(pt, self.last_p)
        self.last_p = (pt[0], pt[1], pt[2])
        wf, R = plant.wing_force, plant.rotation
        self.lift += (R[6] * wf[0] + R[7] * wf[1] + R[8] * wf[2]) / self.mass_g  # world z of the wing force

    def _recovery(self, tr: float, e: float) -> None:
        self.extra["max_deviation"] = max(self.extra["max_deviation"], e)
        if e > 0.05:
            self.recovered = None
        elif self.recovered is None:
            self.recovered = tr

    def result(self, spec: ExperimentSpec, variant: str, note: str, wall: float) -> ExperimentResult:
        n, extra = self.n, self.extra
        if self.gust:
            extra["recovered_after"] = None if self.recovered is None else self.recovered - GUST_T
        span = self.span[1] - self.span[0] if self.span is not None else 0.0
        energy = self.e_last - self.e0
        if n:
            # Thesis 8.4.3: the collective thrust the controller commanded against what a wingless quad of the
            # same mass needs to fly the reference (m |a_ref + g|, from flatness).
            extra["mean_collective"] = self.coll / n
            extra["mean_wingless_thrust"] = self.plant.af.mass * self.need / n
        sim_s = self.m.t
        nan = float("nan")
        return ExperimentResult(
            name=spec.name, airframe=self.plant.af.name, controller=variant, seed=spec.seed, noise=spec.noise,
            window=tuple(self.window), window_note=note,
            rms_position_error=math.sqrt(self.se / n) if n else nan,
            max_position_error=math.sqrt(self.e_max) if n else nan,
            rms_altitude_error=math.sqrt(self.se_z / n) if n else nan,
            max_accel_g=math.sqrt(self.a_max) / GRAVITY, saturation_share=self.sat / n if n else 0.0,
            mean_power=energy / span if span > 0 else 0.0, energy=energy,
            energy_per_metre=energy / self.dist if self.dist > 0.5 else None,
            wing_lift_share=self.lift / n if n else 0.0, indi_residual_rms=math.sqrt(self.res2 / n) if n else 0.0,
            final_position_error=math.sqrt(self.final_e2), sim_seconds=sim_s, wall_seconds=wall,
            realtime_factor=sim_s / wall if wall > 0 else float("inf"), extra=extra)
