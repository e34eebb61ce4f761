"""Minimum-snap speed: xwing's banded solver against minsnap-trajectories in the same run.

    python bench/bench_minsnap.py [--repeats R] [--json]

Fixed segment times, 3 axes, random waypoints: N = 50 and N = 1000 for xwing; the peer
(minsnap-trajectories, `pip install -e '.[bench]'`, closed-form Bry & Roy solver, degree 7, snap minimised,
num_continuous_orders=4, at rest at both ends as xwing's default: the same C6 problem) at N = 50 and
N = 200 (its N = 1000 takes minutes).
Also: time allocation for N = 50 (xwing only). Both answers are compared for agreement. Times are the
median of R runs; compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from flight.traj import minsnap


def _problem(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    points = np.cumsum(rng.normal(size=(n + 1, 3)), axis=0)
    durations = rng.uniform(0.5, 2.0, size=n)
    return points, durations


def _median_ms(fn, repeats: int) -> float:
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print("bench_minsnap: --repeats must be >= 1", file=sys.stderr)
        return 2
    res: dict = {}
    for n in (50, 1000):
        pts, T = _problem(n)
        res[f"xwing_fixed_N{n}_ms"] = _median_ms(lambda pts=pts, T=T: minsnap.solve(pts, T), args.repeats)
    pts, T = _problem(50)
    res["xwing_allocation_N50_ms"] = _median_ms(lambda: minsnap.allocate(pts, 3.0, 5.0), max(1, args.repeats // 2))
    try:
        import minsnap_trajectories as ms
    except ImportError:
        ms = None
    if ms is not None:
        for n in (50, 200):
            pts, T = _problem(n)
            times = np.concatenate([[0.0], np.cumsum(T)])
            rest = {"velocity": np.zeros(3), "acceleration": np.zeros(3), "jerk": np.zeros(3)}
            refs = [ms.Waypoint(time=float(times[i]), position=pts[i], **(rest if i in (0, n) else {}))
                    for i in range(n + 1)]

            def peer(refs=refs):
                return ms.generate_trajectory(refs, degree=7, idx_minimized_orders=4, num_continuous_orders=4,
                                              algorithm="closed-form")

            res[f"peer_fixed_N{n}_ms"] = _median_ms(peer, max(1, args.repeats if n == 50 else 2))
            if n == 50:
                # Agreement: sample both at the segment midpoints.
                ours = minsnap.solve(pts, T)
                tr = peer()
                mids = times[:-1] + T / 2
                theirs = ms.compute_trajectory_derivatives(tr, mids, 1)[0]
                res["max_position_difference_m"] = float(np.max(np.abs(ours.sample(mids, 0)[0] - theirs)))
            res[f"ratio_N{n}"] = res[f"peer_fixed_N{n}_ms"] / (res[f"xwing_fixed_N{n}_ms"] if n == 50 else
                                                              _median_ms(lambda pts=pts, T=T: minsnap.solve(pts, T),
                                                                         args.repeats))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"xwing fixed times, 3 axes:   N=50 {res['xwing_fixed_N50_ms']:.2f} ms (target <= 2), "
          f"N=1000 {res['xwing_fixed_N1000_ms']:.2f} ms (target <= 20)")
    print(f"xwing time allocation, N=50: {res['xwing_allocation_N50_ms']:.1f} ms (target <= 200)")
    if ms is not None:
        print(f"minsnap-trajectories:        N=50 {res['peer_fixed_N50_ms']:.1f} ms, "
              f"N=200 {res['peer_fixed_N200_ms']:.1f} ms")
        print(f"ratio peer / xwing:          N=50 {res['ratio_N50']:.0f}x (target >= 15x), "
              f"N=200 {res['ratio_N200']:.0f}x")
        print(f"answers agree to             {res['max_position_difference_m']:.2e} m")
    else:
        print("minsnap-trajectories not installed: pip install -e '.[bench]' for the peer figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
