"""Plant step speed: xwing's full-effects X-wing step against rotorpy's Multirotor.step, in one run.

    python bench/bench_plant.py [--steps N] [--repeats R] [--json]

xwing: the baseline X-wing with every effect on (4 wings x 3 strips over the full polar, rotor lag, inflow,
H-force, Glauert power, battery, turbulence and a gust, IMU noise/bias/vibration, ESC delay line, mocap).
rotorpy (the peer; `pip install -e '.[bench]'`): Multirotor.step of its Hummingbird with aero on, the
solve_ivp integration it ships with, one 1 ms step at a time. Each side is timed R times; the best
(least disturbed) and the median are printed, and the ratio of medians. These machines are noisy:
compare the ratio, not the absolute times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from flight.airframe import get_airframe
from sim.plant import Plant, PlantConfig
from sim.wind import Gust, WindParams


def time_xwing(steps: int) -> float:
    af = get_airframe("xwing-naca0015")
    wind = WindParams(constant=(3.0, 1.0, 0.0), turbulence=0.5, gusts=(Gust(0.2, 1.0, (0.0, 3.0, 0.0)),))
    plant = Plant(af, PlantConfig(ground=False, wind=wind, seed=1))
    plant.set_state(position=(0, 0, 5), velocity=(6.0, 1.0, 0.0), omega_body=(0.3, -0.2, 0.5))
    plant.spin_up(af.thrust_map.krpm_for_thrust(af.hover_thrust))
    u = (0.42, 0.43, 0.41, 0.42)
    step = plant.step
    for _ in range(200):
        step(u)
    # Open loop the vehicle drifts off; put it back every 1000 steps (outside the timed part) so the
    # timing is of flight at a few m/s, not of a tumbling fall.
    total = 0.0
    done = 0
    while done < steps:
        n = min(1000, steps - done)
        plant.set_state(position=(0, 0, 5), velocity=(6.0, 1.0, 0.0), q_wxyz=(1, 0, 0, 0),
                        omega_body=(0.3, -0.2, 0.5))
        t0 = time.perf_counter()
        for _ in range(n):
            step(u)
        total += time.perf_counter() - t0
        done += n
    return total / steps * 1e6


def time_rotorpy(steps: int) -> float | None:
    try:
        import numpy as np
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    vehicle = Multirotor(quad_params, aero=True)
    state = {"x": np.zeros(3), "v": np.array([6.0, 1.0, 0.0]), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.array([0.3, -0.2, 0.5]), "wind": np.array([3.0, 1.0, 0.0]),
             "rotor_speeds": np.full(4, 1788.53)}
    control = {"cmd_motor_speeds": np.full(4, 1790.0)}
    for _ in range(20):
        state = vehicle.step(state, control, 0.001)
    t0 = time.perf_counter()
    for _ in range(steps):
        state = vehicle.step(state, control, 0.001)
    return (time.perf_counter() - t0) / steps * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="xwing steps per repeat (rotorpy runs 1/10)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.steps < 100 or args.repeats < 1:
        print("bench_plant: --steps must be >= 100 and --repeats >= 1", file=sys.stderr)
        return 2
    ours, peer = [], []
    for r in range(args.repeats):
        ours.append(time_xwing(args.steps))
        p = time_rotorpy(max(100, args.steps // 10))
        if p is not None:
            peer.append(p)
        print(f"repeat {r + 1}/{args.repeats}: xwing {ours[-1]:.1f} us"
              + (f", rotorpy {peer[-1]:.1f} us" if peer else ""), file=sys.stderr)
    res = {"xwing_us_best": min(ours), "xwing_us_median": statistics.median(ours), "target_us": 40.0}
    if peer:
        res |= {"rotorpy_us_best": min(peer), "rotorpy_us_median": statistics.median(peer),
                "ratio_median": statistics.median(peer) / statistics.median(ours), "target_ratio": 15.0}
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"xwing plant step (every effect on): best {res['xwing_us_best']:.1f} us, "
              f"median {res['xwing_us_median']:.1f} us per 1 ms step (target < 40 us)")
        if peer:
            print(f"rotorpy Multirotor.step:           best {res['rotorpy_us_best']:.1f} us, "
                  f"median {res['rotorpy_us_median']:.1f} us")
            print(f"ratio rotorpy / xwing (medians):   {res['ratio_median']:.1f}x (target >= 15x)")
        else:
            print("rotorpy not installed: pip install -e '.[bench]' for the peer figure")
    return 0


if __name__ == "__main__":
    sys.exit(main())
