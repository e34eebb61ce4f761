"""Typed Zenoh payloads (issue 19): a plain eclipse-zenoh session, no xwing code, on a real `xwing up`: every
sample under xwing/x1/ carries the encoding ``application/json;xwing.<Model>`` of its topic, and its JSON
validates against that model's JSON Schema as GET /api/schemas serves it (the same as `xwing schema`)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import jsonschema
import pytest
import zenoh
from gcs_rig import GcsRig

pytestmark = pytest.mark.sitl


def test_a_plain_zenoh_subscriber_knows_every_payloads_model_and_it_validates(tmp_path):
    rig = GcsRig(tmp_path / "home")
    try:
        rig.wait_vehicle("x1")
        with rig.http() as c:
            schemas = c.get("/api/schemas").json()
        cli = json.loads(subprocess.run([sys.executable, "-m", "xwing", "schema"], capture_output=True, text=True,
                                        check=True).stdout)
        assert cli == schemas  # one source for both
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([rig.zenoh]))
        got: dict[str, list[tuple[str, bytes]]] = {}
        lock = threading.Lock()

        def on_sample(s):
            with lock:
                got.setdefault(str(s.key_expr), []).append((str(s.encoding), bytes(s.payload.to_bytes())))

        with zenoh.open(conf) as session:
            session.declare_subscriber("xwing/x1/**", on_sample)
            time.sleep(3.0)
            # A query as a plain tool would make (unauthenticated: refused, but typed all the same).
            replies = list(session.get("xwing/x1/cmd/arm", payload=b"{}", timeout=3.0))
        topics = {k.split("/", 2)[2]: v for k, v in got.items()}
        assert {"state", "telemetry", "status", "mocap", "heartbeat/gcs"} <= set(topics), sorted(topics)
        models = {"state": "State", "telemetry": "Telemetry", "status": "Status", "mocap": "Mocap",
                  "heartbeat/gcs": "Heartbeat", "truth": "Truth", "events": "Event"}
        checked = 0
        for topic, samples in topics.items():
            name = models[topic]
            validator = jsonschema.Draft202012Validator(schemas[name])
            for enc, payload in samples[:20]:
                assert enc == f"application/json;xwing.{name}", (topic, enc)
                validator.validate(json.loads(payload))
                checked += 1
        assert checked >= 80, checked
        ok = [r.ok for r in replies if r.ok is not None]
        assert ok and str(ok[0].encoding) == "application/json;xwing.CommandReply", [str(r.ok.encoding) for r in ok]
        reply = json.loads(bytes(ok[0].payload.to_bytes()))
        jsonschema.validate(reply, schemas["CommandReply"])
        assert reply["accepted"] is False  # no authenticator: refused, and said so in the typed reply
    finally:
        rig.close()
