"""The ground server against real processes: `xwing up` (gcs + sim + flight), REST over real HTTP, the
WebSocket stream, the Python client, security and bad input."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest
import websockets
from gcs_rig import GcsRig, ws_auth, ws_refused

from gcs.api.models import VehicleDetail
from gcs.client import Client, GcsError
from gcs.up import DEFAULT_FENCE

pytestmark = pytest.mark.sitl

READ_ONLY_POSTS = ("/api/plan", "/api/viser/session")
"""POST routes that change nothing: planning (anyone), the 3D view's session cookie (viewers too)."""
CIRCLE = {"builtin": "circle", "params": {"accel_g": 1.0, "radius": 1.5, "laps": 1.0, "altitude": 1.2}}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = GcsRig(tmp_path_factory.mktemp("gcs"))
    try:
        r.wait_vehicle("x1")
        yield r
    finally:
        r.close()


def _vehicle(c: httpx.Client) -> dict:
    """GET /api/vehicles/x1, checked against the model the OpenAPI documents (the route sends it unvalidated)."""
    v = c.get("/api/vehicles/x1").json()
    VehicleDetail.model_validate(v)
    return v


def _wait_mode(c: httpx.Client, modes, timeout: float) -> dict:
    end = time.monotonic() + timeout
    v = None
    while time.monotonic() < end:
        v = _vehicle(c)
        if v["mode"] in modes:
            return v
        time.sleep(0.1)
    raise AssertionError(f"not in {modes} within {timeout} s: {v and v['mode']}; events {v and v['events'][-5:]}")


def _wait_ready(c: httpx.Client, timeout: float = 30.0) -> dict:
    end = time.monotonic() + timeout
    v = None
    while time.monotonic() < end:
        v = _vehicle(c)
        if v["mode"] == "disarmed" and not v["arming_failures"]:
            return v
        time.sleep(0.2)
    raise AssertionError(f"not ready to arm: {v}")


def test_security_every_state_changing_route_needs_the_operator(rig):
    spec = httpx.get(f"{rig.url}/openapi.json").json()
    changing = [(m.upper(), p.replace("{vid}", "x1")) for p, ops in spec["paths"].items() for m in ops
                if m in ("post", "delete", "put", "patch") and p not in READ_ONLY_POSTS]
    assert len(changing) >= 15, changing  # arm .. start, trajectory, params, sim, source, control, heartbeat
    anon, viewer = rig.http(), rig.http(rig.viewer)
    for method, path in changing:
        assert anon.request(method, path, json={}).status_code == 401, (method, path)
        assert viewer.request(method, path, json={}).status_code == 403, (method, path)
    # Nothing happened to the vehicle.
    v = anon.get("/api/vehicles/x1").json()
    assert v["mode"] == "disarmed" and v["controlled_by"] is None
    # Reads are open.
    assert anon.get("/api/vehicles").status_code == 200 and anon.get("/api/builtins").status_code == 200


def test_websocket_refuses_foreign_origin_and_missing_token_and_streams_with_one(rig):
    ws_url = f"ws://127.0.0.1:{rig.port}/api/vehicles/x1/stream"

    async def receive(n):
        kinds = {}
        async with websockets.connect(ws_url, origin=rig.url, open_timeout=5, **ws_auth(rig.viewer)) as ws:
            assert ws.subprotocol == "xwing"  # never the token's own subprotocol echoed back
            t0 = time.monotonic()
            for _ in range(n):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 3))
                kinds[msg["kind"]] = kinds.get(msg["kind"], 0) + 1
            return kinds, time.monotonic() - t0

    assert ws_refused(ws_url) is not None  # no token
    assert ws_refused(ws_url, token="not-a-token-at-all") is not None
    assert ws_refused(ws_url, token=rig.viewer, origin="http://evil.example") is not None
    # The query string carries no token any more, even a good one.
    assert ws_refused(f"{ws_url}?token={rig.viewer}") is not None
    kinds, dt = asyncio.run(receive(200))
    assert kinds.get("state", 0) > 50 and kinds.get("telemetry", 0) > 50 and kinds.get("status", 0) >= 1, kinds
    # 100 Hz state + 50 Hz telemetry capped at 50 Hz each: 200 frames take about 2 s (not 1.3 s).
    assert 1.6 < dt < 4.0, dt



