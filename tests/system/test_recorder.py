"""Flight logs from a real `xwing up`: arm to disarm into MCAP with JSON Schemas, listed and downloaded by
REST, and a `kill -9` of the gcs losing at most the last second."""

from __future__ import annotations

import asyncio
import io
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest
import websockets
from gcs_rig import GcsRig, ws_auth
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from flight.onboard_log import FIELDS, RECORD, OnboardLog, read_onboard

pytestmark = pytest.mark.sitl


def _records(data: bytes):
    """Every complete record of a (possibly truncated) MCAP file."""
    out = []
    try:
        for r in StreamReader(io.BytesIO(data), skip_magic=False).records:
            out.append(r)
    except (McapError, EOFError, ValueError, AssertionError):
        pass  # a file cut by a crash ends in the middle of a record
    return out


def _fly_hold(c: httpx.Client, hold_s: float) -> None:
    end = time.monotonic() + 30
    while time.monotonic() < end and c.get("/api/vehicles/x1").json()["arming_failures"]:
        time.sleep(0.2)
    assert c.post("/api/vehicles/x1/arm").status_code == 200
    assert c.post("/api/vehicles/x1/takeoff").status_code == 200
    time.sleep(hold_s)


def _live_states(rig: GcsRig, seconds_max: float, out: list) -> None:
    """Every state frame of the WebSocket stream while the vehicle tracks (the live view of the flight)."""
    async def run():
        url = f"ws://127.0.0.1:{rig.port}/api/vehicles/x1/stream?rate=200"
        async with websockets.connect(url, origin=rig.url, **ws_auth(rig.viewer)) as ws:
            end = time.monotonic() + seconds_max
            seen = False
            while time.monotonic() < end:
                m = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if m["kind"] == "state":
                    if m["mode"] == "tracking":
                        seen = True
                        out.append(m)
                    elif seen:
                        return

    asyncio.run(run())


