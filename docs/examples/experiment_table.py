"""The rows of docs/controller.md's experiment tables, one lockstep run each: prints a JSON line per run and writes
them all to the file given (default experiments.json). About 3 minutes on a laptop.

    python docs/examples/experiment_table.py out.json
"""

import json
import sys

from sim.lab.experiment import ExperimentSpec, run

CIRCLE = dict(name="circle", accel_g=3.0, radius=2.5, laps=3)
WIND = dict(CIRCLE, wind=(3.0, 0.0, 0.0))
TURBULENT = dict(WIND, turbulence=0.5)
ROWS = [
    ("hover", dict(name="hover", gust=0.0)),
    ("hover 1-cos gust 5", dict(name="hover")),
    ("gust 5", dict(name="gust", gust=5.0)),
    ("step 1 m", dict(name="step")),
    ("circle 3g indi", CIRCLE),
    ("circle 3g ndi", dict(CIRCLE, controller="ndi")),
    ("circle 3g indi-noaero", dict(CIRCLE, controller="indi-noaero")),
    ("circle 3g ndi-aero", dict(CIRCLE, controller="ndi-aero")),
    ("circle 3g wind 3", WIND),
    *((f"circle 3g wind 3 turb s{seed}", dict(TURBULENT, seed=seed)) for seed in range(3)),
    ("figure8 3", dict(name="figure8", speed=3.0)),
    ("lemniscate 3", dict(name="lemniscate", speed=3.0)),
    ("cruise 12 naca", dict(name="cruise", speed=12.0, distance=40.0)),
    ("cruise 12 ag25", dict(name="cruise", speed=12.0, distance=40.0, airframe="xwing-ag25")),
    ("cruise 12 quad", dict(name="cruise", speed=12.0, distance=40.0, airframe="quad")),
    ("cruise 10 ag25", dict(name="cruise", speed=10.0, distance=40.0, airframe="xwing-ag25")),
    ("cruise 14 naca", dict(name="cruise", speed=14.0, distance=40.0)),
    ("cruise 14 ag25", dict(name="cruise", speed=14.0, distance=40.0, airframe="xwing-ag25")),
]


def row(spec: dict) -> dict:
    r = run(ExperimentSpec(**spec))
    return dict(rms=r.rms_position_error * 100, max=r.max_position_error * 100, alt=r.rms_altitude_error * 100,
                g=r.max_accel_g, sat=r.saturation_share * 100, P=r.mean_power, jm=r.energy_per_metre,
                lift=r.wing_lift_share * 100, resid=r.indi_residual_rms, rt=r.realtime_factor,
                crash=r.extra.get("crash"), crash_t=r.extra.get("crash_t"), left=r.extra.get("left_tracking"))


def main() -> None:
    out = {}
    for label, spec in ROWS:
        out[label] = row(spec)
        shown = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in out[label].items()}
        print(label, json.dumps(shown), flush=True)
    with open(sys.argv[1] if len(sys.argv) > 1 else "experiments.json", "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
