"""Lockstep experiments: the flight controller against the plant, in one process, faster than real time.

The plant steps at 1 kHz; the controller and estimator tick at 500 Hz on the mean of the last two IMU
samples (what the FC emulator sends), the latest ESC telemetry (delayed in the plant) and every mocap
sample as it arrives (200 Hz, delayed). The code is the onboard code (``flight.control``); only the wiring
differs. Metrics are taken on the ground truth against the reference, over a stated window.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

from flight.airframe import GRAVITY, get_airframe
from flight.control.controller import Controller
from flight.control.estimator import Estimator
from flight.control.params import VARIANTS, ControllerParams, controller_params
from flight.supervisor import CrashDetector, SupervisorParams, attitude_signals, settled
from flight.traj import builtins
from flight.traj.minsnap import PlanError
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.wind import Gust, WindParams

FLIP_HOLD = 1.0
"""How long ``flip_at`` holds the vehicle upside down [s]."""
EXPERIMENTS = ("hover", "step", "circle", "figure8", "lemniscate", "cruise", "gust")
PRE_ROLL = 0.5
"""Seconds of hover at the start point before the reference starts (the estimator settles)."""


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
        tr = builtins.cruise(speed=spec.speed, distance=spec.distance, altitude=2.0, yaw=spec.yaw)
        w = tr.metadata["cruise_window"]
        return tr, (w[0], w[1]), "the constant-speed part"
    else:
        raise ExperimentError(f"unknown experiment '{n}' ({', '.join(EXPERIMENTS)})")
    m = tr.metadata
    t_ramp = 2.0 * m["ramp_laps"] * m["perimeter"] / m["speed"]
    return tr, (t_ramp, tr.duration - t_ramp), "the constant-speed laps (ramp in and out excluded)"


def run(spec: ExperimentSpec) -> ExperimentResult:
    """Fly one experiment in lockstep and return its metrics."""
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
    af = get_airframe(spec.airframe)
    try:
        traj, window, note = _trajectory(spec)
    except PlanError as err:
        raise ExperimentError(str(err)) from None
    params = controller_params(**{"variant": spec.controller, **spec.params})
    gusts = ()
    if spec.name == "gust" and spec.gust > 0:
        gusts = (Gust(PRE_ROLL + 1.0, 3600.0, (0.0, spec.gust, 0.0), shape="step"),)
    elif spec.name == "hover" and spec.gust > 0:
        gusts = (Gust(PRE_ROLL + 1.0, 2.0, (0.0, spec.gust, 0.0)),)
    wind = WindParams(constant=spec.wind, turbulence=spec.turbulence, turbulence_time=0.5, gusts=gusts)
    sensors = SensorParams() if spec.noise else SensorParams(noise=False)
    # 1 kHz IMU, averaged over each 2 ms controller tick as the FC emulator does (an anti-alias filter for
    # the motor vibration: sampling at 500 Hz instead raised the 3 g circle's error from 2.8 to 4.4 cm).
    plant = Plant(af, PlantConfig(seed=spec.seed, wind=wind, sensors=sensors, ground=False))
    return fly(plant, traj, params, window, note, spec)


def fly(plant: Plant, traj, params: ControllerParams, window, note: str, spec: ExperimentSpec,
        record: list | None = None) -> ExperimentResult:
    """Fly ``traj`` in lockstep and measure it over ``window``; ``record``: a list that gets, per controller
    tick, what the flight process logs (t, estimated v, q, filtered gyro, aero acceleration estimate, kRPM)."""
    af = plant.af
    ctrl = Controller(af, params)
    est = Estimator()
    start = traj.reference(0.0)
    plant.set_state(position=start.position, q_wxyz=(math.cos(start.yaw / 2), 0, 0, math.sin(start.yaw / 2)))
    k_hover = af.thrust_map.krpm_for_thrust(af.hover_thrust)
    plant.spin_up(k_hover)
    u_hover = af.thrust_map.command_for_krpm(k_hover, plant.battery.voltage)
    commands = (u_hover,) * 4
    ratio = int(round(1.0 / (plant.dt * params.rate_hz)))
    t_end = PRE_ROLL + traj.duration
    n_steps = int(round(t_end / plant.dt))
    sens = plant.sensors
    # Metrics.
    w0, w1 = window
    n = 0
    se = se_z = 0.0
    e_max = 0.0
    a_max = 0.0
    sat = 0
    e0 = None
    e_last = 0.0
    dist = 0.0
    lift = 0.0
    coll = need = 0.0
    sqrt_ = math.sqrt
    res2 = 0.0
    last_p = None
    t_window_start = None
    t_window_end = None
    final_e2 = 0.0
    extra: dict = {"max_deviation": 0.0, "recovered_after": None}
    gust_t = 1.0  # reference time of the gust (gust experiment)
    recovered = None
    wall0 = time.perf_counter()
    mass_g = af.mass * GRAVITY
    ax_s = ay_s = az_s = gx_s = gy_s = gz_s = 0.0
    n_imu = 0
    step = plant.step
    reference = traj.reference
    update = ctrl.update
    is_gust = spec.name == "gust"
    imu_every = plant.imu_every
    # The onboard crash detector, fed what the flight process feeds it: a documented experiment must never trip it.
    crash, sup_params = CrashDetector(), SupervisorParams()
    fault, flip_at, flipped = spec.motor_loss, spec.flip_at, None
    for _ in range(n_steps):
        step(commands)
        n_imu += 1
        if imu_every > 1:
            if sens.mocap_new:
                est.correct(*sens.mocap)  # (capture time, position, attitude)
            if n_imu < ratio:
                continue
            imu = sens.imu
            accel, gyro = imu.accel, imu.gyro
        else:  # 1 kHz IMU: average the samples of one controller tick, as the FC emulator does
            _, (ax, ay, az), (gx, gy, gz) = sens.imu
            ax_s += ax
            ay_s += ay
            az_s += az
            gx_s += gx
            gy_s += gy
            gz_s += gz
            if sens.mocap_new:
                est.correct(*sens.mocap)  # (capture time, position, attitude)
            if n_imu < ratio:
                continue
            inv = 1.0 / n_imu
            accel = (ax_s * inv, ay_s * inv, az_s * inv)
            gyro = (gx_s * inv, gy_s * inv, gz_s * inv)
            ax_s = ay_s = az_s = gx_s = gy_s = gz_s = 0.0
        n_imu = 0
        t = plant.t
        est.predict(t, gyro, accel)
        tr = t - PRE_ROLL
        if flip_at is not None and tr >= flip_at:
            if flipped is None:
                qw, qx, qy, qz = plant.q  # q (x) (0, 1, 0, 0): half a turn about body x
                flipped = (-qx, qw, qz, -qy)
            plant.set_state(q_wxyz=flipped, omega_body=(0.0, 0.0, 0.0))  # held there, as if caught
            if tr >= flip_at + FLIP_HOLD:
                flip_at = None
        if fault is not None and tr >= fault[2]:
            plant.rotors.thrust_loss[fault[0] - 1] = fault[1]
            fault = None
        if not est.initialised:
            continue
        ref = reference(tr)
        esc = sens.esc
        if esc is not None:
            _, (n0, n1, n2, n3), volt, _ = esc
            krpm = (n0 * 1e-3, n1 * 1e-3, n2 * 1e-3, n3 * 1e-3)
        else:
            krpm = tuple(plant.rotors.krpm)
            volt = plant.battery.voltage
        out = update(est.p, est.v, est.q, gyro, accel, krpm, volt, ref)
        commands = out.commands
        tilt, tilt_err, force = attitude_signals(est.q, out.q_cmd if out.valid else None, accel)
        why = crash.update(t, sup_params, tilt_err, tilt, force, False, settled(sup_params, est.p, est.v, est.w),
                           math.hypot(*est.v))
        if why and "crash" not in extra:
            extra["crash"], extra["crash_t"] = why, tr
        if "flipped_t" not in extra:
            _, qx, qy, _ = plant.q
            if qx * qx + qy * qy > 0.5:  # the true body z axis more than 90 deg from up: the vehicle flipped
                extra["flipped_t"] = tr
        if record is not None:
            record.append((tr, *est.v, *est.q, *gyro, *out.aero_accel, *krpm))
        # Metrics on the truth.
        pt = plant.p
        rp = ref.position
        ex, ey, ez = pt[0] - rp[0], pt[1] - rp[1], pt[2] - rp[2]
        e2 = ex * ex + ey * ey + ez * ez
        if is_gust and tr >= gust_t:
            e = math.sqrt(e2)
            extra["max_deviation"] = max(extra["max_deviation"], e)
            if e > 0.05:
                recovered = None
            elif recovered is None:
                recovered = tr
        if w0 <= tr <= w1:
            if t_window_start is None:
                t_window_start = tr
                e0 = plant.energy
            t_window_end = tr
            e_last = plant.energy
            n += 1
            se += e2
            se_z += ez * ez
            if e2 > e_max:
                e_max = e2
            a = plant.a
            a2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
            if a2 > a_max:
                a_max = a2
            if True in out.saturated:
                sat += 1
            coll += out.collective
            rax, ray, raz = ref.acceleration
            need += sqrt_(rax * rax + ray * ray + (raz + GRAVITY) * (raz + GRAVITY))
            rx, ry, rz = out.residual
            res2 += rx * rx + ry * ry + rz * rz
            if last_p is not None:
                dx, dy, dz = pt[0] - last_p[0], pt[1] - last_p[1], pt[2] - last_p[2]
                dist += sqrt_(dx * dx + dy * dy + dz * dz)
            last_p = (pt[0], pt[1], pt[2])
            # Wing lift: world z of the wing force.
            wf = plant.wing_force
            R = plant.rotation
            lift += (R[6] * wf[0] + R[7] * wf[1] + R[8] * wf[2]) / mass_g
        final_e2 = e2
    wall = time.perf_counter() - wall0
    if spec.name == "gust":
        extra["recovered_after"] = None if recovered is None else recovered - gust_t
    sim_s = n_steps * plant.dt
    span = (t_window_end - t_window_start) if t_window_start is not None else 0.0
    energy = (e_last - e0) if e0 is not None else 0.0
    if n:
        # Thesis 8.4.3: the collective thrust the controller commanded against what a wingless quad of the same
        # mass needs to fly the reference (m |a_ref + g|, from flatness).
        extra["mean_collective"] = coll / n
        extra["mean_wingless_thrust"] = af.mass * need / n
    return ExperimentResult(
        name=spec.name, airframe=af.name, controller=params.variant, seed=spec.seed, noise=spec.noise,
        window=(w0, w1), window_note=note,
        rms_position_error=math.sqrt(se / n) if n else float("nan"),
        max_position_error=math.sqrt(e_max), rms_altitude_error=math.sqrt(se_z / n) if n else float("nan"),
        max_accel_g=math.sqrt(a_max) / GRAVITY, saturation_share=sat / n if n else 0.0,
        mean_power=energy / span if span > 0 else 0.0, energy=energy,
        energy_per_metre=energy / dist if dist > 0.5 else None, wing_lift_share=lift / n if n else 0.0,
        indi_residual_rms=math.sqrt(res2 / n) if n else 0.0, final_position_error=math.sqrt(final_e2),
        sim_seconds=sim_s, wall_seconds=wall, realtime_factor=sim_s / wall if wall > 0 else float("inf"),
        extra=extra,
    )
