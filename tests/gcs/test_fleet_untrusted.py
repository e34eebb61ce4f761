"""The gcs treats every Zenoh message as untrusted: 1000 malformed messages on the keys it subscribes to, real
sessions on loopback, never stop its heartbeat to a real vehicle nor list a vehicle that is not one."""

import json
import random
import socket
import time

from flight import schemas as S
from flight.bus import Bus
from gcs.fleet import Fleet


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(vid: str, seq: int) -> bytes:
    return S.encode(S.Status(vehicle=vid, seq=seq, t=float(seq), wall=time.time(), mode="disarmed", armed=False,
                             arming_failures=[], latched=[], fc_link_age=0.1, mocap_age=0.01, gcs_age=0.1,
                             airframe="xwing-naca0015", controller="indi"))


def test_malformed_messages_are_dropped_and_the_heartbeat_goes_on():
    ep = f"tcp/127.0.0.1:{_port()}"
    gcs_bus = Bus(listen=[ep])
    fleet = Fleet(gcs_bus)
    vehicle, evil = Bus(connect=[ep]), Bus(connect=[ep])
    beats = []
    vehicle.subscribe("xwing/x1/heartbeat/gcs", lambda _k, p: beats.append(time.monotonic()))
    try:
        time.sleep(0.5)
        vehicle.publish("xwing/x1/status", _status("x1", 1), reliable=True)
        assert fleet.wait_for("x1", 5.0) is not None
        rng = random.Random(7)
        junk = [b"{}", b"[]", b"null", b"\xff\xfe", b"{\"mode\": 1}", json.dumps({"vehicle": "x2"}).encode(),
                _status("x9", 1), b"nan", b"{" * 1000]
        keys = ["xwing/EVIL!/status", "xwing/x1/status", "xwing/x1/state", "xwing/x1/telemetry", "xwing/x1/events",
                "xwing/x7/status", "xwing/" + "a" * 40 + "/status"]
        t0 = time.monotonic()
        for i in range(1000):
            evil.publish(rng.choice(keys), rng.choice(junk) if i % 3 else rng.randbytes(rng.randint(0, 300)),
                         reliable=True)
            if i % 100 == 0:
                time.sleep(0.02)
                vehicle.publish("xwing/x1/status", _status("x1", i + 2), reliable=True)
        time.sleep(1.0)
        span = time.monotonic() - t0
        during = [b for b in beats if b >= t0]
        # 10 Hz all along: no gap of more than 0.4 s (the vehicle's failsafe waits 0.5 s).
        gaps = [b - a for a, b in zip(during, during[1:], strict=False)]
        assert len(during) >= 0.7 * 10 * span and max(gaps) < 0.4, (len(during), span, max(gaps))
        assert fleet.ids() == ["x1"], fleet.ids()  # a status naming another id, or a bad key, lists nobody
        assert fleet.dropped >= 300
    finally:
        fleet.close()
        for b in (vehicle, evil, gcs_bus):
            b.close()
