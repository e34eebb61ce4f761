"""Replay of recorded flights: the log as arrays and decimated JSON, the playback clock, and, against a real
`xwing up` (no simulated vehicle, the viser scene on), the REST route and the per-console replay sessions
over WebSocket that move a ghost through the 3D scene. The log is written by the real recorder from a
synthetic flight with known numbers; the console's browser test replays a real flight (tests/test_console.py).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets
from gcs_rig import GcsRig, ws_auth, ws_refused

from flight import schemas as S
from flight.rotation import quat_from_axis_angle
from flight.traj import builtins
from gcs.analyze import LogError
from gcs.api.models import ReplayData
from gcs.recorder import Recorder
from gcs.replay import (
    RATE_MAX,
    LogCache,
    PlaybackClock,
    ReplayInputError,
    ReplaySessions,
    decimate,
    load_replay,
    pose_at,
    replay_json,
)

pytestmark = pytest.mark.sitl

FLIGHT_S = 12.0
"""The synthetic flight: on the ground at (1, 0, 0) for 2 s, climb to 1 m in 2 s, a counter-clockwise circle of
radius 1 m about (0, 0, 1) at 1 rad/s for 6 s, hold 2 s. States at 100 Hz, telemetry at 50 Hz, status at 5 Hz."""
OMEGA = 1.0


def truth(t: float) -> tuple[tuple[float, float, float], str, float]:
    """Position [m], mode and yaw [rad] of the synthetic flight at t [s] from its first state."""
    if t < 2.0:
        return (1.0, 0.0, 0.0), "armed", math.pi / 2
    if t < 4.0:
        return (1.0, 0.0, (t - 2.0) / 2.0), "takeoff", math.pi / 2
    if t < 10.0:
        a = OMEGA * (t - 4.0)
        return (math.cos(a), math.sin(a), 1.0), "tracking", a + math.pi / 2
    a = OMEGA * 6.0
    return (math.cos(a), math.sin(a), 1.0), "hold", a + math.pi / 2


def make_log(log_dir: Path, vid: str = "x1") -> Path:
    """A flight log through the real recorder (gcs/recorder.py), from schema-valid messages."""
    rec = Recorder(log_dir, meta=lambda v: {"airframe": "xwing-naca0015", "controller": "indi"})
    wall0 = time.time()
    mono0 = 1000.0  # the flight process's monotonic clock at the first state

    def status(t: float, armed: bool, mode: str) -> bytes:
        return S.encode(S.Status(vehicle=vid, seq=int(t * 5), t=mono0 + t, wall=wall0 + t, mode=mode, armed=armed,
                                 arming_failures=[], latched=[], fc_link_age=0.2, mocap_age=0.005, gcs_age=0.05,
                                 airframe="xwing-naca0015", controller="indi"))

    rec.on_message(vid, "status", status(0.0, True, "armed"))
    traj = builtins.circle(accel_g=0.2, radius=1.0, laps=1.0, altitude=1.0, center=(0.0, 0.0))
    rec.on_trajectory(vid, traj.to_dict())
    last_mode = None
    for k in range(int(FLIGHT_S * 100) + 1):
        t = k / 100.0
        p, mode, yaw = truth(t)
        q = quat_from_axis_angle((0.0, 0.0, 1.0), yaw)
        v = (0.0, 0.0, 0.0) if mode != "tracking" else (-math.sin(OMEGA * (t - 4)), math.cos(OMEGA * (t - 4)), 0.0)
        rec.on_message(vid, "state", S.encode(S.State(
            vehicle=vid, seq=k, t=mono0 + t, wall=wall0 + t, position=p, velocity=v, q_wxyz=q,
            omega_body=(0.0, 0.0, 0.0), ref_position=p, ref_velocity=v, ref_yaw=yaw, position_error=0.01 + 0.001 * t,
            mode=mode)))
        if mode != last_mode:
            rec.on_message(vid, "events", S.encode(S.Event(vehicle=vid, seq=k, t=mono0 + t, wall=wall0 + t,
                                                           topic="mode", text=f"mode {mode}")))
            last_mode = mode
        if k % 2 == 0:
            rpm = 15000.0 + 1000.0 * t
            rec.on_message(vid, "telemetry", S.encode(S.Telemetry(
                vehicle=vid, seq=k // 2, t=mono0 + t, wall=wall0 + t, motor_command=(0.5,) * 4,
                motor_rpm=(rpm, rpm + 1, rpm + 2, rpm + 3), motor_thrust=(6.0, 6.1, 6.2, 6.3),
                saturated=(False,) * 4, battery_voltage=24.0 - 0.1 * t, battery_current=20.0, power=480.0,
                energy=480.0 * t, aero_accel=(0.1, 0.0, 0.0), indi_residual=(0.3, 0.4, 0.0),
                wing_lift_share=None if t < 6.0 else 0.1, loop_p50_ms=0.1, loop_p99_ms=0.3, imu_missed=0,
                imu_received=k * 5)))
        if k % 20 == 0:
            rec.on_message(vid, "status", status(t, True, mode))
    rec.on_message(vid, "status", status(FLIGHT_S, False, "disarmed"))
    rec.close()
    (path,) = rec.done
    return path


@pytest.fixture(scope="module")
def log_path(tmp_path_factory) -> Path:
    return make_log(tmp_path_factory.mktemp("replay-logs"))


# ---- the log, decimation, poses (in process) ------------------------------------------------------------------
def test_load_replay_times_start_at_the_first_state(log_path):
    log = load_replay(log_path)
    assert log.vehicle == "x1" and log.airframe == "xwing-naca0015" and log.complete
    assert log.t[0] == 0.0 and log.duration == pytest.approx(FLIGHT_S, abs=1e-9)
    assert len(log.t) == 1201 and len(log.tel_t) == 601
    assert [e["text"] for e in log.events] == ["mode armed", "mode takeoff", "mode tracking", "mode hold"]
    assert [round(e["t"], 2) for e in log.events] == [0.0, 2.0, 4.0, 10.0]
    (traj,) = log.trajectories
    assert traj["name"] == "circle" and traj["path"].shape == (400, 3) and traj["t"] < 0.5
    assert np.allclose(np.hypot(traj["path"][:, 0], traj["path"][:, 1]), 1.0, atol=0.02)


def test_pose_interpolates_between_states(log_path):
    log = load_replay(log_path)
    # Between two states on the circle (100 Hz): the chord's midpoint, a unit quaternion half-way in yaw.
    pose = pose_at(log, 7.005)
    a0, a1 = OMEGA * 3.0, OMEGA * 3.01
    mid = (0.5 * (math.cos(a0) + math.cos(a1)), 0.5 * (math.sin(a0) + math.sin(a1)), 1.0)
    assert pose.position == pytest.approx(mid, abs=1e-6)
    w, x, y, z = pose.q_wxyz
    assert math.hypot(w, x, y, z) == pytest.approx(1.0, abs=1e-12)
    yaw = 2.0 * math.atan2(z, w)
    assert math.remainder(yaw - (0.5 * (a0 + a1) + math.pi / 2), 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
    assert pose.mode == "tracking"
    # Motors from the last telemetry at or before t (50 Hz: t = 7.00).
    assert pose.motor_krpm == pytest.approx((22.0, 22.001, 22.002, 22.003), abs=1e-6)
    # Clamped at both ends.
    assert pose_at(log, -5.0).position == pytest.approx((1.0, 0.0, 0.0))
    assert pose_at(log, 99.0).position == pytest.approx(truth(FLIGHT_S)[0], abs=1e-9)


def test_decimation_bounds_the_rate():
    t = np.arange(0.0, 10.0001, 0.01) + np.random.default_rng(0).normal(0.0, 0.0005, 1001)
    t.sort()
    for rate in (1.0, 7.0, 50.0):
        i = decimate(t, rate)
        slots = np.floor((t[i] - t[0]) * rate + 1e-6)
        assert i[0] == 0 and np.all(np.diff(slots) >= 1)  # one sample per 1/rate slot at most
        assert len(i) <= rate * (t[-1] - t[0]) + 1
        # Below the source rate, (almost) every slot gets its sample: the kept rate is the asked one.
        assert len(i) >= 0.98 * rate * (t[-1] - t[0])
    assert len(decimate(t, RATE_MAX)) == len(t)  # above the 100 Hz source: every sample


def test_replay_json_decimates_states_and_telemetry(log_path):
    log = load_replay(log_path)
    full = replay_json(log, 200.0)
    assert len(full["states"]) == 1201 and len(full["telemetry"]) == 601
    d = replay_json(log, 10.0)
    ts = [s["t"] for s in d["states"]]
    assert ts[0] == 0.0 and len(ts) == pytest.approx(10 * FLIGHT_S + 1, abs=1)
    assert min(np.diff(ts)) >= 0.1 - 1e-4 and len(d["telemetry"]) == pytest.approx(10 * FLIGHT_S + 1, abs=1)
    s = d["states"][60]  # t = 6.0 s on the circle
    assert s["t"] == pytest.approx(6.0) and s["mode"] == "tracking"
    assert s["p"] == pytest.approx([math.cos(2.0), math.sin(2.0), 1.0], abs=1e-4)
    assert set(s) == {"t", "p", "v", "q", "p_ref", "v_ref", "err", "mode"}
    tel = d["telemetry"]
    assert tel[0]["lift"] is None and tel[-1]["lift"] == 0.1  # null stays null: no made-up zero
    assert tel[10]["krpm"] == pytest.approx([16.0, 16.001, 16.002, 16.003])
    assert [m["mode"] for m in d["modes"]] == ["armed", "takeoff", "tracking", "hold"]
    assert d["duration"] == FLIGHT_S and d["vehicle"] == "x1" and d["t0"] > 1e9
    json.dumps(d, allow_nan=False)  # valid JSON: no NaN anywhere
    with pytest.raises(ReplayInputError) as err:
        replay_json(log, 0.5)
    assert err.value.field == "rate"


def test_cache_parses_once_per_file_version(log_path, tmp_path):
    copy = tmp_path / log_path.name
    copy.write_bytes(log_path.read_bytes())
    cache = LogCache()
    a = cache.get(copy)
    assert cache.get(copy) is a and cache.parses == 1
    st = copy.stat()
    os.utime(copy, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # rewritten (a flight still recording)
    assert cache.get(copy) is not a and cache.parses == 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    with pytest.raises(LogError):
        cache.get(bad)


def test_scene_draws_the_ghost_apart_from_the_live_vehicle(naca):
    from gcs.scene import Scene

    clock = [100.0]
    with Scene(clock=lambda: clock[0]) as scene:
        scene.add_vehicle("x1", naca)
        scene.add_vehicle("replay.1", naca, replay=True, label="replay x1 (web-1)")
        node = scene.server.scene.get_handle_by_name
        live, ghost = node("/vehicles/x1/wing1"), node("/vehicles/replay.1/wing1")
        assert ghost.opacity == pytest.approx(0.6) and live.opacity is None
        assert tuple(ghost.color) != tuple(live.color)
        assert node("/vehicles/replay.1/label").text == "replay x1 (web-1)"
        scene.set_path("x1", np.array([[0, 0, 1], [1, 0, 1.0]]))
        scene.set_path("replay.1", np.array([[0, 0, 1], [1, 0, 1.0]]))
        colour = lambda name: tuple(np.asarray(node(name).colors).reshape(-1)[:3])  # noqa: E731
        assert colour("/paths/x1") != colour("/paths/replay.1")
        for i in range(10):
            clock[0] += 0.1
            scene.update_state("replay.1", (0.1 * i, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        assert scene.pose("replay.1") == ((pytest.approx(0.9), 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        assert scene.pose("x1")[0] == (0.0, 0.0, 0.0)  # the live vehicle is not moved by the replay
        assert len(scene.trail_segments("replay.1")) == 9
        scene.clear_trail("replay.1")  # a seek: the trail starts afresh
        assert scene.trail_segments("replay.1") is None and node("/trails/replay.1") is None
        clock[0] += 0.1
        scene.update_state("replay.1", (5.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        clock[0] += 0.1
        scene.update_state("replay.1", (5.1, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        assert scene.trail_segments("replay.1")[:, :, 0].min() >= 5.0 - 1e-6
        scene.remove_vehicle("replay.1")
        assert node("/vehicles/replay.1") is None and node("/paths/replay.1") is None
        with pytest.raises(KeyError):
            scene.pose("replay.1")


# ---- the playback clock (pure: time is an argument) ---------------------------------------------------------
def test_clock_play_pause_seek_speed_and_end():
    c = PlaybackClock(duration=10.0)
    assert c.time(100.0) == 0.0 and not c.playing
    c.play(100.0)
    assert c.time(101.5) == pytest.approx(1.5)
    c.set_speed(4.0, 101.5)
    assert c.time(102.0) == pytest.approx(3.5)
    c.pause(102.0)
    assert c.time(150.0) == pytest.approx(3.5)
    c.seek(8.0, 150.0)
    assert c.time(151.0) == 8.0  # still paused
    c.play(151.0)
    assert c.update(151.25) == pytest.approx(9.0)
    assert c.update(160.0) == 10.0 and not c.playing  # stops at the end
    c.play(160.0)
    assert c.time(160.0) == 0.0 and c.playing  # and starts over
    for bad, field in ((-0.1, "t"), (10.01, "t"), (math.nan, "t"), (math.inf, "t")):
        with pytest.raises(ReplayInputError) as err:
            c.seek(bad, 161.0)
        assert err.value.field == field and err.value.status == 422
    for bad in (0.05, 10.5, math.nan):
        with pytest.raises(ReplayInputError) as err:
            c.set_speed(bad, 161.0)
        assert err.value.field == "speed"
    assert c.speed == 4.0


def test_sessions_are_bounded_and_independent(log_path):
    log = load_replay(log_path)
    sessions = ReplaySessions(max_sessions=2)
    a, b = sessions.open("a"), sessions.open("b")
    assert sessions.open("c") is None and a.ghost != b.ghost
    a.load(log, 0.0)
    b.load(log, 0.0)
    a.apply(0.0, speed=2.0, playing=True)
    b.apply(0.0, t=5.0)
    assert a.message(1.0)["t"] == pytest.approx(2.0) and b.message(1.0)["t"] == 5.0
    empty = ReplaySessions().open("e")
    with pytest.raises(ReplayInputError) as err:
        empty.apply(0.0, t=1.0)  # nothing loaded yet
    assert err.value.status == 409 and err.value.field == "log"
    sessions.close(a)
    assert [s.console for s in sessions.all()] == ["b"]


# ---- against a real gcs ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rig(tmp_path_factory, log_path):
    home = tmp_path_factory.mktemp("replay-home")
    logs = home / "logs"
    logs.mkdir()
    (logs / log_path.name).write_bytes(log_path.read_bytes())
    (logs / "broken.mcap").write_bytes(b"\x89MCAP0\r\nthis is not a log")
    (logs / "notes.log").write_text("a process log\n")
    (home / "secret.mcap").write_bytes(log_path.read_bytes())  # outside every log folder
    r = GcsRig(home, vehicles=0, scene=True)
    try:
        yield r
    finally:
        r.close()


def test_rest_replay_route(rig, log_path):
    name = log_path.name
    anon = rig.http()
    logs = {e["name"] for e in anon.get("/api/logs").json()}
    assert name in logs and "broken.mcap" in logs
    r = anon.get(f"/api/logs/{name}/replay")  # a read, like the download: no token needed
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["rate"] == 50.0 and d["duration"] == FLIGHT_S
    ReplayData.model_validate(d)  # what /openapi.json documents (the route sends replay_json unchecked)
    assert len(d["states"]) == pytest.approx(50 * FLIGHT_S + 1, abs=1)
    assert len(d["trajectories"]) == 1 and len(d["trajectories"][0]["path"]) == 400
    r = rig.http(rig.viewer).get(f"/api/logs/{name}/replay", params={"rate": 5})
    assert r.status_code == 200 and len(r.json()["states"]) == pytest.approx(5 * FLIGHT_S + 1, abs=1)
    assert len(anon.get(f"/api/logs/{name}/replay", params={"rate": 200}).json()["states"]) == 1201
    for bad in ("0.5", "200.5", "nan", "inf", "-1", "fast"):
        r = anon.get(f"/api/logs/{name}/replay", params={"rate": bad})
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["detail"]["errors"][0]["loc"] == ["query", "rate"], r.text
    r = anon.get("/api/logs/nope.mcap/replay")
    assert r.status_code == 404 and r.json()["detail"]["code"] == "not_found", r.text
    # A listed process log is no flight: 404; an unreadable .mcap: 422 with the reason.
    assert "notes.log" in logs and anon.get("/api/logs/notes.log/replay").status_code == 404
    r = anon.get("/api/logs/broken.mcap/replay")
    assert r.status_code == 422 and "broken.mcap" in r.json()["detail"]["message"], r.text
    # Path traversal: a file one folder up is never reached, however the name is spelt.
    for spelling in ("..%2Fsecret.mcap", "%2E%2E%2Fsecret.mcap", "..%5Csecret.mcap", "secret.mcap",
                     "%2Fetc%2Fpasswd"):
        r = httpx.get(f"{rig.url}/api/logs/{spelling}/replay")
        assert r.status_code == 404, (spelling, r.status_code, r.text)
    r = httpx.get(f"{rig.url}/api/logs/../secret.mcap/replay")  # httpx normalises the dots away
    assert r.status_code == 404


def _ws_url(rig: GcsRig, console: str = "t") -> str:
    return f"ws://127.0.0.1:{rig.port}/api/replay?console={console}"


async def _send(ws, msg) -> dict:
    """Send a control message; its answer (the clock messages of a playing session may come first)."""
    await ws.send(msg if isinstance(msg, str) else json.dumps(msg))
    while True:
        reply = json.loads(await asyncio.wait_for(ws.recv(), 5))
        if reply["kind"] == "error" or reply.get("ack"):
            return reply


def _scene(rig: GcsRig) -> dict:
    return {s["session"]: s for s in httpx.get(f"{rig.url}/api/replay").json()}


def test_replay_socket_refuses_without_token_or_from_a_foreign_origin(rig):
    for url, kw in ((_ws_url(rig), {}), (_ws_url(rig), {"token": "wrong-but-long-enough"}),
                    (_ws_url(rig), {"token": rig.viewer, "origin": "http://evil.example"}),
                    (f"{_ws_url(rig)}&token={rig.viewer}", {})):  # a query token: refused, even a good one
        err = ws_refused(url, **kw)
        assert err is not None, url
        code = getattr(getattr(err, "rcvd", None), "code", None) or getattr(getattr(err, "response", None),
                                                                            "status_code", None)
        assert code in (1008, 403), (url, err)
    assert _scene(rig) == {}


def test_replay_sessions_play_seek_pause_and_do_not_fight(rig, log_path):
    name = log_path.name

    async def run():
        async with websockets.connect(_ws_url(rig, "alpha"), origin=rig.url, **ws_auth(rig.viewer)) as a, \
                websockets.connect(_ws_url(rig, "beta"), origin=rig.url,
                                   additional_headers={"Authorization": f"Bearer {rig.operator}"}) as b:
            # Bad input first: each refused with the field named, nothing loaded.
            for msg, field, status in (({"t": 1.0}, "log", 409), ({"log": "nope.mcap"}, "log", 404),
                                       ({"log": "broken.mcap"}, "log", 422), ({"speed": 20}, "speed", 422),
                                       ({"speed": 0.01}, "speed", 422), ({"t": "soon"}, "t", 422),
                                       ({"warp": 9}, "warp", 422), ("not json", "body", 422),
                                       ('{"t": NaN}', "t", 422), ('{"t": Infinity}', "t", 422)):
                reply = await _send(a, msg)
                assert reply["kind"] == "error" and reply["field"] == field and reply["status"] == status, (msg, reply)
            reply = await _send(a, {"log": name})
            assert reply["kind"] == "replay" and reply["t"] == 0.0 and reply["duration"] == FLIGHT_S, reply
            assert reply["position"] == pytest.approx([1.0, 0.0, 0.0]) and not reply["playing"]
            for msg in ({"t": -0.5}, {"t": FLIGHT_S + 0.1}):
                reply = await _send(a, msg)
                assert reply["kind"] == "error" and reply["field"] == "t" and "0..12.000 s" in reply["detail"], reply
            # b: the same log, seeked to 5 s, paused. a: from 4 s (the circle) at 4x.
            reply = await _send(b, {"log": name, "t": 5.0})
            assert reply["t"] == 5.0 and reply["mode"] == "tracking"
            reply = await _send(a, {"t": 4.0, "speed": 4.0, "playing": True})
            assert reply["playing"] and reply["speed"] == 4.0
            t0, w0 = reply["t"], time.monotonic()
            scene0 = _scene(rig)
            positions = []
            while time.monotonic() - w0 < 1.0:
                m = json.loads(await asyncio.wait_for(a.recv(), 5))
                positions.append(m["position"])
            m = json.loads(await asyncio.wait_for(a.recv(), 5))
            t1, w1 = m["t"], time.monotonic()
            scene1 = _scene(rig)
            rate = (t1 - t0) / (w1 - w0)
            print(f"replay clock at 4x: {rate:.2f} replay s per s, {len(positions)} messages in 1 s")
            assert rate == pytest.approx(4.0, abs=0.3)
            assert 10 <= len(positions) <= 20  # 15 Hz
            # The ghost moved along the circle (1 m radius about (0, 0, 1)) in the scene itself.
            sa0, sa1 = scene0[reply["session"]], scene1[reply["session"]]
            moved = math.dist(sa0["scene"]["position"], sa1["scene"]["position"])
            print(f"ghost moved {moved:.2f} m in the scene")
            assert moved > 1.0 and math.hypot(*sa1["scene"]["position"][:2]) == pytest.approx(1.0, abs=0.02)
            assert sa1["console"] == "alpha" and sa1["ghost"].startswith("replay.")
            # b did not move: its own clock, its own ghost.
            sb = scene1[next(k for k in scene1 if k != reply["session"])]
            assert sb["t"] == 5.0 and not sb["playing"] and sb["ghost"] != sa1["ghost"] and sb["console"] == "beta"
            assert sb["scene"]["position"] == pytest.approx([math.cos(1.0), math.sin(1.0), 1.0], abs=1e-3)
            # Pause: the clock stops.
            reply = await _send(a, {"playing": False})
            tp = reply["t"]
            await asyncio.sleep(1.0)
            assert _scene(rig)[reply["session"]]["t"] == tp
            # Play to the end: it stops there.
            reply = await _send(a, {"t": FLIGHT_S - 0.2, "playing": True})
            end = time.monotonic() + 3
            while time.monotonic() < end:
                m = json.loads(await asyncio.wait_for(a.recv(), 5))
                if not m["playing"]:
                    break
            assert m["t"] == FLIGHT_S and not m["playing"]
            return reply["session"]

    ghost_session = asyncio.run(run())
    # Closing the sockets ends the sessions and removes the ghosts.
    end = time.monotonic() + 5
    while time.monotonic() < end and _scene(rig):
        time.sleep(0.1)
    assert ghost_session not in _scene(rig) and _scene(rig) == {}
