"""Ground server: state age to browser-side WebSocket viewers, and the gcs's CPU share.

    python bench/bench_gcs.py [--seconds S] [--viewers N] [--json]

A real `xwing up` (gcs + one simulated vehicle: sim and flight processes) is started. Then:
1. State age: N WebSocket viewers (default 10) at 50 Hz each on ``/api/vehicles/x1/stream``; the age of each
   state frame is the receive time minus the flight process's publish time (the message's ``wall``; one
   machine, one clock). The peer in the same run: a direct Zenoh subscriber to ``xwing/x1/state``, the floor
   any gcs adds its latency to. Target: p99 <= 50 ms. Meanwhile the operator's console polls its vehicle
   over REST at 10 Hz (its p99, issue 14's target <= 100 ms) and the sim's real-time factor is read off its
   truth messages (target >= 0.98).
2. CPU: the gcs process's CPU time over S seconds with 3 viewers, as a share of one core (target <= 25 %),
   beside the flight process's own share in the same window.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402
import websockets  # noqa: E402
from gcs_rig import GcsRig, ws_auth  # noqa: E402

from flight.bus import Bus  # noqa: E402


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


async def viewers(rig: GcsRig, n: int, seconds: float) -> list[list[float]]:
    url = f"ws://127.0.0.1:{rig.port}/api/vehicles/x1/stream?rate=50"

    async def one() -> list[float]:
        ages = []
        async with websockets.connect(url, origin=rig.url, max_queue=None, **ws_auth(rig.viewer)) as ws:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                msg = await asyncio.wait_for(ws.recv(), 5)
                now = time.time()
                if '"kind":"state"' in msg or '"kind": "state"' in msg:
                    ages.append(now - json.loads(msg)["wall"])
        return ages

    return await asyncio.gather(*(one() for _ in range(n)))


def zenoh_peer(rig: GcsRig, seconds: float, truth: list | None = None) -> list[float]:
    """State ages seen by a direct Zenoh subscriber (the peer); ``truth`` gets (monotonic s, plant s) of the sim's
    truth messages (the sim's real-time factor)."""
    ages: list[float] = []
    bus = Bus(connect=[rig.zenoh])
    bus.subscribe("xwing/x1/state", lambda _k, p: ages.append(time.time() - json.loads(p)["wall"]))
    if truth is not None:
        bus.subscribe("xwing/x1/truth", lambda _k, p: truth.append((time.monotonic(), json.loads(p)["t"])))
    time.sleep(seconds)
    bus.close()
    return ages


def operator_rest(rig: GcsRig, seconds: float, out: list[float]) -> None:
    """The operator's console polling its vehicle at 10 Hz meanwhile: each request's latency [s]."""
    with rig.http(rig.operator, "bench-operator") as c:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.monotonic()
            c.get("/api/vehicles/x1")
            out.append(time.monotonic() - t0)
            time.sleep(max(0.0, 0.1 - (time.monotonic() - t0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--viewers", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as home:
        rig = GcsRig(Path(home), scene=True)
        try:
            rig.wait_vehicle("x1")
            time.sleep(2.0)
            peer: list[float] = []
            truth: list[tuple[float, float]] = []
            rest: list[float] = []
            th = threading.Thread(target=lambda: peer.extend(zenoh_peer(rig, args.seconds, truth)))
            op = threading.Thread(target=operator_rest, args=(rig, args.seconds, rest))
            th.start()
            op.start()
            per_viewer = asyncio.run(viewers(rig, args.viewers, args.seconds))
            th.join()
            op.join()
            ages = [a for v in per_viewer for a in v]
            # CPU with 3 viewers.
            vehicle = httpx.get(f"{rig.url}/api/vehicles").json()[0]
            flight_pid = int(vehicle["processes"]["processes"]["flight"]["pid"])
            c0, f0, t0 = cpu_seconds(rig.proc.pid), cpu_seconds(flight_pid), time.monotonic()
            asyncio.run(viewers(rig, 3, args.seconds))
            dt = time.monotonic() - t0
            gcs_cpu = (cpu_seconds(rig.proc.pid) - c0) / dt
            flight_cpu = (cpu_seconds(flight_pid) - f0) / dt
        finally:
            rig.close()
    res = {
        "viewers": args.viewers, "seconds": args.seconds,
        "state_frames_per_viewer": statistics.median(len(v) for v in per_viewer) / args.seconds,
        "zenoh_state_frames_per_s": len(peer) / args.seconds,
        "ws_age_p50_ms": 1e3 * pct(ages, 0.5), "ws_age_p99_ms": 1e3 * pct(ages, 0.99),
        "zenoh_age_p50_ms": 1e3 * pct(peer, 0.5), "zenoh_age_p99_ms": 1e3 * pct(peer, 0.99),
        "gcs_cpu_share_3_viewers": gcs_cpu, "flight_cpu_share": flight_cpu,
    }
    res["p99_ratio_ws_over_zenoh"] = res["ws_age_p99_ms"] / res["zenoh_age_p99_ms"]
    res["operator_rest_p50_ms"], res["operator_rest_p99_ms"] = 1e3 * pct(rest, 0.5), 1e3 * pct(rest, 0.99)
    res["sim_realtime_factor"] = ((truth[-1][1] - truth[0][1]) / (truth[-1][0] - truth[0][0])
                                  if len(truth) > 1 else float("nan"))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"state to {args.viewers} WebSocket viewers: {res['state_frames_per_viewer']:.1f} frames/s each (source "
          f"{res['zenoh_state_frames_per_s']:.0f}/s), age p50 {res['ws_age_p50_ms']:.1f} ms, "
          f"p99 {res['ws_age_p99_ms']:.1f} ms (target p99 <= 50 ms)")
    print(f"direct Zenoh subscriber (peer):   age p50 {res['zenoh_age_p50_ms']:.1f} ms, "
          f"p99 {res['zenoh_age_p99_ms']:.1f} ms; ratio of p99s {res['p99_ratio_ws_over_zenoh']:.1f}x")
    print(f"meanwhile: the operator's REST p50 {res['operator_rest_p50_ms']:.1f} ms, p99 "
          f"{res['operator_rest_p99_ms']:.1f} ms (target <= 100 ms); the sim's real-time factor "
          f"{res['sim_realtime_factor']:.3f} (target >= 0.98)")
    print(f"gcs CPU with 3 viewers: {100 * gcs_cpu:.1f} % of one core (target <= 25 %); "
          f"the flight process in the same window: {100 * flight_cpu:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
