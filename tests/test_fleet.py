"""Three simulated X-wings through a Zenoh router at once, and a gcs restart under them.

Real processes throughout: `xwing router`, `xwing up --vehicles 3` in client mode against it (three `xwing sim` +
three `xwing flight`, all Zenoh clients of the router), REST over real HTTP. The test watches the vehicles itself
through its own client session on the router, so it sees them while no gcs is running.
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

VEHICLES = ("x1", "x2", "x3")
# A different trajectory per vehicle: the status names the one each vehicle loaded.
MISSIONS = {
    "x1": {"builtin": "circle", "params": {"accel_g": 0.8, "radius": 1.5, "laps": 3.0, "altitude": 1.2}},
    "x2": {"builtin": "lemniscate", "params": {"size": 1.5, "speed": 1.2, "laps": 3.0, "altitude": 1.2}},
    "x3": {"builtin": "figure8", "params": {"size": 1.5, "speed": 1.2, "laps": 3.0, "altitude": 1.2}},
}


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
    router = subprocess.Popen([sys.executable, "-m", "gcs.cli", "router", "--listen", router_ep],
                              stdout=router_log, stderr=subprocess.STDOUT)
    time.sleep(1.0)
    rig = watch = None
    orphans: list[int] = []
    try:
        rig = GcsRig(home, vehicles=3, router=router_ep)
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


def test_three_vehicles_fly_different_trajectories_and_commands_reach_only_their_vehicle(fleet):
    rig, watch = fleet["rig"], fleet["watch"]
    c = rig.http(rig.operator, "fleet")
    # Arm one: only that one arms.
    r = c.post("/api/vehicles/x2/arm")
    assert r.status_code == 200 and r.json()["mode"] == "armed", r.text
    time.sleep(0.6)
    assert [_get(c, v)["mode"] for v in VEHICLES] == ["disarmed", "armed", "disarmed"]
    for vid in ("x1", "x3"):
        r = c.post(f"/api/vehicles/{vid}/arm")
        assert r.status_code == 200 and r.json()["mode"] == "armed", r.text
    for vid in VEHICLES:
        assert c.post(f"/api/vehicles/{vid}/takeoff").status_code == 200
    for vid in VEHICLES:
        _wait(c, vid, ("hold",), 20.0)
    # Each vehicle loads its own trajectory; the others' stay as they were.
    for i, vid in enumerate(VEHICLES):
        here = _get(c, vid)["state"]["position"]
        r = c.post(f"/api/vehicles/{vid}/trajectory", json={**MISSIONS[vid], "start_at": here})
        assert r.status_code == 200 and r.json()["accepted"], r.text
        time.sleep(0.5)
        loaded = [_get(c, v)["status"]["trajectory"] for v in VEHICLES]
        assert loaded == [MISSIONS[v]["builtin"] if j <= i else None for j, v in enumerate(VEHICLES)], loaded
    # Start x1 alone: x2 and x3 keep holding.
    assert c.post("/api/vehicles/x1/start").json()["mode"] == "tracking"
    time.sleep(1.0)
    assert [_get(c, v)["mode"] for v in VEHICLES] == ["tracking", "hold", "hold"]
    for vid in ("x2", "x3"):
        assert c.post(f"/api/vehicles/{vid}/start").json()["mode"] == "tracking"
    # All three fly at once; each within 20 cm of its own trajectory (2 cores for 3 real-time sims + flights).
    # The errors as the vehicles publish them (100 Hz state), read from the test's own session on the router.
    t0 = time.monotonic()
    time.sleep(8.0)
    with watch.lock:
        errors = {v: [e for t, e in watch.err[v] if t > t0] for v in VEHICLES}
        modes = {v: [m for t, m in watch.modes[v] if t > t0] for v in VEHICLES}
    for v in VEHICLES:
        assert set(modes[v]) <= {"tracking"}, (v, modes[v], watch.events[v][-4:])  # all three tracked throughout
        worst = max(errors[v] or [None])
        assert len(errors[v]) > 400 and worst < 0.20, (v, len(errors[v]), worst, watch.events[v][-4:])
    # The three are on different paths: their positions differ (all started from the same spot).
    pos = [_get(c, v)["state"]["position"] for v in VEHICLES]
    assert min(sum((a - b) ** 2 for a, b in zip(pos[i], pos[j], strict=True)) ** 0.5
               for i in range(3) for j in range(i + 1, 3)) > 0.3, pos
    # Land x3 alone.
    assert c.post("/api/vehicles/x3/land").status_code == 200
    time.sleep(1.0)
    assert [_get(c, v)["mode"] for v in VEHICLES][:2] == ["tracking", "tracking"]
    assert _get(c, "x3")["mode"] in ("landing", "disarmed")


def test_a_gcs_restart_leaves_the_vehicles_flying_and_the_new_gcs_picks_them_up(fleet):
    rig, watch = fleet["rig"], fleet["watch"]
    c = rig.http(rig.operator, "fleet")
    for vid in ("x1", "x2"):  # still tracking their 3 laps from the test above, or holding at the end
        assert _get(c, vid)["mode"] in ("tracking", "hold"), _get(c, vid)["mode"]
    # The gcs dies (SIGKILL: no goodbye). Its vehicle processes are in their own sessions and keep running.
    fleet["orphans"].extend(p for p in _children(rig.proc.pid))
    assert len(fleet["orphans"]) == 6, fleet["orphans"]
    killed = time.monotonic()
    rig.proc.kill()
    rig.proc.wait(5)
    # The heartbeat failsafe: hold within 0.5 s of the last heartbeat (+ one 5 Hz status period here).
    for vid in ("x1", "x2"):
        end = time.monotonic() + 3.0
        while time.monotonic() < end and watch.mode(vid) != "failsafe-hold":
            time.sleep(0.02)
        with watch.lock:
            t_hold = next(t for t, m in watch.modes[vid] if m == "failsafe-hold" and t > killed)
        assert t_hold - killed < 0.5 + 0.1 + 0.3, (vid, t_hold - killed)
    # A new gcs on the same home (tokens) and router, without vehicles of its own, finds all three. Niced: on
    # this one 2-core machine its cold start (a core for ~2 s) would otherwise starve the six real-time
    # vehicle processes, which on the real system run on their own computers.
    rig2 = GcsRig(fleet["home"], vehicles=0, router=fleet["router"], command="gcs", nice=10)
    try:
        c2 = rig2.http(rig2.operator, "fleet-2")
        end = time.monotonic() + 20.0
        online = []
        while time.monotonic() < end:
            online = sorted(v["id"] for v in c2.get("/api/vehicles").json() if v["online"])
            if online == list(VEHICLES):
                break
            time.sleep(0.2)
        assert online == list(VEHICLES)
        # Still in the air through it all: holding, then landing slowly if the new gcs took longer than the
        # failsafe's 5 s (a cold start on a loaded 2-core machine can); never killed, never dropped.
        with watch.lock:
            for vid in ("x1", "x2"):
                after = [(t, m) for t, m in watch.modes[vid] if t > killed]
                assert {m for _, m in after} <= {"failsafe-hold", "failsafe-land"}, (vid, after)
                t_land = next((t for t, m in after if m == "failsafe-land"), None)
                if t_land is not None:
                    t_hold = next(t for t, m in after if m == "failsafe-hold")
                    why = [(round(t - killed, 2), text) for t, text in watch.events[vid] if t > killed - 1.0]
                    assert t_land - t_hold > 5.0 - 0.3, (vid, t_land - t_hold, why)
                held = [z for t, z in watch.z[vid] if t > killed and (t_land is None or t < t_land)]
                why = [(round(t - killed, 2), text) for t, text in watch.events[vid] if t > killed - 1.0]
                why.append([(round(t - killed, 2), round(z, 2)) for t, z in watch.z[vid] if t > killed][::20])
                assert len(held) > 100 and min(held) > 0.6, (vid, len(held), min(held or [None]), why)
        # The new gcs commands them: land both; x3 stays landed, untouched.
        for vid in ("x1", "x2"):
            r = c2.post(f"/api/vehicles/{vid}/land")
            assert r.status_code == 200, r.text
        for vid in VEHICLES:
            try:
                _wait(c2, vid, ("disarmed",), 30.0)
            except AssertionError as err:  # what the test's own session saw of this vehicle since the kill
                with watch.lock:
                    seen = [(round(t - killed, 2), text) for t, text in watch.events[vid] if t > killed - 30.0]
                    z = [(round(t - killed, 1), round(h, 2)) for t, h in watch.z[vid] if t > killed][::50]
                raise AssertionError(f"{err}; events seen {seen}; z {z}") from None
    finally:
        rig2.close()


def test_sigterm_stops_the_vehicle_processes_with_the_gcs(tmp_path):
    """docker stop and systemd send SIGTERM: the vehicles' processes (in their own sessions) must not be orphaned."""
    rig = GcsRig(tmp_path, vehicles=1)
    try:
        rig.wait_vehicle("x1", ready=False)
        kids = _children(rig.proc.pid)
        assert len(kids) == 2, kids
        rig.proc.send_signal(signal.SIGTERM)
        assert rig.proc.wait(20.0) == 0
        end = time.monotonic() + 10.0
        while time.monotonic() < end and any(os.path.exists(f"/proc/{k}") for k in kids):
            time.sleep(0.1)
        assert not [k for k in kids if os.path.exists(f"/proc/{k}")], "vehicle processes left running"
    finally:
        rig.close()