def test_the_stream_answers_clock_pings_and_ignores_anything_else(rig):
    """The console's clock pings (web/app.js): ``{"ping": X}`` comes back at once as a clock frame with X and the
    gcs's UNIX time; non-numbers, non-finite numbers, other JSON, long frames and garbage get nothing and leave
    the stream flowing."""
    ws_url = f"ws://127.0.0.1:{rig.port}/api/vehicles/x1/stream?rate=10"

    async def talk():
        async with websockets.connect(ws_url, origin=rig.url, open_timeout=5, **ws_auth(rig.viewer)) as ws:
            for junk in ('{"ping": NaN}', '{"ping": "1"}', '{"ping": true}', "[1, 2]", "not json",
                         '{"ping": 1, "pad": "' + "x" * 100 + '"}'):
                await ws.send(junk)
            sent = time.time()
            await ws.send(json.dumps({"ping": 1234.5}))
            clocks, others = [], 0
            end = time.monotonic() + 3.0
            while time.monotonic() < end and not (clocks and others >= 10):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 3))
                if msg["kind"] == "clock":
                    clocks.append((msg, time.time()))
                else:
                    others += 1
            return sent, clocks, others

    sent, clocks, others = asyncio.run(talk())
    assert len(clocks) == 1, clocks  # the six bad frames got no answer
    msg, back = clocks[0]
    assert msg["ping"] == 1234.5
    assert sent - 0.01 <= msg["wall"] <= back + 0.01, (sent, msg["wall"], back)  # one clock on one machine
    assert others >= 10
def test_bad_input_gets_4xx_and_nothing_reaches_the_vehicle(rig):
    c = rig.http(rig.operator, "bad-input")
    before = c.get("/api/vehicles/x1").json()
    seq_before = before["status"]["seq"]
    r = c.post("/api/vehicles/x1/trajectory", json={"text": "waypoints:\n  - position: [0, 0]\n", "format": "yaml"})
    assert r.status_code == 422 and "position" in r.json()["detail"]["message"], r.text
    r = c.post("/api/vehicles/x1/trajectory", json={"text": "x,y\n1,2\n", "format": "csv"})
    assert r.status_code == 422, r.text
    r = c.post("/api/vehicles/x1/trajectory",
               json={"builtin": "circle", "params": {"accel_g": 3.0, "radius": 2.5, "laps": 3}})
    assert r.status_code == 422
    d = r.json()["detail"]
    assert d["code"] == "infeasible" and "nothing was sent" in d["message"] and d["report"]["feasible"] is False, d
    assert d["violations"][0]["check"].startswith("thrust per motor"), d
    assert c.post("/api/vehicles/x1/trajectory", json={"builtin": "circle", "params": {"radius": -1}}) \
        .status_code == 422
    assert c.post("/api/plan", json={"builtin": "nope"}).status_code == 422
    assert c.post("/api/vehicles/x1/params", json={"controller": {"kp_xy": 1e6}}).status_code == 422
    assert c.post("/api/vehicles/x1/sim", json={"turbulence": 99}).status_code == 422
    # A command in the wrong mode: refused by the vehicle with its reason.
    r = c.post("/api/vehicles/x1/start")
    assert r.status_code == 409 and "disarmed" in r.json()["detail"]["message"], r.text
    assert r.json()["detail"]["code"] == "refused" and r.json()["detail"]["mode"] == "disarmed", r.text
    time.sleep(0.5)
    after = c.get("/api/vehicles/x1").json()
    assert after["status"]["trajectory"] is None and after["mode"] == "disarmed"
    assert after["status"]["seq"] > seq_before  # the vehicle kept talking
    c.delete("/api/vehicles/x1/control")


