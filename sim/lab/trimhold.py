"""Hold a steady level flight from its trim: the plant set AT the trim (attitude, speed, rotor speeds), the
controller against it at 500 Hz with the truth as its estimate, a straight reference at the trim's speed.

This asks one question the full experiments cannot yet: can a controller HOLD the wing-borne branch once it is
there? (Reaching it from hover is the transition, not flown yet: docs/controller.md.) No autopilot, estimator or
supervisor: the controller's own loop, on the plant's clock, noise and vibration on by default.

    python -m sim.lab.trimhold xwing-naca0015 14 --param wing_guidance=true
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

from flight.airframe import GRAVITY, get_airframe
from flight.control.controller import Controller
from flight.control.params import controller_params
from flight.rotation import matrix_to_quat, quat_to_matrix
from flight.traj.trajectory import FlatReference
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.trim import Trimmer

ALTITUDE = 5.0
SETTLE = 2.0
"""Seconds before the measured part [s]."""


@dataclass(frozen=True)
class HoldResult:
    airframe: str
    speed: float
    trim_power: float
    trim_tilt_deg: float
    rms_error: float
    """3D position error over the measured part [m]."""
    max_error: float
    mean_power: float
    lift_share: float
    """Mean vertical wing force over the weight, measured part [-]."""
    mean_tilt_deg: float


def hold(airframe: str, speed: float, params: dict | None = None, seconds: float = 6.0, seed: int = 0,
         noise: bool = True) -> HoldResult:
    af = get_airframe(airframe)
    trimmer = Trimmer(af)
    tp = trimmer.best(speed)
    if tp is None:
        raise ValueError(f"{airframe}: no steady level flight at {speed:g} m/s")
    pitch, roll = math.radians(tp.pitch_deg), math.radians(tp.roll_deg)
    trimmer.loads(speed, 0.0, pitch, roll, tp.motor_thrust)  # leaves the trim's rotor speeds in its rotors
    sensors = SensorParams() if noise else SensorParams(noise=False)
    plant = Plant(af, PlantConfig(seed=seed, ground=False, sensors=sensors))
    plant.set_state(position=(0.0, 0.0, ALTITUDE), velocity=(speed, 0.0, 0.0),
                    q_wxyz=matrix_to_quat(Trimmer.attitude(pitch, roll, 0.0)))
    plant.rotors.krpm[:] = trimmer.rotors.krpm
    plant.rotors.v_induced[:] = trimmer.rotors.v_induced
    ctrl = Controller(af, controller_params(**(params or {})))
    cmds = (0.0, 0.0, 0.0, 0.0)
    steps = int(round(ctrl.dt / plant.dt))
    n = se = e_max = power = lift = tilt = 0.0
    while plant.t < seconds:
        for _ in range(steps):
            plant.step(cmds)
        t = plant.t
        ref = FlatReference(t, (speed * t, 0.0, ALTITUDE), (speed, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), 0.0, 0.0)
        tr = plant.truth()
        esc = plant.sensors.esc
        krpm = tuple(r / 1000.0 for r in esc.rpm) if esc else tuple(plant.rotors.krpm)
        imu = plant.sensors.imu
        cmds = ctrl.update(tr.position, tr.velocity, tr.q_wxyz, imu.gyro, imu.accel, krpm, tr.battery_voltage,
                           ref).commands
        if t >= SETTLE:
            e = math.dist(tr.position, ref.position)
            rot = quat_to_matrix(*tr.q_wxyz)
            wf = tr.wing_force_body
            n += 1
            se += e * e
            e_max = max(e_max, e)
            power += tr.electrical_power
            lift += (rot[6] * wf[0] + rot[7] * wf[1] + rot[8] * wf[2]) / (af.mass * GRAVITY)
            tilt += math.degrees(math.acos(max(-1.0, min(1.0, rot[8]))))
    return HoldResult(af.name, speed, tp.electrical_power, tp.tilt_deg, math.sqrt(se / n), e_max, power / n,
                      lift / n, tilt / n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.lab.trimhold", description=__doc__.splitlines()[0])
    ap.add_argument("airframe")
    ap.add_argument("speed", type=float)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    params = {k: json.loads(v) for k, v in (p.split("=", 1) for p in args.param)}
    r = hold(args.airframe, args.speed, params, args.seconds, args.seed)
    print(json.dumps(r.__dict__, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
