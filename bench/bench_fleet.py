"""How many simulated vehicles this machine flies in real time without missed control ticks.

    python bench/bench_fleet.py [--max 5] [--seconds 15] [--router] [--json]

For N = 1, 2, ... a real `xwing up --vehicles N` (gcs + per vehicle an `xwing sim` and an `xwing flight`
process) is started; every vehicle is armed, takes off and holds at 1.2 m; then for ``--seconds`` the bench
reads each simulator's own counters from its truth stream (``xwing/ID/truth``, 100 Hz):
- missed control ticks: 2 ms inner-loop periods, while armed, in which no new motor command had reached the
  FC emulator (the flight process late by at least one tick),
- resyncs: times the simulator fell more than 6 ms behind the wall clock,
- real-time factor: simulated seconds over wall seconds,
and each process's CPU share. N is sustained when every vehicle misses < 1 % of its ticks, no simulator
resynchronises and each runs at >= 0.99 of real time. The run stops at the first N not sustained.
``--router``: everything through an `xwing router` (all processes Zenoh clients), as the compose stack runs.

The peer in the same run: a bare Python loop paced at 1 kHz with time.sleep, the floor of any Python process
that steps a plant in real time; the ratio of a vehicle's CPU (sim + flight) to that floor is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import httpx  # noqa: E402
from gcs_rig import GcsRig, free_port  # noqa: E402

from flight.bus import Bus  # noqa: E402

TICK_MISS_LIMIT = 0.01
RT_FACTOR_FLOOR = 0.99


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def paced_loop_cpu(seconds: float = 3.0) -> float:
    """CPU share of a bare 1 kHz time.sleep-paced loop (a child process, like the simulators)."""
    code = ("import time\nt0=time.perf_counter()\nk=0\n"
            f"while k < {int(seconds * 1000)}:\n k+=1\n d=t0+k*1e-3-time.perf_counter()\n"
            " if d>0: time.sleep(d)\n")
    p = subprocess.Popen([sys.executable, "-c", code])
    t0 = time.monotonic()
    c = 0.0
    while p.poll() is None:
        try:
            c = cpu_seconds(p.pid)
        except (OSError, ValueError):
            break
        time.sleep(0.05)
    return c / max(time.monotonic() - t0, 1e-9)


class Counters:
    def __init__(self, endpoint: str, client: bool):
        self.bus = Bus("client" if client else "peer", connect=[endpoint])
        self.lock = threading.Lock()
        self.last: dict[str, tuple[float, dict]] = {}
        self.bus.subscribe("xwing/*/truth", self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.last[key.split("/")[1]] = (time.monotonic(), json.loads(payload))

    def snapshot(self) -> dict[str, tuple[float, dict]]:
        with self.lock:
            return dict(self.last)

    def close(self) -> None:
        self.bus.close()


def fly_n(n: int, seconds: float, router: str | None) -> dict:
    vids = [f"x{i + 1}" for i in range(n)]
    with tempfile.TemporaryDirectory() as home:
        rig = GcsRig(Path(home), vehicles=n, router=router)
        counters = None
        try:
            for v in vids:
                rig.wait_vehicle(v, timeout=90.0)
            c = rig.http(rig.operator, "bench")
            for v in vids:
                c.post(f"/api/vehicles/{v}/arm").raise_for_status()
                c.post(f"/api/vehicles/{v}/takeoff").raise_for_status()
            end = time.monotonic() + 40.0
            while time.monotonic() < end and any(c.get(f"/api/vehicles/{v}").json()["mode"] != "hold" for v in vids):
                time.sleep(0.2)
            modes = {v: c.get(f"/api/vehicles/{v}").json()["mode"] for v in vids}
            counters = Counters(router or rig.zenoh, client=router is not None)
            time.sleep(2.0)
            procs = httpx.get(f"{rig.url}/api/vehicles").json()
            pids = {(v["id"], name): int(p["pid"]) for v in procs for name, p in v["processes"]["processes"].items()}
            cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
            gcs0 = cpu_seconds(rig.proc.pid)
            a = counters.snapshot()
            t0 = time.monotonic()
            time.sleep(seconds)
            b = counters.snapshot()
            dt = time.monotonic() - t0
            cpu = {f"{k[0]}-{k[1]}": (cpu_seconds(p) - cpu0[k]) / dt for k, p in pids.items()}
            gcs_cpu = (cpu_seconds(rig.proc.pid) - gcs0) / dt
            final = {v: c.get(f"/api/vehicles/{v}").json()["mode"] for v in vids}
        finally:
            if counters is not None:
                counters.close()
            rig.close()
    per = {}
    for v in vids:
        if v not in a or v not in b:
            per[v] = {"missing": True}
            continue
        (wa, ta), (wb, tb) = a[v], b[v]
        ticks = tb["control_ticks"] - ta["control_ticks"]
        per[v] = {"ticks": ticks, "missed": tb["stale_ticks"] - ta["stale_ticks"],
                  "missed_share": (tb["stale_ticks"] - ta["stale_ticks"]) / max(ticks, 1),
                  "resyncs": tb["overruns"] - ta["overruns"], "rt_factor": (tb["t"] - ta["t"]) / (wb - wa),
                  "mode_before": modes[v], "mode_after": final[v]}
    ok = all(not p.get("missing") and p["missed_share"] < TICK_MISS_LIMIT and p["resyncs"] == 0
             and p["rt_factor"] >= RT_FACTOR_FLOOR and p["mode_after"] == "hold" for p in per.values())
    vehicle_cpu = sum(cpu.values()) / n
    return {"vehicles": n, "sustained": ok, "per_vehicle": per, "cpu": cpu, "gcs_cpu": gcs_cpu,
            "cpu_per_vehicle": vehicle_cpu}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max", type=int, default=5, help="largest fleet to try (default 5)")
    ap.add_argument("--seconds", type=float, default=15.0, help="measurement window per fleet size [s]")
    ap.add_argument("--router", action="store_true", help="through an `xwing router`, every process a client")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    floor = paced_loop_cpu()
    router_proc = None
    router = None
    if args.router:
        router = f"tcp/127.0.0.1:{free_port()}"
        router_proc = subprocess.Popen([sys.executable, "-m", "xwing", "router", "--listen", router],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        time.sleep(1.0)
    runs = []
    try:
        for n in range(1, args.max + 1):
            r = fly_n(n, args.seconds, router)
            runs.append(r)
            if not args.json:
                worst = max((p.get("missed_share", 1.0) for p in r["per_vehicle"].values()), default=1.0)
                rt = min((p.get("rt_factor", 0.0) for p in r["per_vehicle"].values()), default=0.0)
                rs = sum(p.get("resyncs", 0) for p in r["per_vehicle"].values())
                print(f"{n} vehicle(s): {'sustained' if r['sustained'] else 'NOT sustained'}: worst missed ticks "
                      f"{100 * worst:.2f} %, slowest real-time factor {rt:.3f}, resyncs {rs}; CPU per vehicle "
                      f"{100 * r['cpu_per_vehicle']:.0f} % of a core (sim + flight), gcs {100 * r['gcs_cpu']:.0f} %",
                      flush=True)
            if not r["sustained"]:
                break
    finally:
        if router_proc is not None:
            router_proc.terminate()
            router_proc.wait(10)
    best = max((r["vehicles"] for r in runs if r["sustained"]), default=0)
    res = {"cores": os.cpu_count(), "router": args.router, "sustained_vehicles": best, "runs": runs,
           "paced_loop_cpu": floor,
           "vehicle_cpu_over_paced_loop": runs[0]["cpu_per_vehicle"] / floor if runs and floor > 0 else None}
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"sustained in real time on {os.cpu_count()} cores: {best} simulated vehicle(s)"
          f"{' through a router' if args.router else ''}")
    if res["vehicle_cpu_over_paced_loop"]:
        print(f"peer: a bare 1 kHz paced Python loop takes {100 * floor:.1f} % of a core; one vehicle (sim + flight) "
              f"{res['vehicle_cpu_over_paced_loop']:.1f}x that")
    return 0


if __name__ == "__main__":
    sys.exit(main())
