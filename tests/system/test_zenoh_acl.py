"""The router configs of docker/ enforce what docs/deployment.md says, with real Zenoh sessions on loopback.

The shipped files are loaded as they are (docker/zenohd.json5: user/password identities over TCP;
docker/zenohd-tls.json5: mutual TLS, the certificate's common name as identity); only the listen endpoint
and the paths of the secrets, which docker/make-secrets.sh writes here into a temporary folder, are changed.
Identities: gcs, the vehicles x1 and x2, a read-only viewer and a "stranger" the rules do not name.
Multicast scouting is off everywhere and every endpoint is explicit.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import zenoh

if TYPE_CHECKING:
    from flight.bus import Bus
    from gcs.fleet import Fleet

pytestmark = [pytest.mark.docker, pytest.mark.sitl]

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
ROUTER_SECRETS = "/etc/zenoh/secrets/"
"""Where docker/compose.yaml mounts the router's secrets: the shipped configs point there."""
CLIENT_SECRETS = "/etc/xwing/zenoh/"
"""Where docker/compose.yaml mounts an identity's folder in its service: make-secrets.sh's default."""
IDENTITIES = ("gcs", "x1", "x2", "viewer", "stranger")
VARIANTS = {"usrpwd": ("zenohd.json5", "tcp/127.0.0.1:{port}"), "tls": ("zenohd-tls.json5", "tls/localhost:{port}")}
SETTLE = 3.0
"""Longest wait for something that must arrive [s] (declarations propagating, a query's answer)."""
SILENCE = 1.0
"""How long something that must NOT arrive is watched for [s]: longer than the same path took for the gcs."""


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


