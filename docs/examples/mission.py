"""A scripted mission through the ground server's REST API: take off, fly a figure 8, land.

    xwing up --no-browser &                       # prints the console URL with ?token=OPERATOR_TOKEN
    XWING_TOKEN=OPERATOR_TOKEN python docs/examples/mission.py [--url http://127.0.0.1:8000] [--vehicle x1]

Every refusal raises gcs.client.GcsError with the server's reason; the script then lands the vehicle.
"""

from __future__ import annotations

import argparse
import sys

from gcs.client import Client, GcsError


def main() -> int:
    ap = argparse.ArgumentParser(description="take off, fly a figure 8, land")
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--vehicle", default="x1")
    ap.add_argument("--size", type=float, default=1.5, help="figure-8 half-width [m]")
    ap.add_argument("--speed", type=float, default=1.5, help="speed along the figure 8 [m/s]")
    args = ap.parse_args()
    vid = args.vehicle
    with Client(args.url) as c:
        c.wait_ready(vid, timeout=60)
        plan = c.plan(builtin="figure8", params={"size": args.size, "speed": args.speed, "laps": 1})
        r = plan["report"]
        print(f"figure 8: {plan['duration']:.1f} s, peak {r['peak_speed']:.1f} m/s, {r['peak_accel_g']:.2f} g, "
              f"thrust {100 * r['peak_thrust_share']:.0f} % of max")
        if not r["feasible"]:
            print("infeasible:", *(v["message"] for v in r["violations"]), sep="\n  ")
            return 1
        c.arm(vid)
        try:
            c.takeoff(vid)
            c.wait_mode(vid, "hold", timeout=20)
            errors = []
            c.upload(vid, start_here=True, builtin="figure8",
                     params={"size": args.size, "speed": args.speed, "laps": 1})
            c.start(vid)
            c.wait_mode(vid, "tracking", timeout=5)
            while c.mode(vid) == "tracking":
                errors.append(c.metrics(vid)["position_error"])
            print(f"tracked: {len(errors)} samples, max position error {100 * max(errors):.1f} cm")
        except GcsError as err:
            print(f"refused: {err}", file=sys.stderr)
            return 1
        finally:
            if c.mode(vid) not in ("disarmed", "killed"):
                c.land(vid)
                c.wait_mode(vid, "disarmed", timeout=40)
        m = c.metrics(vid)
        print(f"landed: battery {m['battery_voltage']:.2f} V, energy {m['energy'] / 1000:.1f} kJ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
