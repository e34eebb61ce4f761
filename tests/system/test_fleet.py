"""Simulated X-wings through a Zenoh router at once, and the death of the `xwing up` that owns them.

Real processes throughout: `xwing router`, `xwing up --vehicles 2` in client mode against it (two `xwing sim` +
two `xwing flight`, all Zenoh clients of the router), REST over real HTTP. The test watches the vehicles itself
through its own client session on the router, so it sees them while no gcs is running. Two vehicles, not
three: on the vehicle's class of computer (2 cores, ~4x slower than a desktop in plain Python) each simulated
vehicle needs about 0.6 of a core (bench/bench_fleet.py says how many a machine sustains).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import pytest
from gcs_rig import GcsRig, free_port

from flight.bus import Bus

pytestmark = pytest.mark.sitl

VEHICLES = ("x1", "x2")
# A different trajectory per vehicle: the status names the one each vehicle loaded.
MISSIONS = {
    "x1": {"builtin": "circle", "params": {"accel_g": 0.8, "radius": 1.5, "laps": 3.0, "altitude": 1.2}},
    "x2": {"builtin": "lemniscate", "params": {"size": 1.5, "speed": 1.2, "laps": 3.0, "altitude": 1.2}},
}


def _vehicle_processes(pids: list[int]) -> list[int]:
    """Of ``pids``, the vehicles' sim and flight processes (the gcs has planning workers beside them)."""
    out = []
    for k in pids:
        try:
            with open(f"/proc/{k}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if b"xwing" in argv and (b"sim" in argv or b"flight" in argv):
            out.append(k)
    return out


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _running(pid: int) -> bool:
    """Alive and not a zombie (an exited process waits for init to reap it: it runs nothing, holds nothing)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class Watch:
    """The test's own view of the vehicles: a Zenoh client of the router, independent of any gcs."""

    def __init__(self, router: str):
        self.bus = Bus("client", connect=[router])
        self.lock = threading.RLock()
        self.modes: dict[str, list[tuple[float, str]]] = {v: [] for v in VEHICLES}
        self.z: dict[str, list[tuple[float, float]]] = {v: [] for v in VEHICLES}
        self.err: dict[str, list[tuple[float, float]]] = {v: [] for v in VEHICLES}
        self.bus.subscribe("xwing/*/status", self._status)
        self.bus.subscribe("xwing/*/state", self._state)
        self.events: dict[str, list[tuple[float, str]]] = {v: [] for v in VEHICLES}
        self.bus.subscribe("xwing/*/events", self._event)

    def _event(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.events.setdefault(key.split("/")[1], []).append((time.monotonic(), json.loads(payload)["text"]))

    def _status(self, key: str, payload: bytes) -> None:
        vid, st = key.split("/")[1], json.loads(payload)
        with self.lock:
            m = self.modes.setdefault(vid, [])
            if not m or m[-1][1] != st["mode"]:
                m.append((time.monotonic(), st["mode"]))

    def _state(self, key: str, payload: bytes) -> None:
        vid, st, now = key.split("/")[1], json.loads(payload), time.monotonic()
        with self.lock:
            self.z.setdefault(vid, []).append((now, st["position"][2]))
            if st.get("position_error") is not None:
                self.err.setdefault(vid, []).append((now, st["position_error"]))

    def mode(self, vid: str) -> str | None:
        with self.lock:
            return self.modes[vid][-1][1] if self.modes.get(vid) else None

    def close(self) -> None:
        self.bus.close()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    home = tmp_path_factory.mktemp("fleet")
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router_log = open(home / "router.out", "wb")  # noqa: SIM115
    router = subprocess.Popen([sys.executable, "-m", "xwing", "router", "--listen", router_ep],
                              stdout=router_log, stderr=subprocess.STDOUT)
    time.sleep(1.0)
    rig = watch = None
    orphans: list[int] = []
    try:
        rig = GcsRig(home, vehicles=len(VEHICLES), router=router_ep)
        watch = Watch(router_ep)
        for vid in VEHICLES:
            rig.wait_vehicle(vid, timeout=60.0)
        yield {"rig": rig, "watch": watch, "router": router_ep, "home": home, "orphans": orphans}
    finally:
        if watch is not None:
            watch.close()
        if rig is not None:
            rig.close()
        for pid in orphans:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        time.sleep(1.0)
        router.terminate()
        router.wait(10)
        router_log.close()


def _get(c: httpx.Client, vid: str) -> dict:
    return c.get(f"/api/vehicles/{vid}").json()


def _wait(c: httpx.Client, vid: str, modes: tuple[str, ...], timeout: float) -> dict:
    end = time.monotonic() + timeout
    v = _get(c, vid)
    while time.monotonic() < end:
        v = _get(c, vid)
        if v["mode"] in modes:
            return v
        time.sleep(0.1)
    st = v.get("state") or {}
    raise AssertionError(f"{vid} not in {modes} within {timeout} s: {v['mode']}; events {v['events'][-5:]}; "
                         f"position {st.get('position')}, velocity {st.get('velocity')}, status {v.get('status')}")


def test_vehicles_fly_different_trajectories_and_commands_reach_only_their_vehicle(fleet):
    rig, watch = fleet["rig"], fleet["watch"]
    c = rig.http(rig.operator, "fleet")
    # Arm one: only that one arms.
    r = c.post("/api/vehicles/x2/arm")
    assert r.status_code == 200 and r.json()["mode"] == "armed", r.text
    time.sleep(0.6)
    assert [_get(c, v)["mode"] for v in VEHICLES] == ["disarmed", "armed"]
    r = c.post("/api/vehicles/x1/arm")
    assert r.status_code == 200 and r.json()["mode"] == "armed", r.text
    for vid in VEHICLES:
        assert c.post(f"/api/vehicles/{vid}/takeoff").status_code == 200
    for vid in VEHICLES:
        _wait(c, vid, ("hold",), 20.0)
    # Each vehicle loads its own trajectory; the other's stays as it was.
    for i, vid in enumerate(VEHICLES):
        here = _get(c, vid)["state"]["position"]
        r = c.post(f"/api/vehicles/{vid}/trajectory", json={**MISSIONS[vid], "start_at": here})
        assert r.status_code == 200 and r.json()["accepted"], r.text
        time.sleep(0.5)
        loaded = [_get(c, v)["status"]["trajectory"] for v in VEHICLES]
        assert loaded == [MISSIONS[v]["builtin"] if j <= i else None for j, v in enumerate(VEHICLES)], loaded
    # Start x1 alone: x2 keeps holding.
    assert c.post("/api/vehicles/x1/start").json()["mode"] == "tracking"
    time.sleep(1.0)
    assert [_get(c, v)["mode"] for v in VEHICLES] == ["tracking", "hold"]
    assert c.post("/api/vehicles/x2/start").json()["mode"] == "tracking"
    # Both fly at once; each within 20 cm of its own trajectory.
    # The errors as the vehicles publish them (100 Hz state), read from the test's own session on the router.
    t0 = time.monotonic()
    time.sleep(8.0)
    with watch.lock:
        errors = {v: [e for t, e in watch.err[v] if t > t0] for v in VEHICLES}
        modes = {v: [m for t, m in watch.modes[v] if t > t0] for v in VEHICLES}
    for v in VEHICLES:
        assert set(modes[v]) <= {"tracking"}, (v, modes[v], watch.events[v][-4:])  # both tracked throughout
        worst = max(errors[v] or [None])
        assert len(errors[v]) > 400 and worst < 0.20, (v, len(errors[v]), worst, watch.events[v][-4:])
    # The two are on different paths: their positions differ (both started from the same spot).
    pos = [_get(c, v)["state"]["position"] for v in VEHICLES]
    assert sum((a - b) ** 2 for a, b in zip(pos[0], pos[1], strict=True)) ** 0.5 > 0.3, pos


def test_sigkill_of_xwing_up_holds_the_vehicles_then_leaves_no_process(fleet):
    """The gcs dies with no goodbye: its vehicles go to failsafe hold on the heartbeat (0.5 s), then the
    processes it started stop on their own within 2 s (issue 14: they used to live on as orphans)."""
    rig, watch = fleet["rig"], fleet["watch"]
    c = rig.http(rig.operator, "fleet")
    for vid in VEHICLES:  # still tracking their 3 laps from the test above, or holding at the end
        assert _get(c, vid)["mode"] in ("tracking", "hold"), _get(c, vid)["mode"]
    kids = _children(rig.proc.pid)  # every process of it must go, the planning workers too
    assert len(_vehicle_processes(kids)) == 2 * len(VEHICLES), kids
    killed = time.monotonic()
    rig.proc.kill()
    rig.proc.wait(5)
    for vid in VEHICLES:
        end = time.monotonic() + 3.0
        while time.monotonic() < end and watch.mode(vid) != "failsafe-hold":
            time.sleep(0.02)
        with watch.lock:
            t_hold = next((t for t, m in watch.modes[vid] if m == "failsafe-hold" and t > killed), None)
        assert t_hold is not None and t_hold - killed < 0.5 + 0.1 + 0.3, (vid, t_hold and t_hold - killed)
    end = killed + 2.5
    while time.monotonic() < end and any(_running(k) for k in kids):
        time.sleep(0.05)
    gone = time.monotonic() - killed
    left = [k for k in kids if _running(k)]
    fleet["orphans"].extend(left)
    assert not left and gone <= 2.0 + 0.1, (left, gone)


def test_sigterm_stops_the_vehicle_processes_with_the_gcs(tmp_path):
    """docker stop and systemd send SIGTERM: the vehicles' processes (in their own sessions) must not be orphaned."""
    rig = GcsRig(tmp_path, vehicles=1)
    try:
        rig.wait_vehicle("x1", ready=False)
        kids = _children(rig.proc.pid)
        assert len(_vehicle_processes(kids)) == 2, kids
        rig.proc.send_signal(signal.SIGTERM)
        assert rig.proc.wait(20.0) == 0
        end = time.monotonic() + 10.0
        while time.monotonic() < end and any(os.path.exists(f"/proc/{k}") for k in kids):
            time.sleep(0.1)
        assert not [k for k in kids if os.path.exists(f"/proc/{k}")], "vehicle processes left running"
    finally:
        rig.close()
