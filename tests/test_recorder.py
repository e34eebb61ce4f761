"""Flight logs from a real `xwing up`: arm to disarm into MCAP with JSON Schemas, listed and downloaded by
REST, and a `kill -9` of the gcs losing at most the last second."""

from __future__ import annotations

import io
import json
import os
import signal
import time

import httpx
from gcs_rig import GcsRig
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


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


def test_flight_recorded_arm_to_disarm_with_schemas(tmp_path):
    rig = GcsRig(tmp_path / "home")
    try:
        rig.wait_vehicle("x1")
        c = rig.http(rig.operator, "rec")
        t_arm = time.time()
        _fly_hold(c, 5.0)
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
    recs = _records(data)
    schemas = {r.id: r for r in recs if isinstance(r, Schema)}
    channels = {r.id: r for r in recs if isinstance(r, Channel)}
    msgs = [r for r in recs if isinstance(r, Message)]
    topics = {ch.topic: ch for ch in channels.values()}
    assert {f"xwing/x1/{k}" for k in ("state", "telemetry", "status", "events", "cmd", "trajectory")} <= set(topics)
    for ch in channels.values():
        assert ch.message_encoding == "json" and schemas[ch.schema_id].encoding == "jsonschema"
        json.loads(schemas[ch.schema_id].data)
    meta = [r for r in recs if isinstance(r, Metadata)]
    assert meta and meta[0].metadata["airframe"] == "xwing-naca0015" and meta[0].metadata["vehicle"] == "x1"
    by_topic: dict[str, list] = {}
    for m in msgs:
        by_topic.setdefault(channels[m.channel_id].topic, []).append(m)
    flight_s = t_disarm - t_arm
    n_state = len(by_topic["xwing/x1/state"])
    # State at 100 Hz nominal (85-100 Hz seen under load) over the flight.
    assert 0.7 * 100 * flight_s < n_state < 1.2 * 100 * (flight_s + 1.5), (n_state, flight_s)
    verbs = [json.loads(m.data)["request"]["verb"] for m in by_topic["xwing/x1/cmd"]]
    assert verbs == ["arm", "takeoff", "land"], verbs
    states = [json.loads(m.data) for m in by_topic["xwing/x1/status"]]
    assert states[-1]["armed"] is False and any(st["armed"] for st in states)
    # The summary of a cleanly closed file: the footer magic is there.
    assert data.endswith(b"\x89MCAP0\r\n")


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
