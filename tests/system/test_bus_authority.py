"""Only the gcs commands a vehicle: every xwing message on Zenoh is sealed with the bus key (flight/busauth.py).

The authenticator itself first (what it refuses and why), then real sessions on loopback (the fleet lists only
vehicles that hold the key), then the running system: `xwing up` (gcs + sim + flight processes), peer mode and
through an `xwing router`, with a foreign Zenoh session that never had the key sending 100 commands.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time

import pytest
import zenoh
from gcs_rig import GcsRig, free_port

from flight import schemas as S
from flight.bus import Bus
from flight.busauth import WINDOW_S, BusAuth, BusKeyError, ensure_key, load_key
from gcs.fleet import Fleet

pytestmark = pytest.mark.sitl


# ---- the authenticator ----------------------------------------------------------------------------------------
def test_the_authenticator_refuses_what_it_must_and_says_why():
    key = secrets.token_bytes(32)
    gcs, vehicle = BusAuth(key, "gcs"), BusAuth(key, "flight.x1")
    body, where = b'{"verb": "kill"}', "xwing/x1/cmd/kill"
    att = gcs.seal(where, body)
    assert vehicle.check(where, body, att) is None
    refused = {
        "replayed": vehicle.check(where, body, att),  # the same message again
        "unauthenticated": vehicle.check(where, body, None),
        "forged (payload)": vehicle.check(where, b'{"verb": "arm"}', gcs.seal(where, body)),
        "forged (key expr)": vehicle.check("xwing/x2/cmd/kill", body, gcs.seal(where, body)),
        "forged (key)": vehicle.check(where, body, BusAuth(secrets.token_bytes(32), "gcs").seal(where, body)),
        "malformed": vehicle.check(where, body, b"xw1 gcs 12 zz"),
    }
    late = BusAuth(key, "gcs", clock=lambda: time.time_ns() - int((WINDOW_S + 5) * 1e9))
    refused["stale"] = vehicle.check(where, body, late.seal(where, body))
    for case, reason in refused.items():
        assert reason is not None and reason.startswith(case.split(" ")[0]), (case, reason)
    assert vehicle.accepted == 1 and sum(vehicle.refused.values()) == len(refused), vehicle.refused
    # Concurrent senders seal distinct, increasing counters; the receiver takes each once, in any order.
    atts = [gcs.seal(where, body) for _ in range(50)]
    assert all(vehicle.check(where, body, a) is None for a in reversed(atts))


def test_the_key_file_is_created_0600_and_a_readable_one_is_refused(tmp_path):
    path = tmp_path / "home" / "bus.key"
    key = ensure_key(path)
    assert len(key) == 32 and path.stat().st_mode & 0o777 == 0o600 and ensure_key(path) == key
    path.chmod(0o644)
    with pytest.raises(BusKeyError, match="chmod 600"):
        load_key(path)
    with pytest.raises(BusKeyError, match="no bus key"):
        load_key(tmp_path / "missing.key")


# ---- real sessions --------------------------------------------------------------------------------------------
def _status(vid: str, seq: int, mode: str = "disarmed") -> bytes:
    return S.encode(S.Status(vehicle=vid, seq=seq, t=float(seq), wall=time.time(), mode=mode, armed=False,
                             arming_failures=[], latched=[], fc_link_age=0.1, mocap_age=0.01, gcs_age=0.1,
                             airframe="xwing-naca0015", controller="indi"))


def test_the_fleet_lists_only_vehicles_that_hold_the_key():
    key = secrets.token_bytes(32)
    ep = f"tcp/127.0.0.1:{free_port()}"
    gcs_bus = Bus(listen=[ep], auth=BusAuth(key, "gcs"))
    fleet = Fleet(gcs_bus)
    vehicle = Bus(connect=[ep], auth=BusAuth(key, "flight.x1"))
    spoofer = Bus(connect=[ep])  # a well-formed status, but no key
    other_key = Bus(connect=[ep], auth=BusAuth(secrets.token_bytes(32), "flight.x1"))
    try:
        time.sleep(0.5)
        for i in range(30):
            vehicle.publish("xwing/x1/status", _status("x1", i + 1), reliable=True)
            spoofer.publish(f"xwing/x{i + 2}/status", _status(f"x{i + 2}", 1), reliable=True)
            spoofer.publish("xwing/x1/status", _status("x1", 1000 + i, mode="tracking"), reliable=True)
            other_key.publish("xwing/x1/status", _status("x1", 2000 + i, mode="killed"), reliable=True)
            time.sleep(0.01)
        assert fleet.wait_for("x1", 5.0) is not None
        time.sleep(0.5)
        counts = fleet.bus_counts()
        print(f"fleet: {fleet.ids()}, x1 mode {fleet.get('x1').status['mode']}, refused {counts['refused']}")
        assert fleet.ids() == ["x1"] and fleet.get("x1").status["mode"] == "disarmed"
        assert counts["refused"].get("unauthenticated", 0) >= 55 and counts["refused"].get("forged", 0) >= 28, counts
    finally:
        fleet.close()
        for b in (vehicle, spoofer, other_key, gcs_bus):
            b.close()


# ---- the running system ---------------------------------------------------------------------------------------
FOREIGN = [("cmd/arm", {"verb": "arm"}), ("cmd/kill", {"verb": "kill"}),
           ("cmd/params", {"verb": "params", "args": {"supervisor": {"gcs_timeout": 9.0}}}),
           ("sim/control", {"wind": [6.0, 0.0, 0.0]})]


def _ask(session: zenoh.Session, key: str, payload: bytes, attachment: bytes | None = None) -> list[dict]:
    return [json.loads(bytes(r.ok.payload.to_bytes())) for r in
            session.get(key, payload=payload, attachment=attachment, timeout=3.0) if r.ok is not None]


def _session(endpoint: str, mode: str) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(c)


@pytest.fixture(params=["peer", "router"])
def up(request, tmp_path):
    router = None
    if request.param == "router":
        ep = f"tcp/127.0.0.1:{free_port()}"
        log = open(tmp_path / "router.out", "wb")  # noqa: SIM115
        router = subprocess.Popen([sys.executable, "-m", "xwing", "router", "--listen", ep], stdout=log,
                                  stderr=subprocess.STDOUT)
        time.sleep(1.5)
    rig = GcsRig(tmp_path / "home", vehicles=1, router=ep if router else None)
    try:
        yield request.param, rig
    finally:
        rig.close()
        if router is not None:
            router.terminate()
            router.wait(10)


def test_a_foreign_session_commands_nothing_and_a_replay_is_refused(up):
    how, rig = up
    status = rig.wait_vehicle("x1")
    assert status["mode"] == "disarmed", status
    foreign = _session(rig.zenoh, "client" if how == "router" else "peer")
    try:
        time.sleep(1.0)
        answered, accepted = 0, []
        for i in range(100):
            suffix, body = FOREIGN[i % len(FOREIGN)]
            for reply in _ask(foreign, f"xwing/x1/{suffix}", json.dumps(body).encode()):
                answered += 1
                if reply["accepted"]:
                    accepted.append((suffix, reply))
                else:
                    assert "not from the gcs" in reply["reason"], reply
        with rig.http() as c:
            v = c.get("/api/vehicles/x1").json()
        print(f"{how}: 100 foreign commands, {answered} answered (refusals), {len(accepted)} accepted; "
              f"vehicle mode {v['mode']}")
        assert accepted == [] and v["mode"] == "disarmed", (accepted, v)

        # Counted and reported: the flight process's status and a security event from it and from the sim.
        end = time.monotonic() + 10
        while time.monotonic() < end:
            with rig.http() as c:
                v = c.get("/api/vehicles/x1").json()
                texts = [e["text"] for e in c.get("/api/vehicles/x1/events").json() if e.get("topic") == "security"]
            if v["bus_refused"] >= 75 and any(t.startswith("sim: refused") for t in texts):
                break
            time.sleep(0.5)
        print(f"{how}: the vehicle counts {v['bus_refused']} refused; security events {texts}")
        assert v["bus_auth"] is True and v["bus_refused"] >= 75, v
        assert any(t.startswith("refused") for t in texts) and any(t.startswith("sim: refused") for t in texts), texts

        # A message sealed with the key is obeyed once; the same bytes again (a replay) are refused.
        auth = BusAuth(load_key(rig.home / "bus.key"), "test")
        body = json.dumps({"verb": "params", "args": {"supervisor": {"gcs_timeout": 0.5}}}).encode()
        att = auth.seal("xwing/x1/cmd/params", body)
        first = _ask(foreign, "xwing/x1/cmd/params", body, att)
        again = _ask(foreign, "xwing/x1/cmd/params", body, att)
        print(f"{how}: sealed params {first[0]['reason']!r}; replayed: {again[0]['reason']!r}")
        assert first[0]["accepted"] and not again[0]["accepted"] and "replayed" in again[0]["reason"], (first, again)
    finally:
        foreign.close()


# ---- malformed messages in flight -----------------------------------------------------------------------------
def _junk(rng, i: int) -> bytes:
    pool = [b"{}", b"[]", b"null", b"nan", b"\xff\xfe\x00", b"{" * 2000, b'{"verb": "kill"}', b'{"position": [1e308]}',
            b'{"kind": "mocap", "vehicle": "x1", "seq": 1, "t": NaN}',
            json.dumps({"vehicle": "x1", "mode": 7}).encode(),
            json.dumps({"verb": "params", "args": {"supervisor": {"gcs_timeout": -1}}}).encode()]
    return rng.choice(pool) if i % 3 else rng.randbytes(rng.randint(0, 400))


def test_a_thousand_malformed_messages_on_every_key_change_nothing_in_flight(tmp_path):
    """Hovering: 1000 random messages on every key the gcs and the flight process read, half of them sealed with
    the bus key (a key holder's bug) so they reach the parsers: no failsafe, no thread lost, the hold unchanged."""
    import random

    rig = GcsRig(tmp_path / "home", vehicles=1)
    key = load_key(rig.home / "bus.key")
    watch = Bus(connect=[rig.zenoh], auth=BusAuth(key, "watch"))
    states: list[tuple[float, dict]] = []

    def on_state(_k, payload):  # the vehicle's own states (the fuzzer's sealed junk lands here too)
        m = json.loads(payload)
        if isinstance(m, dict) and m.get("kind") == "state" and isinstance(m.get("position_error"), float):
            states.append((time.monotonic(), m))

    watch.subscribe("xwing/x1/state", on_state, verify=True)
    sealed, foreign = Bus(connect=[rig.zenoh], auth=BusAuth(key, "fuzz")), _session(rig.zenoh, "peer")
    try:
        rig.wait_vehicle("x1")
        with rig.http(rig.operator, "fuzz") as c:
            for verb, mode, timeout in (("arm", "armed", 5), ("takeoff", "hold", 25)):
                assert c.post(f"/api/vehicles/x1/{verb}").json()["accepted"], verb
                end = time.monotonic() + timeout
                while time.monotonic() < end and c.get("/api/vehicles/x1").json()["mode"] != mode:
                    time.sleep(0.2)
            assert c.get("/api/vehicles/x1").json()["mode"] == "hold"
            time.sleep(3.0)  # settled in hold
            t_base = time.monotonic()
            time.sleep(6.0)
            t_fuzz = time.monotonic()
            rng = random.Random(14)
            keys = [f"xwing/x1/{k}" for k in ("mocap", "heartbeat/gcs", "status", "state", "telemetry", "events",
                                              "truth")] + ["xwing/EVIL!/status", "xwing/x9/status"]
            queries = [f"xwing/x1/cmd/{v}" for v in S.COMMAND_VERBS] + ["xwing/x1/sim/control"]
            to_vehicle = to_gcs = 0  # foreign messages on keys the flight process / the gcs check
            for i in range(1000):
                payload = _junk(rng, i)
                if i % 4 == 3:  # a query (command, sim control), fire and forget
                    where = rng.choice(queries)
                    if i % 8 == 3:
                        sealed.session.get(where, payload=payload, attachment=sealed.auth.seal(where, payload),
                                           timeout=1.0)
                    else:
                        foreign.get(where, payload=payload, timeout=1.0)
                        to_vehicle += "/cmd/" in where
                elif i % 2:
                    sealed.publish(rng.choice(keys), payload)
                else:
                    where = rng.choice(keys)
                    foreign.put(where, payload)
                    to_vehicle += where.endswith(("/mocap", "/heartbeat/gcs"))
                    to_gcs += where.endswith(("/status", "/state", "/telemetry", "/events"))
                if i % 50 == 0:
                    time.sleep(0.02)
            time.sleep(3.0)
            t_end = time.monotonic()
            v = c.get("/api/vehicles/x1").json()
            events = c.get("/api/vehicles/x1/events").json()
            health = c.get("/api/health").json()
        base = [s["position_error"] for t, s in states if t_base <= t < t_fuzz]
        during = [s["position_error"] for t, s in states if t_fuzz <= t < t_end]
        gaps = max(b[0] - a[0] for a, b in zip(states, states[1:], strict=False) if a[0] >= t_base)
        rms = lambda xs: (sum(x * x for x in xs) / len(xs)) ** 0.5  # noqa: E731
        failsafes = [e["text"] for e in events if e.get("topic") == "failsafe"]
        print(f"hold error RMS {100 * rms(base):.2f} cm before, {100 * rms(during):.2f} cm during the 1000 "
              f"messages ({t_end - t_fuzz:.1f} s); largest state gap {1000 * gaps:.0f} ms; mode {v['mode']}; "
              f"vehicle refused {v['bus_refused']} of {to_vehicle} foreign; gcs {health['bus']} of {to_gcs} foreign; "
              f"failsafe events {failsafes}")
        assert v["mode"] == "hold" and health["vehicles"] == ["x1"], (v, health)
        assert not failsafes, failsafes
        assert len(during) >= 50 * (t_end - t_fuzz) and gaps < 0.5, (len(during), gaps)
        assert abs(rms(during) - rms(base)) <= 0.01, (rms(base), rms(during))
        # Every foreign one refused and counted (Zenoh on loopback drops none of these few hundred).
        assert v["bus_refused"] >= 0.95 * to_vehicle and sum(health["bus"]["refused"].values()) >= 0.95 * to_gcs, \
            (v["bus_refused"], to_vehicle, health, to_gcs)
    finally:
        foreign.close()
        sealed.close()
        watch.close()
        rig.close()
