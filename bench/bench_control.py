"""Controller step and lockstep closed loop: xwing against rotorpy in the same run.

    python bench/bench_control.py [--ticks N] [--repeats R] [--json]

1. Controller step (estimator excluded): ``flight.control.Controller.update`` for the baseline X-wing on a
   3 g circle reference, in the saturated regime the circle drives it into, against rotorpy's
   ``SE3Control.update`` (its Hummingbird, `pip install -e '.[bench]'`). Median over R repeats of N calls.
2. Lockstep closed loop: the 3 g circle experiment (plant at 1 kHz, estimator and controller at 500 Hz,
   noise, delays and metrics on), reported as a real-time factor (median of at least three runs), beside
   rotorpy's own closed loop (its Multirotor + SE3Control at 1 kHz over a circle of the same duration).
3. Wing-borne tick: ``Controller.update`` with ``wing_guidance`` timed tick by tick while it holds the AG25's
   12 m/s trim in closed loop (sim/lab/trimhold.py, noise on), median and p99, beside the same hold with the
   thesis's feedforward 6.3 (the default controller; it leaves the trim, but its tick is the quad's cost).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def time_ours(ticks: int) -> float:
    from flight.airframe import get_airframe
    from flight.control.controller import Controller
    from flight.traj import builtins

    af = get_airframe("xwing-naca0015")
    ctrl = Controller(af)
    traj = builtins.circle(accel_g=3.0, radius=2.5, laps=3)
    refs = [traj.reference(5.0 + 0.002 * i) for i in range(ticks)]
    k = af.thrust_map.krpm_for_thrust(19.0)
    upd = ctrl.update
    t0 = time.perf_counter()
    for i in range(ticks):
        r = refs[i]
        upd(r.position, r.velocity, (0.95, 0.2, 0.1, 0.2), (0.1, -2.0, 1.0), (0.4, 0.3, 30.0), (k, k, k, k), 23.0, r)
    return (time.perf_counter() - t0) / ticks * 1e6


def time_rotorpy_controller(ticks: int) -> float | None:
    try:
        import numpy as np
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.hummingbird_params import quad_params
    except ImportError:
        return None
    c = SE3Control(quad_params)
    state = {"x": np.array([1.0, 0.2, 1.5]), "v": np.array([0.1, 2.0, 0.0]), "q": np.array([0.2, 0.1, 0.2, 0.95]),
             "w": np.array([0.1, -2.0, 1.0])}
    flat = {"x": np.array([1.0, 0.0, 1.5]), "x_dot": np.array([0.0, 2.0, 0.0]), "x_ddot": np.array([-3.0, 0, 0]),
            "x_dddot": np.zeros(3), "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0}
    c.update(0.0, state, flat)
    t0 = time.perf_counter()
    for i in range(ticks):
        c.update(i * 0.002, state, flat)
    return (time.perf_counter() - t0) / ticks * 1e6


def lockstep_factor() -> float:
    from sim.lab.experiment import ExperimentSpec, run

    return run(ExperimentSpec(name="circle", controller="indi", accel_g=3.0, radius=2.5, laps=3)).realtime_factor


def wing_tick_us(params: dict, seconds: float = 3.0) -> tuple[float, float]:
    """(median, p99) of Controller.update [us] over a closed-loop hold of the AG25's 12 m/s trim."""
    from flight.control.controller import Controller
    from sim.lab.trimhold import hold

    times = []
    upd = Controller.update

    def timed(self, *a, **k):
        t0 = time.perf_counter()
        out = upd(self, *a, **k)
        times.append(time.perf_counter() - t0)
        return out

    Controller.update = timed
    try:
        hold("xwing-ag25", 12.0, params, seconds=seconds)
    finally:
        Controller.update = upd
    times.sort()
    return 1e6 * times[len(times) // 2], 1e6 * times[int(0.99 * (len(times) - 1))]


def rotorpy_loop_factor(sim_seconds: float = 3.0) -> float | None:
    try:
        import numpy as np
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    v = Multirotor(quad_params, aero=True)
    c = SE3Control(quad_params)
    state = {"x": np.array([1.0, 0, 1.5]), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, 1788.53)}
    n = int(sim_seconds / 0.001)
    t0 = time.perf_counter()
    for i in range(n):
        t = i * 0.001
        flat = {"x": np.array([np.cos(t), np.sin(t), 1.5]), "x_dot": np.array([-np.sin(t), np.cos(t), 0.0]),
                "x_ddot": np.array([-np.cos(t), -np.sin(t), 0.0]), "x_dddot": np.zeros(3), "x_ddddot": np.zeros(3),
                "yaw": 0.0, "yaw_dot": 0.0}
        u = c.update(t, state, flat)
        state = v.step(state, u, 0.001)
    return sim_seconds / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.ticks < 100 or args.repeats < 1:
        print("bench_control: --ticks must be >= 100 and --repeats >= 1", file=sys.stderr)
        return 2
    ours = [time_ours(args.ticks) for _ in range(args.repeats)]
    peer = [p for p in (time_rotorpy_controller(max(100, args.ticks // 4)) for _ in range(args.repeats)) if p]
    # At least three closed-loop runs: one run on these shared machines can be off by a third.
    lock = [lockstep_factor() for _ in range(max(3, args.repeats // 2))]
    res = {"controller_us_median": statistics.median(ours), "controller_target_us": 20.0,
           "lockstep_realtime_factor_median": statistics.median(lock), "lockstep_realtime_factor_best": max(lock),
           "lockstep_target": 20.0}
    wing = [wing_tick_us({"wing_guidance": True}) for _ in range(args.repeats)]
    quad = [wing_tick_us({}) for _ in range(args.repeats)]
    res["wing_guidance_tick_us_median"] = statistics.median(w[0] for w in wing)
    res["wing_guidance_tick_us_p99"] = statistics.median(w[1] for w in wing)
    res["feedforward_tick_us_median"] = statistics.median(q[0] for q in quad)
    res["feedforward_tick_us_p99"] = statistics.median(q[1] for q in quad)
    if peer:
        res["rotorpy_se3_us_median"] = statistics.median(peer)
        res["controller_ratio"] = res["rotorpy_se3_us_median"] / res["controller_us_median"]
        rp = rotorpy_loop_factor()
        res["rotorpy_closed_loop_realtime_factor"] = rp
        res["lockstep_ratio"] = res["lockstep_realtime_factor_median"] / rp if rp else None
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"wing-borne tick (AG25 12 m/s hold): wing_guidance {res['wing_guidance_tick_us_median']:.0f} us "
          f"median, {res['wing_guidance_tick_us_p99']:.0f} us p99; 6.3 {res['feedforward_tick_us_median']:.0f} / "
          f"{res['feedforward_tick_us_p99']:.0f} us: "
          f"{res['wing_guidance_tick_us_median'] / res['feedforward_tick_us_median']:.1f}x the quad's tick")
    print(f"xwing controller step:       {res['controller_us_median']:.1f} us (target <= 20 us, estimator excluded)")
    if peer:
        print(f"rotorpy SE3Control.update:   {res['rotorpy_se3_us_median']:.1f} us")
        print(f"ratio:                       {res['controller_ratio']:.1f}x (target >= 9x)")
    print(f"xwing lockstep 3 g circle:   {res['lockstep_realtime_factor_median']:.1f}x real time, "
          f"median of {len(lock)} (best {res['lockstep_realtime_factor_best']:.1f}x; target >= 20x)")
    if peer and res.get("rotorpy_closed_loop_realtime_factor"):
        print(f"rotorpy closed loop (1 kHz): {res['rotorpy_closed_loop_realtime_factor']:.2f}x real time; "
              f"xwing {res['lockstep_ratio']:.0f}x faster")
    return 0


if __name__ == "__main__":
    sys.exit(main())