def make_secrets(out: Path, *identities: str) -> Path:
    env = {k: v for k, v in os.environ.items() if not k.startswith("XWING_")}
    subprocess.run(["sh", str(DOCKER / "make-secrets.sh"), str(out), *identities], check=True, env=env,
                   capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    return make_secrets(tmp_path_factory.mktemp("secrets"), *IDENTITIES)


def config_file(src: Path, replace: dict[str, str], dst: Path) -> Path:
    """A copy of ``src`` with the secrets' paths moved; fails if a path to move is not in the file."""
    text = src.read_text()
    for old, new in replace.items():
        assert old in text, f"{src.name}: expected a path under {old}"
        text = text.replace(old, new)
    dst.write_text(text)
    return dst


def router_config(variant: str, secrets: Path, port: int, tmp: Path) -> tuple[zenoh.Config, str]:
    name, endpoint = VARIANTS[variant]
    path = config_file(DOCKER / name, {ROUTER_SECRETS: f"{secrets}/zenohd/"}, tmp / f"router-{variant}.json5")
    cfg = zenoh.Config.from_file(str(path))
    endpoint = endpoint.format(port=port)
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    return cfg, endpoint


def client_config_path(variant: str, secrets: Path, ident: str, tmp: Path) -> Path:
    src = secrets / ident / f"{variant}.json5"
    if variant == "usrpwd":
        return src
    return config_file(src, {CLIENT_SECRETS: f"{secrets}/{ident}/"}, tmp / f"{ident}-{variant}.json5")


def client(variant: str, secrets: Path, ident: str, endpoint: str, tmp: Path) -> zenoh.Session:
    cfg = zenoh.Config.from_file(str(client_config_path(variant, secrets, ident, tmp)))
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(cfg)


def wait_until(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def replies(session: zenoh.Session, key: str, timeout: float = SILENCE) -> list[bytes]:
    return [bytes(r.ok.payload.to_bytes()) for r in session.get(key, payload=b"q", timeout=timeout)
            if r.ok is not None]


class Inbox:
    """Samples received by a subscriber: (key, payload) pairs."""

    def __init__(self):
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def payloads(self, key: str | None = None) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.items if key is None or k == key]


@dataclass(frozen=True)
class Listeners:
    """What the test watches on the router's far side: x1's command queryable and subscribers, everyone's ears."""

    asked: list[bytes]
    """Payloads of the queries that ran x1's command queryable, in order."""
    at_x1: Inbox
    """What x1 received on its command keys and on its gcs heartbeat."""
    heard: dict[str, Inbox]
    """What the gcs (xwing/*/state), the viewer and the stranger (xwing/**) received."""
    declared: list
    """The queryable and subscribers, to undeclare."""


def declare_x1_and_listeners(sessions: dict[str, zenoh.Session]) -> Listeners:
    """The vehicle x1: its command queryable, what is put on its command keys, its gcs heartbeat; and the gcs,
    the viewer and the stranger listening."""
    x1 = sessions["x1"]
    asked: list[bytes] = []

    def on_query(query):
        asked.append(bytes(query.payload.to_bytes()) if query.payload is not None else b"")
        query.reply(query.key_expr, b"accepted")

    decl = [x1.declare_queryable("xwing/x1/cmd/arm", on_query)]
    at_x1, heard = Inbox(), {i: Inbox() for i in ("gcs", "viewer", "stranger")}
    decl.append(x1.declare_subscriber("xwing/x1/cmd/**", at_x1))
    decl.append(x1.declare_subscriber("xwing/x1/heartbeat/gcs", at_x1))
    decl.append(sessions["gcs"].declare_subscriber("xwing/*/state", heard["gcs"]))
    decl.append(sessions["viewer"].declare_subscriber("xwing/**", heard["viewer"]))
    decl.append(sessions["stranger"].declare_subscriber("xwing/**", heard["stranger"]))
    return Listeners(asked, at_x1, heard, decl)


def check_the_gcs_query_is_answered(variant: str, gcs: zenoh.Session, asked: list[bytes]) -> int:
    """The gcs's query reaches the queryable and its answer comes back (this also waits for the declarations to
    cross the router). Returns how many times the queryable ran."""
    answered = []
    assert wait_until(lambda: answered.extend(replies(gcs, "xwing/x1/cmd/arm", 0.5)) or answered, SETTLE), \
        f"{variant}: the gcs got no answer from xwing/x1/cmd/arm within {SETTLE} s"
    assert answered[0] == b"accepted" and asked[-1] == b"q"
    n_asked = len(asked)
    assert n_asked >= 1
    return n_asked


def check_nobody_elses_query_reaches_it(variant: str, sessions: dict[str, zenoh.Session], asked: list[bytes],
                                        n_asked: int) -> None:
    """Nobody else's query reaches x1's queryable: not the exact key, not a wildcard that covers it."""
    for ident in ("viewer", "x2", "stranger"):
        for key in ("xwing/x1/cmd/arm", "xwing/x1/cmd/*", "xwing/*/cmd/**", "xwing/**"):
            got = replies(sessions[ident], key)
            assert got == [], f"{variant}: {ident}'s query on {key} was answered: {got}"
    assert len(asked) == n_asked, f"{variant}: the queryable ran {len(asked) - n_asked} time(s) for others"


def check_only_the_gcs_puts_arrive(variant: str, sessions: dict[str, zenoh.Session], at_x1: Inbox) -> None:
    """Puts on the command keys and forged heartbeats: only the gcs's arrive."""
    for ident in ("viewer", "x2", "stranger"):
        sessions[ident].put("xwing/x1/cmd/arm", f"cmd from {ident}".encode())
        sessions[ident].put("xwing/x1/heartbeat/gcs", f"heartbeat from {ident}".encode())
    sessions["gcs"].put("xwing/x1/cmd/arm", b"cmd from gcs")
    sessions["gcs"].put("xwing/x1/heartbeat/gcs", b"heartbeat from gcs")
    assert wait_until(lambda: len(at_x1.payloads()) >= 2, SETTLE), f"{variant}: the gcs's puts did not arrive"
    time.sleep(SILENCE)
    assert sorted(at_x1.payloads()) == [b"cmd from gcs", b"heartbeat from gcs"], \
        f"{variant}: the vehicle received {at_x1.payloads()}"


def check_streams_reach_whom_they_should(variant: str, x1: zenoh.Session, x2: zenoh.Session,
                                         heard: dict[str, Inbox]) -> list:
    """Streams, from declared publishers as flight/bus.py makes them (a publisher sends only where the router
    declared a matching subscriber, and the gcs subscribes with a wildcard): each vehicle's under its own prefix
    reach the gcs and the viewer; x2 cannot speak for x1; the stranger hears nothing; the viewer saw the gcs's
    command on the wire, never another's. Returns the publishers, to undeclare."""
    pubs = {k: s.declare_publisher(k) for k, s in (("xwing/x1/state", x1), ("xwing/x2/state", x2))}
    forger = x2.declare_publisher("xwing/x1/state")
    # Every publisher, the forger's too, knows of a subscriber: what is refused below, the router refused.
    assert wait_until(lambda: all(p.matching_status.matching for p in (*pubs.values(), forger)), SETTLE), \
        f"{variant}: a publisher saw no matching subscriber within {SETTLE} s"
    for i in range(20):
        pubs["xwing/x1/state"].put(f"x1 state {i}".encode())
        pubs["xwing/x2/state"].put(f"x2 state {i}".encode())
        forger.put(b"forged by x2")
    assert wait_until(lambda: len(heard["gcs"].payloads()) >= 40, SETTLE), \
        f"{variant}: the gcs got {len(heard['gcs'].payloads())} of 40 states within {SETTLE} s"
    assert wait_until(lambda: len(heard["viewer"].payloads("xwing/x2/state")) >= 20, SETTLE)
    time.sleep(SILENCE / 2)
    assert heard["gcs"].payloads("xwing/x1/state") == [f"x1 state {i}".encode() for i in range(20)]
    assert heard["gcs"].payloads("xwing/x2/state") == [f"x2 state {i}".encode() for i in range(20)]
    assert b"forged by x2" not in heard["viewer"].payloads()
    assert len(heard["viewer"].payloads("xwing/x1/state")) == 20
    # (A session's own puts reach its own subscribers without the router: those are left out.)
    from_others = [p for p in heard["stranger"].payloads() if not p.endswith(b"from stranger")]
    assert from_others == [], f"{variant}: the stranger heard {from_others[:3]}"
    # The viewer saw the gcs's command on the wire (read-only access to everything), never another's.
    assert [p for p in heard["viewer"].payloads("xwing/x1/cmd/arm") if p != b"cmd from viewer"] \
        == [b"cmd from gcs"]
    return [*pubs.values(), forger]


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_commands_reach_a_vehicle_only_from_the_gcs(variant, secrets, tmp_path):
    """Queries and puts on x1's command keys reach it only from the gcs; streams reach whom the rules say."""
    cfg, endpoint = router_config(variant, secrets, free_port(), tmp_path)
    router = zenoh.open(cfg)
    sessions = {}
    try:
        for ident in IDENTITIES:
            sessions[ident] = client(variant, secrets, ident, endpoint, tmp_path)
        seen = declare_x1_and_listeners(sessions)
        n_asked = check_the_gcs_query_is_answered(variant, sessions["gcs"], seen.asked)
        check_nobody_elses_query_reaches_it(variant, sessions, seen.asked, n_asked)
        check_only_the_gcs_puts_arrive(variant, sessions, seen.at_x1)
        pubs = check_streams_reach_whom_they_should(variant, sessions["x1"], sessions["x2"], seen.heard)
        # Seconds later, still only the gcs's queries ran the vehicle's handler.
        assert len(seen.asked) == n_asked, \
            f"{variant}: the queryable ran {len(seen.asked) - n_asked} time(s) late for others"
        for d in (*seen.declared, *pubs):
            d.undeclare()
    finally:
        for sess in sessions.values():
            sess.close()
        router.close()


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_a_forged_gcs_identity_cannot_connect(variant, secrets, tmp_path):
    cfg, endpoint = router_config(variant, secrets, free_port(), tmp_path)
    router = zenoh.open(cfg)
    try:
        if variant == "usrpwd":
            forged = tmp_path / "forged.json5"
            forged.write_text((secrets / "gcs" / "usrpwd.json5").read_text().replace(
                'password: "', 'password: "not-'))
            anonymous = tmp_path / "anonymous.json5"
            anonymous.write_text("{ scouting: { multicast: { enabled: false } } }")
            attempts = {"wrong password": forged, "no credentials": anonymous}
        else:
            # The right common name, signed by another CA.
            rogue = make_secrets(tmp_path / "rogue", "gcs")
            no_cert = tmp_path / "no-cert.json5"
            no_cert.write_text(json.dumps({"scouting": {"multicast": {"enabled": False}}, "transport": {"link": {
                "tls": {"root_ca_certificate": f"{secrets}/gcs/ca.pem"}}}}))
            attempts = {"another CA's CN=gcs": client_config_path("tls", rogue, "gcs", tmp_path),
                        "no certificate": no_cert}
        for what, path in attempts.items():
            c = zenoh.Config.from_file(str(path))
            c.insert_json5("mode", json.dumps("client"))
            c.insert_json5("connect/endpoints", json.dumps([endpoint]))
            c.insert_json5("connect/timeout_ms", "0")
            t0 = time.monotonic()
            with pytest.raises(zenoh.ZError):
                zenoh.open(c).close()
            assert time.monotonic() - t0 < SETTLE, f"{variant}: refusing '{what}' took too long"
        # And the real gcs identity does connect to the same router (the refusals above are the ACL's).
        client(variant, secrets, "gcs", endpoint, tmp_path).close()
    finally:
        router.close()


def start_acl_router(secrets: Path, tmp_path: Path, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    """`xwing router --config docker/zenohd.json5` on a free loopback port, once it listens: (process, endpoint)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router_file = config_file(DOCKER / "zenohd.json5", {ROUTER_SECRETS: f"{secrets}/zenohd/"}, tmp_path / "r.json5")
    router = subprocess.Popen([sys.executable, "-m", "xwing", "router", "--config", str(router_file),
                               "--listen", endpoint, "--duration", "60"], cwd=REPO, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15.0), "xwing router did not listen within 15 s"
    return router, endpoint


def x1_status(fleet: Fleet) -> dict | None:
    v = fleet.get("x1")
    return v.status if v is not None and v.status else None


def wait_x1_healthy(fleet: Fleet, procs: list[subprocess.Popen]) -> None:
    """Flight's status reaches the gcs; the FC link (UDP), mocap (sim -> router -> flight) and the gcs's heartbeat
    (gcs -> router -> flight) are all fresh in it, and x1 is disarmed. On a timeout the message has both
    processes' output."""
    def healthy():
        st = x1_status(fleet)
        return st is not None and st["fc_link_age"] is not None and st["fc_link_age"] < 1.5 \
            and st["mocap_age"] is not None and st["mocap_age"] < 0.25 \
            and st["gcs_age"] is not None and st["gcs_age"] < 0.5

    ok = wait_until(healthy, 20.0)
    if not ok:
        for p in procs:
            p.kill()
        out = [p.communicate(timeout=5)[0].decode(errors="replace")[-800:] for p in procs]
        pytest.fail(f"no healthy status from x1 within 20 s: {x1_status(fleet)}; sim: {out[0]}; flight: {out[1]}")
    assert x1_status(fleet)["mode"] == "disarmed" and x1_status(fleet)["armed"] is False


def check_only_the_gcs_commands_x1(fleet: Fleet, viewer_bus: Bus) -> None:
    """A viewer's command is not answered and changes nothing; the gcs's is answered."""
    assert viewer_bus.query("xwing/x1/cmd/arm", b'{"verb": "arm"}', timeout=SILENCE) == []
    assert viewer_bus.query("xwing/x1/sim/control", b'{"link_lost": true}', timeout=SILENCE) == []
    reply = fleet.command("x1", "disarm", timeout=SETTLE)
    assert reply["verb"] == "disarm" and isinstance(reply["accepted"], bool)
    time.sleep(0.3)
    assert x1_status(fleet)["armed"] is False and x1_status(fleet)["fc_link_age"] < 1.5, \
        "the viewer's link_lost got through"


def shut_down(fleet: Fleet | None, buses: tuple[Bus | None, ...], procs: list[subprocess.Popen],
              router: subprocess.Popen) -> None:
    """The fleet, then the buses, then sim and flight, then the router; a process deaf to SIGTERM for 10 s is
    killed."""
    if fleet is not None:
        fleet.close()
    for b in buses:
        if b is not None:
            b.close()
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in (*procs, router):
        if p is router and p.poll() is None:
            p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
        if p.stdout is not None:
            p.stdout.close()


def test_real_sim_and_flight_processes_through_the_acl_router(secrets, tmp_path):
    """`xwing sim` + `xwing flight` in client mode with x1's identity, the gcs's Fleet with the gcs identity.

    What docker/compose.yaml runs, on loopback, with `xwing router --config docker/zenohd.json5` in zenohd's
    place: MAVLink over UDP between the two processes, every Zenoh message through the router and its access
    control (mocap sim -> flight, status flight -> gcs, heartbeat gcs -> flight, commands).
    """
    from flight.bus import Bus
    from flight.busauth import BusAuth, ensure_key
    from gcs.fleet import CommandTimeout, Fleet

    bus_key = ensure_key(tmp_path / "home" / "bus.key")  # where the processes look ($XWING_HOME/bus.key)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "XWING_HOME": str(tmp_path / "home")}
    router, endpoint = start_acl_router(secrets, tmp_path, env)
    fc = f"udp:127.0.0.1:{free_udp_port()}"
    ident = str(secrets / "x1" / "usrpwd.json5")
    common = ["--vehicle", "x1", "--fc", fc, "--zenoh-mode", "client", "--zenoh-connect", endpoint,
              "--zenoh-config", ident, "--duration", "40"]
    procs = []
    fleet = gcs_bus = viewer_bus = None
    try:
        for argv in (["sim", *common], ["flight", *common, "--log-dir", "none"]):
            procs.append(subprocess.Popen([sys.executable, "-m", "xwing", *argv], cwd=REPO, env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
        gcs_bus = Bus("client", connect=[endpoint], config_file=secrets / "gcs" / "usrpwd.json5",
                      auth=BusAuth(bus_key, "gcs"))
        fleet = Fleet(gcs_bus, operator="gcs")
        viewer_bus = Bus("client", connect=[endpoint], config_file=secrets / "viewer" / "usrpwd.json5")
        wait_x1_healthy(fleet, procs)
        check_only_the_gcs_commands_x1(fleet, viewer_bus)
    except CommandTimeout as err:
        pytest.fail(f"the gcs's command did not come back through the router: {err}")
    finally:
        shut_down(fleet, (gcs_bus, viewer_bus), procs, router)


def test_make_secrets_identities_match_the_router_rules(secrets):
    """Every identity the configs name has its files; the router's subjects are what make-secrets writes."""
    for variant, (name, _) in VARIANTS.items():
        acl = json.loads(zenoh.Config.from_file(str(DOCKER / name)).get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        field = "usernames" if variant == "usrpwd" else "cert_common_names"
        named = {n for s in acl["subjects"] for n in s[field]}
        assert named == {"gcs", "x1", "x2", "x3", "viewer"}, f"{name}: {named}"
        rules = {r["id"]: r for r in acl["rules"]}
        deny = rules["cmd-from-gcs-only"]
        assert deny["permission"] == "deny" and deny["key_exprs"] == ["xwing/*/cmd/**"]
        assert {"put", "query"} <= set(deny["messages"])
        gcs_rules = [p for p in acl["policies"] if p["subjects"] == ["gcs"]]
        assert len(gcs_rules) == 1 and "cmd-from-gcs-only" not in gcs_rules[0]["rules"]
    creds = dict(line.split(":", 1) for line in (secrets / "zenohd" / "credentials.txt").read_text().split())
    assert set(creds) == set(IDENTITIES) and all(len(p) == 48 for p in creds.values())
    for ident in IDENTITIES:
        for f in ("ca.pem", "cert.pem", "key.pem", "usrpwd.json5", "tls.json5"):
            path = secrets / ident / f
            assert path.is_file() and path.stat().st_mode & 0o077 == 0, f"{path}: missing or readable by others"
    out = subprocess.run(["openssl", "x509", "-noout", "-subject", "-in", str(secrets / "x1" / "cert.pem")],
                         capture_output=True, text=True, check=True).stdout
    assert out.replace(" ", "").strip() == "subject=CN=x1"
