"""The live Foxglove server of a real `xwing up --foxglove`, spoken to as Foxglove's app does (a plain WebSocket
client with the SDK's subprotocol): the channels are advertised with Foxglove's schemas, the pose channel
delivers >= 45 Hz for 10 s and its poses are the vehicle's, and without a viewer token nothing is served."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
import time

import pytest
import websockets
from gcs_rig import GcsRig
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import InvalidStatus

pytestmark = pytest.mark.sitl
SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01
"""Foxglove WebSocket protocol: a binary frame of message data (op, u32 subscription id, u64 log time, payload)."""


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = GcsRig(tmp_path_factory.mktemp("foxglove"), extra=["--foxglove"])
    try:
        r.wait_vehicle("x1")
        yield r
    finally:
        r.close()


async def _advertised(ws, want: set[str], timeout: float = 20.0) -> dict[str, dict]:
    channels: dict[str, dict] = {}
    end = time.monotonic() + timeout
    while not want <= set(channels) and time.monotonic() < end:
        try:
            msg = await asyncio.wait_for(ws.recv(), 1.0)
        except TimeoutError:
            continue
        if isinstance(msg, str):
            d = json.loads(msg)
            if d.get("op") == "advertise":
                channels.update({c["topic"]: c for c in d["channels"]})
    return channels


def test_pose_channel_streams_the_vehicle_at_100_hz(rig):
    pose_topic = "xwing/x1/foxglove/pose"

    async def run():
        url = f"ws://127.0.0.1:{rig.port}/foxglove?token={rig.viewer}"
        async with websockets.connect(url, subprotocols=[SUBPROTOCOL], proxy=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            channels = await _advertised(ws, {pose_topic, "xwing/x1/foxglove/tf", "xwing/x1/state"})
            pose = channels[pose_topic]
            assert pose["schemaName"] == "foxglove.PoseInFrame" and pose["encoding"] == "protobuf", pose
            assert channels["xwing/x1/foxglove/tf"]["schemaName"] == "foxglove.FrameTransform"
            assert channels["xwing/x1/state"]["schemaName"] == "State" and channels["xwing/x1/state"][
                "encoding"] == "json"
            decode = DecoderFactory().decoder_for("protobuf", Schema(
                id=1, name=pose["schemaName"], encoding="protobuf", data=base64.b64decode(pose["schema"])))
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": pose["id"]}]}))
            frames, t0 = [], None
            while t0 is None or time.monotonic() - t0 < 10.0:
                msg = await asyncio.wait_for(ws.recv(), 5.0)
                if isinstance(msg, bytes) and msg[0] == OP_MESSAGE_DATA:
                    sub, _log_ns = struct.unpack_from("<IQ", msg, 1)
                    assert sub == 7
                    if t0 is None:
                        t0 = time.monotonic()  # counted from the first frame: the subscription's set-up is not
                    else:
                        frames.append(decode(msg[13:]))
            return frames

    frames = asyncio.run(run())
    rate = len(frames) / 10.0
    print(f"Foxglove pose channel: {rate:.1f} Hz over 10 s")
    assert rate >= 45.0, rate
    with rig.http(rig.viewer, "fox") as c:
        st = c.get("/api/vehicles/x1").json()["state"]
    last = frames[-1].pose
    # On the ground and still: the newest pose is the REST state's within the estimate's noise (1 cm, 0.5 deg).
    assert math.dist((last.position.x, last.position.y, last.position.z), st["position"]) < 0.01
    q = last.orientation
    dot = abs(q.w * st["q_wxyz"][0] + q.x * st["q_wxyz"][1] + q.y * st["q_wxyz"][2] + q.z * st["q_wxyz"][3])
    assert 2 * math.degrees(math.acos(min(1.0, dot))) < 0.5
    assert all(f.frame_id == "world" for f in frames)


def _refusal(url: str, **kw) -> int | None:
    async def run():
        try:
            async with websockets.connect(url, subprotocols=[SUBPROTOCOL], proxy=None, **kw) as ws:
                await asyncio.wait_for(ws.recv(), 5.0)
                return None
        except InvalidStatus as err:
            return err.response.status_code

    return asyncio.run(run())


def test_refused_without_a_viewer_token(rig):
    base = f"ws://127.0.0.1:{rig.port}/foxglove"
    assert _refusal(base) == 403
    assert _refusal(base + "?token=not-a-token") == 403
    assert _refusal(base + f"?token={rig.operator}") == 403  # an operator token never goes in a URL
    assert _refusal(base, additional_headers={"Authorization": "Bearer wrong"}) == 403
    # A script's header carries either token.
    assert _refusal(base, additional_headers={"Authorization": f"Bearer {rig.operator}"}) is None
    assert _refusal(base + f"?token={rig.viewer}") is None