def test_an_upload_cannot_change_the_vehicles_airframe_or_geofence(rig):
    c = rig.http(rig.operator, "fence")
    before = c.get("/api/vehicles/x1").json()
    far = {"waypoints": {"waypoints": [{"position": [0, 0, 1]}, {"position": [50, 0, 1]}]}}
    wide = [-100.0, -100.0, -1.0, 100.0, 100.0, 50.0]
    # Another airframe, or a wider geofence: 422 naming the request's and the vehicle's.
    r = c.post("/api/vehicles/x1/trajectory", json={**CIRCLE, "airframe": "quad"})
    m = r.json()["detail"]["message"]
    assert r.status_code == 422 and "'quad'" in m and "'xwing-naca0015'" in m, m
    r = c.post("/api/vehicles/x1/trajectory", json={**far, "geofence": wide})
    d = r.json()["detail"]["message"]
    assert r.status_code == 422 and str(wide) in d and str(list(DEFAULT_FENCE)) in d, d
    # No geofence in the request, or the vehicle's own named: the vehicle's applies (x = 50 m is outside it).
    for body in (far, {**far, "geofence": list(DEFAULT_FENCE), "airframe": "xwing-naca0015"}):
        r = c.post("/api/vehicles/x1/trajectory", json=body)
        assert r.status_code == 422 and "outside the geofence" in r.json()["detail"]["message"], r.text
    # A planned trajectory with another airframe: refused the same way.
    planned = c.post("/api/plan", json=CIRCLE).json()["trajectory"]
    r = c.post("/api/vehicles/x1/trajectory", json={"trajectory": planned, "airframe": "xwing-ag25"})
    assert r.status_code == 422 and "'xwing-ag25'" in r.json()["detail"]["message"]
    # Planned trajectories whose numbers overflow: 422, never a 500.
    huge = json.loads(json.dumps(planned))
    huge["position"]["coefficients"][0][0] = [1e308, 0.0, 1.0]
    short = {**planned, "durations": [1e-300] * len(planned["durations"])}
    for traj in (huge, short):
        r = c.post("/api/vehicles/x1/trajectory", json={"trajectory": traj})
        assert r.status_code == 422 and ("not finite" in r.text or "reaches" in r.text), r.text[:300]
    nan = json.loads(json.dumps(planned))
    nan["position"]["coefficients"][1][2] = [float("nan"), 0.0, 0.0]
    r = c.post("/api/vehicles/x1/trajectory", content=json.dumps({"trajectory": nan}),  # NaN as a bare token
               headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "finite" in r.text, r.text[:300]
    # Pure planning keeps its own airframe and geofence.
    r = c.post("/api/plan", json={**far, "geofence": wide, "airframe": "quad"})
    assert r.status_code == 200 and r.json()["airframe"] == "quad" and r.json()["report"]["min_fence_margin"] > 0
    # Nothing reached the vehicle.
    after = c.get("/api/vehicles/x1").json()
    assert after["status"]["trajectory"] == before["status"]["trajectory"] and after["mode"] == before["mode"]
    c.delete("/api/vehicles/x1/control")


def test_one_operator_at_a_time_and_explicit_takeover(rig):
    a, b = rig.http(rig.operator, "console-a"), rig.http(rig.operator, "console-b")
    assert a.post("/api/vehicles/x1/control").status_code == 200
    r = b.post("/api/vehicles/x1/hold")
    d = r.json()["detail"]
    assert r.status_code == 409 and d["code"] == "controlled_by_other" and d["holder"] == "console-a", d
    assert "console-a" in d["message"] and "takeover: true" in d["message"], d
    assert b.post("/api/vehicles/x1/control", json={"takeover": False}).status_code == 409
    assert b.post("/api/vehicles/x1/control", json={"takeover": True}).json()["controlled_by"] == "console-b"
    assert a.post("/api/vehicles/x1/hold").status_code == 409
    assert b.get("/api/vehicles/x1").json()["controlled_by"] == "console-b"
    assert b.delete("/api/vehicles/x1/control").json()["released"] is True


def test_whole_mission_by_rest(rig):
    c = rig.http(rig.operator, "rest-mission")
    _wait_ready(c)
    assert c.post("/api/vehicles/x1/arm").json()["mode"] == "armed"
    assert c.post("/api/vehicles/x1/takeoff").status_code == 200
    v = _wait_mode(c, ("hold",), 15.0)
    plan = c.post("/api/plan", json={**CIRCLE, "start_at": v["state"]["position"]}).json()
    assert plan["report"]["feasible"] and abs(plan["report"]["peak_accel_g"] - 1.0) < 0.02
    assert len(plan["preview"]["position"]) == 400
    up = c.post("/api/vehicles/x1/trajectory", json={**CIRCLE, "start_at": v["state"]["position"]})
    assert up.status_code == 200 and up.json()["accepted"], up.text
    time.sleep(0.4)  # status comes at 5 Hz
    assert c.get("/api/vehicles/x1").json()["status"]["trajectory"] == "circle"
    assert c.post("/api/vehicles/x1/start").json()["mode"] == "tracking"
    errors = []
    end = time.monotonic() + plan["duration"] + 10
    while time.monotonic() < end:
        v = c.get("/api/vehicles/x1").json()
        if v["mode"] == "tracking":
            errors.append(v["state"]["position_error"])
        elif errors:
            break
        time.sleep(0.05)
    assert v["mode"] == "hold", v["mode"]
    assert len(errors) > 50 and max(errors) < 0.15, (len(errors), max(errors) if errors else None)
    assert c.post("/api/vehicles/x1/land").status_code == 200
    _wait_mode(c, ("disarmed",), 25.0)
    assert c.delete("/api/vehicles/x1/control").json()["released"]


def test_whole_mission_by_the_python_client(rig):
    with Client(rig.url, token=rig.operator) as c:
        c.wait_ready("x1", timeout=30)
        c.arm("x1")
        c.takeoff("x1")
        c.wait_mode("x1", "hold", timeout=15)
        with pytest.raises(GcsError) as err:
            c.upload("x1", builtin="circle", params={"accel_g": 3.0, "radius": 2.5, "laps": 3}, start_here=True)
        assert err.value.status == 422
        up = c.fly("x1", builtin="lemniscate", params={"size": 1.5, "speed": 1.5, "laps": 1.0})
        assert up["report"]["feasible"]
        assert c.mode("x1") == "hold"
        m = c.metrics("x1")
        assert m["position_error"] < 0.1 and m["battery_voltage"] > 20.0 and m["energy"] > 0
        c.land("x1")
        c.wait_mode("x1", "disarmed", timeout=25)
        kinds = {e["topic"] for e in c.events("x1")}
        assert {"arm", "mode"} & kinds or len(kinds) >= 2, kinds
        logs = c.logs()
        assert {"x1-sim.log", "x1-flight.log"} <= {entry["name"] for entry in logs}


def test_the_documented_mission_script_flies(rig):
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "docs" / "examples" / "mission.py"
    run = subprocess.run([sys.executable, str(script), "--url", rig.url, "--size", "1.2", "--speed", "1.2"],
                         capture_output=True, text=True, timeout=120, env={**os.environ, "XWING_TOKEN": rig.operator})
    events = [e.get("text") for e in httpx.get(f"{rig.url}/api/vehicles/x1/events?limit=12").json()]
    assert run.returncode == 0, (run.stdout + run.stderr, events)
    max_err_cm = float(run.stdout.split("max position error ")[1].split(" cm")[0])
    assert max_err_cm < 10.0, (run.stdout, events)
    assert "landed: battery" in run.stdout


def test_parameters_sim_controls_and_log_download(rig, tmp_path):
    c = rig.http(rig.operator, "params")
    _wait_ready(c)
    schema = c.get("/api/params/schema").json()
    kp = schema["controller"]["properties"]["kp_xy"]
    assert kp["maximum"] >= 24.0 >= kp["minimum"]
    r = c.post("/api/vehicles/x1/params", json={"controller": {"kp_xy": 20.0}, "supervisor": {"gcs_timeout": 0.6}})
    assert r.status_code == 200 and r.json()["accepted"], r.text
    got = c.get("/api/vehicles/x1/params").json()
    assert got["controller"]["kp_xy"] == 20.0 and got["supervisor"]["gcs_timeout"] == 0.6
    # Mocap lost in the simulator: the arming checks say so, and arming is refused naming it.
    assert c.post("/api/vehicles/x1/sim", json={"mocap_lost": True}).json()["accepted"]
    end = time.monotonic() + 5.0
    while time.monotonic() < end and "estimate" not in " ".join(c.get("/api/vehicles/x1").json()["arming_failures"]):
        time.sleep(0.1)
    r = c.post("/api/vehicles/x1/arm")
    assert r.status_code == 409 and any("estimate" in f for f in r.json()["detail"]["failing"]), r.text
    assert r.json()["detail"]["code"] == "refused"
    assert c.post("/api/vehicles/x1/sim", json={"mocap_lost": False}).json()["accepted"]
    _wait_ready(c)
    r = c.get("/api/logs/x1-flight.log")
    assert r.status_code == 200 and b"xwing flight: vehicle x1" in r.content
    assert c.get("/api/logs/..%2Ftokens.json").status_code == 404
    c.post("/api/vehicles/x1/params", json={"controller": {"kp_xy": 24.0}, "supervisor": {"gcs_timeout": 0.5}})
    c.delete("/api/vehicles/x1/control")


def test_switch_the_simulated_airframe(rig):
    c = rig.http(rig.operator, "switch")
    assert c.post("/api/vehicles/x1/source", json={"airframe": "no-such-frame"}).status_code == 422
    r = c.post("/api/vehicles/x1/source", json={"airframe": "xwing-ag25"})
    assert r.status_code == 200, r.text
    v = rig.wait_vehicle("x1", ready=False)
    assert v["airframe"] == "xwing-ag25" and v["processes"]["airframe"] == "xwing-ag25"
    assert c.post("/api/vehicles/x1/source", json={"airframe": "xwing-naca0015"}).status_code == 200
    assert rig.wait_vehicle("x1", ready=False)["airframe"] == "xwing-naca0015"
    c.delete("/api/vehicles/x1/control")


def test_a_crashed_vehicle_process_is_reported_and_restarted(rig):
    import os
    import signal

    c = rig.http(rig.operator, "crash")
    rig.wait_vehicle("x1")
    procs = c.get("/api/vehicles/x1").json()["processes"]["processes"]
    os.kill(procs["sim"]["pid"], signal.SIGKILL)
    end = time.monotonic() + 20
    while time.monotonic() < end:
        v = c.get("/api/vehicles/x1").json()
        p = v["processes"]["processes"]["sim"]
        if p["restarts"] == 1 and p["running"] and p["pid"] != procs["sim"]["pid"]:
            break
        time.sleep(0.2)
    else:
        raise AssertionError(f"sim not restarted: {v['processes']}")
    texts = [e["text"] for e in c.get("/api/vehicles/x1/events").json()]
    assert any("sim process exited (code -9); restarting (1/3)" in t for t in texts), texts[-5:]
    rig.wait_vehicle("x1", ready=False)  # back online


def test_the_vehicles_processes_run_ahead_of_other_work_on_the_machine(rig):
    """``xwing up`` starts sim and flight at priority high: nice -10 (the test runs as root here, which may lower
    it), each in its own session whose scheduling group (Linux autogroup) is at -10 too; the gcs stays at its own
    priority. A browser, a compile or a busy loop then waits for the vehicle's real-time loops (issue 18: the sim
    kept a real-time factor of 0.983 beside a busy loop with the console open, against 0.905 at nice 0)."""
    import os

    from flight.process import PRIORITY_NICE

    assert os.geteuid() == 0, "this check needs root (CAP_SYS_NICE); CI runs as root"
    rig.wait_vehicle("x1")
    procs = rig.http(rig.operator, "nice").get("/api/vehicles/x1").json()["processes"]["processes"]
    for name in ("sim", "flight"):
        pid = procs[name]["pid"]
        # A process restarted by an earlier test may still be starting: it raises its priority first thing.
        end = time.monotonic() + 15.0
        while os.getpriority(os.PRIO_PROCESS, pid) != PRIORITY_NICE and time.monotonic() < end:
            time.sleep(0.1)
        assert os.getpriority(os.PRIO_PROCESS, pid) == PRIORITY_NICE, name
        assert os.getsid(pid) == pid, name  # its own session: its own scheduling group
        with open(f"/proc/{pid}/autogroup") as f:
            assert f.read().split()[-1] == str(PRIORITY_NICE), name
    assert os.getpriority(os.PRIO_PROCESS, rig.proc.pid) == 0
