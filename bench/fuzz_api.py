"""schemathesis against a real `xwing up` for a given time: the count of requests and of server errors.

    python bench/fuzz_api.py [--seconds 300] [--vehicles 1] [--examples 10] [--seed 1] [--json]

Every operation of the gcs's OpenAPI in turn, ``--examples`` generated requests each per round (a new seed
per round), with the operator token; numbers in bodies are swapped for NaN, Infinity, 1e308, 2**64 and
strings for 300-character ones, paths and NULs (tests/api_fuzz.py). With ``--vehicles 1`` every other round
sends the vehicle routes to the real simulated vehicle x1 (sim and flight processes): commands, uploads, sim
controls and airframe switches do what they say; its process restarts are counted at the end. Exit 1 if any
response was a 5xx or missing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402
from api_fuzz import fuzz  # noqa: E402
from gcs_rig import GcsRig  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--vehicles", type=int, default=1, help="simulated vehicles behind the gcs (0: none)")
    ap.add_argument("--examples", type=int, default=10, help="requests per operation per round")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as home:
        rig = GcsRig(Path(home), vehicles=args.vehicles, command="up" if args.vehicles else "gcs")
        try:
            if args.vehicles:
                rig.wait_vehicle("x1", timeout=90.0)
            t0 = time.monotonic()
            stats = fuzz(rig.url, rig.operator, args.seconds, examples=args.examples, seed=args.seed,
                         vid="x1" if args.vehicles else None)
            took = time.monotonic() - t0
            restarts = None
            if args.vehicles:
                procs = httpx.get(f"{rig.url}/api/vehicles", timeout=10).json()[0]["processes"]["processes"]
                restarts = {name: p["restarts"] for name, p in procs.items()}
        finally:
            rig.close()
    res = {"seconds": round(took, 1), "requests": stats.requests, "server_errors": stats.count_5xx,
           "statuses": dict(sorted(stats.statuses.items())), "undocumented": len(stats.undocumented),
           "unsendable": stats.unsendable, "operations": stats.operations, "vehicle_process_restarts": restarts}
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"fuzzed {took:.0f} s: {stats.summary()}")
        if restarts is not None:
            print(f"vehicle process restarts: {restarts}")
        for line in stats.server_errors + stats.dropped:
            print("SERVER ERROR", line)
        for line in stats.undocumented:
            print("UNDOCUMENTED", line)
    return 1 if stats.count_5xx else 0


if __name__ == "__main__":
    sys.exit(main())
