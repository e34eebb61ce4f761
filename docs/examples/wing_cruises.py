"""The wing-borne cruise table of docs/controller.md ("Transitions planned through the wing model"): the five
straight cruises of issue 16 flown from hover and back with the incremental guidance, seeds 0-3, and the quad's
straight cruise at the same speeds; one lockstep run each, on every core. Prints a line per run and writes all
results to the file given (default wing_cruises.json). About 5 minutes on two slow cores.

    python docs/examples/wing_cruises.py out.json

Run it after any change to the guidance or the transition planner: the wing-borne cruise is sensitive to both
(docs/controller.md lists settings that each turned working cruises into departures).
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor

from sim.lab.experiment import ExperimentSpec, run

CASES = [("xwing-naca0015", 12.0), ("xwing-naca0015", 14.0), ("xwing-ag25", 10.0), ("xwing-ag25", 12.0),
         ("xwing-ag25", 14.0)]
SEEDS = range(4)


def fly(job):
    airframe, speed, seed = job
    params = {} if airframe == "quad" else {"wing_guidance": True}
    r = run(ExperimentSpec(name="cruise", airframe=airframe, speed=speed, distance=40.0, seed=seed, params=params))
    return airframe, speed, seed, r.as_dict()


def line(airframe, speed, seed, r) -> str:
    e = r["extra"]
    tr = e.get("transition") or {}
    end = e.get("crash") or (e["left_tracking"]["mode"] if e.get("left_tracking") else "")
    return (f"{airframe:15s} {speed:4.0f} m/s seed {seed}: RMS {100 * r['rms_position_error']:6.1f} cm, "
            f"{r['mean_power']:4.0f} W, lift {100 * r['wing_lift_share']:3.0f} %, {r['energy_per_metre'] or 0:5.1f} J/m"
            f" | whole run {100 * e['whole_max_error']:6.1f} cm, altitude {100 * e['whole_max_altitude_error']:5.1f} cm"
            f" (from the line {100 * e.get('whole_max_height_deviation', 0.0):5.1f} cm)"
            f" | up {tr.get('up_distance', 0):3.0f} m, down {tr.get('down_distance', 0):3.0f} m {end}")


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "wing_cruises.json"
    jobs = [(a, v, s) for a, v in CASES for s in SEEDS] + [("quad", v, 0) for v in (10.0, 12.0, 14.0)]
    results = []
    with ProcessPoolExecutor() as pool:
        for airframe, speed, seed, r in pool.map(fly, jobs):
            print(line(airframe, speed, seed, r), flush=True)
            results.append({"airframe": airframe, "speed": speed, "seed": seed, **r})
    with open(out, "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