def test_flight_recorded_arm_to_disarm_with_schemas_and_analyzed(tmp_path):
    rig = GcsRig(tmp_path / "home")
    try:
        rig.wait_vehicle("x1")
        c = rig.http(rig.operator, "rec")
        t_arm = time.time()
        _fly_hold(c, 0.0)
        end = time.monotonic() + 20
        while time.monotonic() < end and c.get("/api/vehicles/x1").json()["mode"] != "hold":
            time.sleep(0.1)
        here = c.get("/api/vehicles/x1").json()["state"]["position"]
        r = c.post("/api/vehicles/x1/trajectory", json={"builtin": "circle", "start_at": here, "params": {
            "accel_g": 1.0, "radius": 1.2, "laps": 1.0, "altitude": 1.2}})
        assert r.status_code == 200, r.text
        live: list = []
        th = threading.Thread(target=_live_states, args=(rig, 40.0, live))
        th.start()
        time.sleep(0.5)
        assert c.post("/api/vehicles/x1/start").status_code == 200
        th.join()
        assert c.post("/api/vehicles/x1/land").status_code == 200
        end = time.monotonic() + 30
        while time.monotonic() < end and c.get("/api/vehicles/x1").json()["mode"] != "disarmed":
            time.sleep(0.2)
        t_disarm = time.time()
        time.sleep(2.5)  # the 1 s tail, then the file is closed
        logs = [entry["name"] for entry in c.get("/api/logs").json() if entry["name"].endswith(".mcap")]
        assert len(logs) == 1 and logs[0].startswith("x1-"), logs
        data = c.get(f"/api/logs/{logs[0]}").content
    finally:
        rig.close()
    # The flight process's own inner-loop log, at the full 500 Hz rate, with the thesis's INDI quantities.
    onboard = sorted((tmp_path / "home" / "onboard").glob("x1-*.xwlog"))
    assert len(onboard) == 1, onboard
    head, rec = read_onboard(onboard[0])
    assert head["airframe"] == "xwing-naca0015" and "residual_x" in head["fields"] and "f_f1" in head["fields"]
    fly_s = rec["t"][-1] - rec["t"][0]
    assert fly_s > 0.7 * (t_disarm - t_arm - 3.0), (fly_s, t_disarm - t_arm)
    assert len(rec) == pytest.approx(500 * fly_s, rel=0.02)  # every control tick, on the FC clock
    assert np.all(np.isfinite(rec["residual_x"])) and np.max(rec["f_f1"]) > 3.0
    path = tmp_path / logs[0]
    path.write_bytes(data)
    # xwing analyze: the tracking RMS of the log equals the live stream's to 1 %.
    run = subprocess.run([sys.executable, "-m", "xwing", "analyze", str(path), "--json", "--html",
                          str(tmp_path / "report.html")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    res = json.loads(run.stdout)
    live_rms = math.sqrt(sum(m["position_error"] ** 2 for m in live) / len(live))
    assert len(live) > 500 and len(res["tracking"]["segments"]) == 1
    assert abs(res["tracking"]["rms_position_error"] - live_rms) <= 0.01 * live_rms, (res["tracking"], live_rms)
    assert res["battery"]["energy"] > 0 and res["distance"] > 7.0 and res["complete"]
    assert (tmp_path / "report.html").stat().st_size > 1_000_000  # plotly inlined: opens offline
    recs = _records(data)
    schemas = {r.id: r for r in recs if isinstance(r, Schema)}
    channels = {r.id: r for r in recs if isinstance(r, Channel)}
    msgs = [r for r in recs if isinstance(r, Message)]
    topics = {ch.topic: ch for ch in channels.values()}
    assert {f"xwing/x1/{k}" for k in ("state", "telemetry", "status", "events", "cmd", "trajectory")} <= set(topics)
    for ch in channels.values():
        sc = schemas[ch.schema_id]
        if ch.topic.startswith("xwing/x1/foxglove/"):  # Foxglove's well-known schemas, from foxglove-sdk
            assert ch.message_encoding == "protobuf" and sc.encoding == "protobuf", ch
            assert sc.name.startswith("foxglove."), sc.name
        else:
            assert ch.message_encoding == "json" and sc.encoding == "jsonschema", ch
            json.loads(sc.data)
    meta = [r for r in recs if isinstance(r, Metadata)]
    assert meta and meta[0].metadata["airframe"] == "xwing-naca0015" and meta[0].metadata["vehicle"] == "x1"
    by_topic: dict[str, list] = {}
    for m in msgs:
        by_topic.setdefault(channels[m.channel_id].topic, []).append(m)
    # The recorded rates are docs/logs.md's within 5 %, over the armed flight less a second at each end: state
    # and its Foxglove pose and transform at 100 Hz, telemetry and the thrust arrows at 50 Hz.
    rates = {}
    for name, want in (("state", 100), ("foxglove/pose", 100), ("foxglove/tf", 100), ("telemetry", 50),
                       ("foxglove/thrust", 50)):
        ts = [m.log_time / 1e9 for m in by_topic[f"xwing/x1/{name}"]]
        inner = [t for t in ts if t_arm + 1.0 <= t <= t_disarm - 1.0]
        rates[name] = (len(inner) - 1) / (inner[-1] - inner[0])
        assert abs(rates[name] - want) <= 0.05 * want, (name, rates)
    print("recorded rates [Hz]:", {k: round(v, 1) for k, v in rates.items()})
    assert len(by_topic["xwing/x1/foxglove/reference"]) == 1  # the circle, once, as a line
    verbs = [json.loads(m.data)["request"]["verb"] for m in by_topic["xwing/x1/cmd"]]
    assert verbs == ["arm", "takeoff", "load", "start", "land"], verbs
    states = [json.loads(m.data) for m in by_topic["xwing/x1/status"]]
    assert states[-1]["armed"] is False and any(st["armed"] for st in states)
    # The summary of a cleanly closed file: the footer magic is there.
    assert data.endswith(b"\x89MCAP0\r\n")
    _foxglove_readable(data, by_topic)


def _foxglove_readable(data: bytes, by_topic: dict) -> None:
    """The official reader's default calls: chunked (zstd) and indexed, the foxglove.* schemas listed, and the
    poses decoded (mcap-protobuf-support, as a Foxglove user's script would) equal the JSON states."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    names = {sc.name for sc in summary.schemas.values()}
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.SceneUpdate"} <= names, names
    assert summary.chunk_indexes and {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    states = {m.log_time: json.loads(m.data) for m in by_topic["xwing/x1/state"]}
    poses = list(reader.iter_decoded_messages(topics=["xwing/x1/foxglove/pose"]))
    assert len(poses) == len(states)
    for _schema, _channel, msg, pose in poses[:: max(1, len(poses) // 50)]:
        st = states[msg.log_time]
        p, q = pose.pose.position, pose.pose.orientation
        assert pose.frame_id == "world"
        assert math.dist((p.x, p.y, p.z), st["position"]) < 1e-9
        assert math.dist((q.w, q.x, q.y, q.z), st["q_wxyz"]) < 1e-9


def test_kill_9_of_the_gcs_loses_at_most_the_last_second(tmp_path):
    rig = GcsRig(tmp_path / "home")
    pids = []
    try:
        rig.wait_vehicle("x1")
        c = rig.http(rig.operator, "rec")
        pids = [p["pid"] for p in c.get("/api/vehicles").json()[0]["processes"]["processes"].values()]
        _fly_hold(c, 4.0)
        t_kill = time.time()
        os.kill(rig.proc.pid, signal.SIGKILL)
        rig.proc.wait(5)
        logs = sorted((rig.home / "logs").glob("x1-*.mcap"))
        assert len(logs) == 1
        data = logs[0].read_bytes()
    finally:
        for pid in pids:  # the vehicle's processes outlive a killed gcs by design
            try:
                os.kill(pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        rig.close()
    recs = _records(data)
    msgs = [r for r in recs if isinstance(r, Message)]
    assert len(msgs) > 400, len(msgs)
    last = max(m.log_time for m in msgs) / 1e9
    assert t_kill - last <= 1.0, t_kill - last
    assert not data.endswith(b"\x89MCAP0\r\n")  # no summary: it was a crash, and still readable

    # The first listing repairs it: the standard reader's default call then reads every message the crash left,
    # and the original is kept beside it. (Aged first: a file modified in the last 10 s may still be recorded.)
    # A copy goes through the CLI's listing, the file itself through the restarted gcs's GET /api/logs.
    old = time.time() - 60
    os.utime(logs[0], (old, old))
    cli_home = tmp_path / "cli-home"
    (cli_home / "logs").mkdir(parents=True)
    copy = cli_home / "logs" / logs[0].name
    copy.write_bytes(data)
    os.utime(copy, (old, old))
    out = subprocess.run([sys.executable, "-m", "xwing", "logs", "--home", str(cli_home)], capture_output=True,
                         text=True, timeout=120)
    print(out.stderr.strip())
    assert out.returncode == 0 and f"repaired {logs[0].name}" in out.stderr, (out.stdout, out.stderr)
    again = GcsRig(rig.home, vehicles=0, command="gcs")
    try:
        listed = again.http(again.viewer, "rec").get("/api/logs").json()
    finally:
        again.close()
    assert logs[0].name in [e["name"] for e in listed] and not any(e["name"].endswith(".cut") for e in listed)
    from mcap.reader import make_reader

    with open(logs[0], "rb") as fh:
        read = list(make_reader(fh).iter_messages())
    assert len(read) == len(msgs), (len(read), len(msgs))
    assert (t_kill - max(m.log_time for _, _, m in read) / 1e9) <= 1.0
    assert logs[0].with_name(logs[0].name + ".cut").read_bytes() == data
    with open(copy, "rb") as fh:
        assert len(list(make_reader(fh).iter_messages())) == len(msgs)
    twice = subprocess.run([sys.executable, "-m", "xwing", "logs", "--home", str(cli_home)], capture_output=True,
                           text=True, timeout=120)
    assert "repaired" not in twice.stderr  # once


def test_onboard_log_survives_a_cut(tmp_path):
    log = OnboardLog(tmp_path, "x9", {"airframe": "quad"})
    path = log.open()
    for i in range(1000):
        log.write([float(i)] * len(FIELDS))
    log.close()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - RECORD.size // 2])  # a crash in the middle of a record
    head, rec = read_onboard(path)
    assert head["vehicle"] == "x9" and len(rec) == 999 and rec["t"][-1] == 998.0
