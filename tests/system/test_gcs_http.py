"""The ground server's HTTP guards (issue 14) against a real ``xwing gcs`` on loopback (uvicorn, viser, Zenoh;
no vehicle needed): tokens in headers only and WebSocket tokens as a subprotocol, the 3D view behind a session
cookie, the Host allow-list, registered airframe names only, short 422 excerpts, the body, waypoint and
planning-budget limits, the anonymous planning rate limit, and the event loop's health under a flood of
100 000-waypoint plans. The pure pieces (Host parsing, the token bucket, the segment estimate) beside.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import threading
import time
from http.cookies import SimpleCookie

import httpx
import pytest
import viser
import websockets
from gcs_rig import GcsRig, socket_inodes, ws_auth, ws_refused

from flight.traj import builtins
from gcs import mission
from gcs.api import build_app
from gcs.api.app import ROUTERS
from gcs.api.errors import validation_error
from gcs.auth import Tokens
from gcs.guards import TokenBucket, allowed_hosts, host_name
from gcs.server import BODY_MAX, Gcs

pytestmark = pytest.mark.sitl

EXTRA_HOST = "gcs.example"
ORIGIN = "http://console.example:9000"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = GcsRig(tmp_path_factory.mktemp("http"), vehicles=0, command="gcs", scene=True,
               extra=["--allowed-host", EXTRA_HOST, "--origin", ORIGIN])
    try:
        yield r
    finally:
        r.close()


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def refill(seconds: float = 1.3) -> None:
    """Let the anonymous planning bucket of 127.0.0.1 fill up again (5 per second)."""
    time.sleep(seconds)


# ---- 1. tokens: headers on HTTP, a subprotocol or a header on WebSockets ----------------------------------
def test_api_routes_take_the_token_from_headers_only(rig):
    anon = rig.http()
    for method, path in (("GET", "/api/whoami"), ("GET", "/api/vehicles"), ("POST", "/api/vehicles/x1/arm"),
                         ("POST", "/api/viser/session")):
        r = anon.request(method, f"{path}?token={rig.operator}")
        assert r.status_code == 401, (path, r.text)
        d = r.json()["detail"]
        assert d["code"] == "unauthorized" and "Authorization: Bearer" in d["message"] and "header" in d["message"], d
        assert r.headers["www-authenticate"] == "Bearer"
    assert rig.http(rig.operator).get("/api/whoami").json()["role"] == "operator"
    assert anon.get("/api/whoami", headers={"X-Xwing-Token": rig.viewer}).json()["role"] == "viewer"
    # The page load keeps its ?token= (the page stores it and drops it from the address bar).
    r = anon.get(f"/?token={rig.operator}")
    assert r.status_code == 200 and "xwing console" in r.text


def test_websockets_take_the_token_as_a_subprotocol_or_a_header(rig):
    url = f"ws://127.0.0.1:{rig.port}/api/replay?console=t"

    async def accepted(**kw) -> str | None:
        async with websockets.connect(url, origin=rig.url, open_timeout=5, **kw) as ws:
            return ws.subprotocol

    assert asyncio.run(accepted(**ws_auth(rig.viewer))) == "xwing"  # the page's way; the token never echoed
    assert asyncio.run(accepted(additional_headers={"Authorization": f"Bearer {rig.operator}"})) is None
    assert asyncio.run(accepted(subprotocols=[f"xwing-token.{rig.viewer}"])) is None
    for bad_url, kw in ((url, {}), (url, {"token": "a-token-of-no-one-at-all"}),
                        (f"{url}&token={rig.viewer}", {}), (f"{url}&token={rig.viewer}", {"token": rig.viewer})):
        err = ws_refused(bad_url, **kw)
        assert isinstance(err, websockets.exceptions.InvalidStatus), (bad_url, kw, err)
        assert err.response.status_code == 403
    stream = f"ws://127.0.0.1:{rig.port}/api/vehicles/x1/stream?rate=10"
    assert ws_refused(f"{stream}&token={rig.viewer}").response.status_code == 403

    async def stream_open() -> str | None:
        async with websockets.connect(stream, origin=rig.url, open_timeout=5, **ws_auth(rig.viewer)) as ws:
            return ws.subprotocol

    assert asyncio.run(stream_open()) == "xwing"


# ---- 2. the 3D view behind a session cookie ----------------------------------------------------------------
def test_the_3d_view_needs_a_session_cookie(rig):
    anon = rig.http()
    assert anon.post("/api/viser/session").status_code == 401
    r = anon.get("/viser/")
    assert r.status_code == 401 and "POST /api/viser/session" in r.text, r.text
    r = rig.http(rig.viewer).post("/api/viser/session")
    assert r.status_code == 200 and r.json() == {"port": rig.view_port, "path": "/viser/"}, r.text
    cookie = SimpleCookie(r.headers["set-cookie"])["xwing_viser"]
    assert len(cookie.value) >= 40 and cookie["path"] == "/viser" and cookie["httponly"]
    assert cookie["samesite"].lower() == "strict" and cookie["max-age"] == str(12 * 3600)
    assert not cookie["secure"]  # plain HTTP on loopback; set over https
    jar = {"xwing_viser": cookie.value}
    page = httpx.get(f"{rig.url}/viser/", cookies=jar)
    assert page.status_code == 200 and b"<title>Viser</title>" in page.content
    assert httpx.get(f"{rig.url}/viser/", cookies={"xwing_viser": "forged"}).status_code == 401
    protocol = [f"viser-v{viser.__version__}"]
    url = f"ws://127.0.0.1:{rig.port}/viser"
    for headers in (None, {"Cookie": "xwing_viser=forged"}):
        err = ws_refused(url, subprotocols=protocol, origin=rig.url, additional_headers=headers)
        assert isinstance(err, websockets.exceptions.InvalidStatus) and err.response.status_code == 403, err

    async def first_frame() -> bytes:
        async with websockets.connect(url, subprotocols=protocol, origin=rig.url, proxy=None, open_timeout=5,
                                      additional_headers={"Cookie": f"xwing_viser={cookie.value}"}) as ws:
            return await asyncio.wait_for(ws.recv(), 5)

    assert len(asyncio.run(first_frame())) > 16  # viser's scene, through the proxy


def test_the_3d_view_has_a_port_and_an_origin_of_its_own(rig):
    """The 3D view's own port (``--view-port``; GcsRig gives a free one) serves /viser and nothing else, each answer
    marked Origin-Agent-Cluster (Chromium then draws the frame in a process of its own: docs/console.md); the
    session cookie the console's port set opens it (a cookie names no port); its WebSocket is accepted from the
    view's own origin, any other refused; viser's page carries the console's agent script first."""
    view = f"http://127.0.0.1:{rig.view_port}"
    r = rig.http(rig.viewer).post("/api/viser/session")
    jar = {"xwing_viser": SimpleCookie(r.headers["set-cookie"])["xwing_viser"].value}
    page = httpx.get(f"{view}/viser/?darkMode", cookies=jar, headers={"Accept-Encoding": "gzip"})
    assert page.status_code == 200 and page.headers["origin-agent-cluster"] == "?1", page.headers
    assert page.headers["content-encoding"] == "gzip" and b"<title>Viser</title>" in page.content
    head = page.content[:page.content.index(b"</head>")]
    assert head.count(b'<script src="/viser/xwing-agent.js"></script>') == 1, head[:400]
    assert head.index(b"xwing-agent.js") < head.index(b"<script", head.index(b"xwing-agent.js") + 10)
    agent = httpx.get(f"{view}/viser/xwing-agent.js", cookies=jar)
    assert agent.status_code == 200 and b"postMessage" in agent.content
    assert "javascript" in agent.headers["content-type"]
    assert httpx.get(f"{view}/viser/xwing-agent.js").status_code == 401  # no session, no script either
    for path in ("/api/health", "/", "/docs", "/openapi.json", "/static/app.js", "/viserx"):
        r = httpx.get(view + path, cookies=jar)
        assert r.status_code == 404 and "serves the 3D view only" in r.text, (path, r.status_code, r.text)
    assert httpx.get(f"{rig.url}/api/health").headers.get("origin-agent-cluster") is None  # the console's port: as was
    protocol = [f"viser-v{viser.__version__}"]
    url = f"ws://127.0.0.1:{rig.view_port}/viser"
    cookie = {"Cookie": f"xwing_viser={jar['xwing_viser']}"}

    async def first_frame(origin: str) -> bytes:
        async with websockets.connect(url, subprotocols=protocol, origin=origin, proxy=None, open_timeout=5,
                                      additional_headers=cookie) as ws:
            return await asyncio.wait_for(ws.recv(), 5)

    assert len(asyncio.run(first_frame(view))) > 16
    err = ws_refused(url, subprotocols=protocol, origin="http://evil.example", additional_headers=cookie)
    assert isinstance(err, websockets.exceptions.InvalidStatus) and err.response.status_code == 403, err
    err = ws_refused(f"ws://127.0.0.1:{rig.view_port}/api/replay", origin=view, additional_headers=cookie)
    assert isinstance(err, websockets.exceptions.InvalidStatus) and err.response.status_code == 403, err


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket process ``pid`` listens on (from /proc: its fds' inodes)."""
    inodes = socket_inodes(pid)
    out = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        with open(table) as f:
            for row in (line.split() for line in f.readlines()[1:]):
                if row[3] == "0A" and row[9] in inodes:  # LISTEN
                    addr, port = row[1].split(":")
                    if v6:
                        out.append(("::" if set(addr) == {"0"} else addr, int(port, 16)))
                    else:
                        out.append((socket.inet_ntoa(bytes.fromhex(addr)[::-1]), int(port, 16)))
    return out


def test_the_gcs_and_its_3d_view_listen_on_loopback_only(rig):
    listening = _listening(rig.proc.pid)
    zenoh_port = int(rig.zenoh.rsplit(":", 1)[1])
    others = [(a, p) for a, p in listening if p not in (rig.port, rig.view_port, zenoh_port)]
    print(f"gcs listens on {sorted(listening)} (http {rig.port}, 3D view {rig.view_port}, zenoh {zenoh_port}, viser "
          "the other)")
    assert all(addr == "127.0.0.1" for addr, _ in listening), listening
    assert {("127.0.0.1", rig.port), ("127.0.0.1", rig.view_port)} <= set(listening) and len(others) == 1, listening
    low, high = map(int, open("/proc/sys/net/ipv4/ip_local_port_range").read().split())
    assert low <= others[0][1] <= high  # an OS-chosen port (scene.py asks viser for port 0), not viser's 8080


# ---- 3. the Host allow-list ----------------------------------------------------------------------------------
def test_host_names_and_the_default_allow_list():
    assert host_name("LocalHost:8000") == "localhost" and host_name("127.0.0.1") == "127.0.0.1"
    assert host_name("[::1]:8000") == "[::1]" and host_name("[::1]") == "[::1]"
    assert host_name("") is None and host_name(":80") is None and host_name("x:y") is None
    assert host_name("[::1") is None and host_name("a.b:80:90") is None
    assert allowed_hosts("0.0.0.0") == {"127.0.0.1", "localhost", "[::1]"} == allowed_hosts("::")
    assert "192.168.1.5" in allowed_hosts("192.168.1.5") and "[fe80::1]" in allowed_hosts("fe80::1")
    got = allowed_hosts("127.0.0.1", ["http://Console.Example:9000", "http://[fe80::2]:8000"], ["gcs.lan"])
    assert {"console.example", "[fe80::2]", "gcs.lan"} <= got


def _raw(port: int, request: bytes) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(request)
        data = b""
        while chunk := s.recv(4096):
            data += chunk
            if b"\r\n\r\n" in data and len(data) > 400:
                break
    return data.decode("latin-1")


def test_requests_for_other_hosts_are_refused(rig):
    c = httpx.Client(base_url=rig.url, timeout=10)
    for host in ("evil.example", "evil.example:80", f"127.0.0.1.evil.example:{rig.port}", "localhost.", "0.0.0.0"):
        for path in ("/api/health", "/", "/docs", "/viser/", "/openapi.json"):
            r = c.get(path, headers={"Host": host})
            assert r.status_code == 421, (host, path, r.status_code)
            assert r.headers["content-type"].startswith("text/plain") and r.text.count("\n") == 1, r.text
            assert host.split(":")[0] in r.text and "--allowed-host" in r.text, r.text
    for host in (EXTRA_HOST, "GCS.Example:8000", "console.example:9000", f"localhost:{rig.port}",
                 f"[::1]:{rig.port}", "127.0.0.1"):
        assert c.get("/api/health", headers={"Host": host}).status_code == 200, host
    # HTTP/1.0 without a Host header: refused too.
    assert _raw(rig.port, b"GET /api/health HTTP/1.0\r\n\r\n").startswith("HTTP/1.1 421")
    # A WebSocket handshake naming another host: closed before it is accepted (403), token or not.
    key = "dGhlIHNhbXBsZSBub25jZQ=="
    for path in ("/api/replay", "/viser"):
        head = _raw(rig.port, (f"GET {path} HTTP/1.1\r\nHost: evil.example\r\nUpgrade: websocket\r\n"
                               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                               f"Sec-WebSocket-Protocol: xwing, xwing-token.{rig.viewer}\r\n\r\n").encode())
        assert head.startswith("HTTP/1.1 403"), head[:200]


def test_allowed_host_names_are_checked_at_start(tmp_path):
    run = subprocess.run([sys.executable, "-m", "xwing", "gcs", "--no-browser", "--home", str(tmp_path),
                          "--allowed-host", "evil.example:80"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "evil.example:80" in run.stderr and "not a host name" in run.stderr, run.stderr


# ---- 4. airframe names; 8. short 422 excerpts ------------------------------------------------------------------
def test_airframe_fields_take_registered_names_only(rig):
    c = rig.http(rig.operator)
    assert [a["name"] for a in c.get("/api/airframes").json()] == list(mission.AIRFRAMES)
    for bad in ("/etc/passwd", "../flight/airframes/quad", "flight/airframes/quad.toml", "quad.toml", "x" * 300,
                "nope", "", "quad\x00"):
        for path in ("/api/plan", "/api/vehicles/x1/trajectory", "/api/vehicles/x1/source"):
            body = {"airframe": bad} if path.endswith("source") else {"builtin": "hover", "airframe": bad}
            r = c.post(path, json=body)
            assert r.status_code == 422, (bad[:20], path, r.status_code, r.text[:200])
            assert r.json()["detail"]["code"] == "invalid"
            e = r.json()["detail"]["errors"][0]
            assert e["loc"] == ["body", "airframe"] and all(n in e["msg"] for n in mission.AIRFRAMES), e
            assert len(e["input"]) <= 200
    r = c.post("/api/plan", json={"builtin": "hover", "airframe": "quad"})
    assert r.status_code == 200 and r.json()["airframe"] == "quad"


def test_a_422_echoes_only_a_short_excerpt_of_the_input(rig):
    c = rig.http(rig.operator)
    mb = "x" * 1_000_000
    for body, loc in (({"builtin": mb}, ["body", "builtin"]), ({"text": mb, "format": "csv"}, ["body", "text"]),
                      ({"junk": mb}, ["body", "junk"]), ({"limits": {"v_max": [1.5] * 100_000}}, None)):
        t0 = time.perf_counter()
        r = c.post("/api/plan", json=body)
        dt = time.perf_counter() - t0
        assert r.status_code == 422 and len(r.content) < 3000, (loc, len(r.content))
        assert set(r.json()["detail"]) == {"code", "message", "errors"} and len(r.json()["detail"]["message"]) <= 2000
        for e in r.json()["detail"]["errors"]:
            assert set(e) <= {"loc", "msg", "type", "input", "ctx"} and {"loc", "msg", "type"} <= set(e), e
            assert len(json.dumps(e.get("input"))) <= 210, e
        if loc:
            assert r.json()["detail"]["errors"][0]["loc"] == loc
        print(f"422 for a {len(json.dumps(body)) / 1e6:.1f} MB body: {len(r.content)} bytes back in {dt * 1e3:.0f} ms")
    # A planning error that quotes the input (a waypoint's name of 1 MB) is cut too.
    r = c.post("/api/plan", json={"waypoints": {"name": mb, "waypoints": [{"position": [0, 0, 1]}] * 2}})
    assert r.status_code == 422 and len(r.json()["detail"]["message"]) <= 2000, len(r.content)


def test_the_422_handler_keeps_pydantics_list_and_drops_what_is_not_json():
    from fastapi.exceptions import RequestValidationError

    exc = RequestValidationError([
        {"loc": ("body", "x"), "msg": "bad", "type": "value_error", "input": "a" * 1000,
         "ctx": {"error": ValueError("boom")}},
        {"loc": ("query", "rate"), "msg": "finite", "type": "finite_number", "input": float("nan")},
        {"loc": ("body",), "msg": "short", "type": "t", "input": {"ok": 1}, "ctx": {"le": 5.0}},
    ])
    r = asyncio.run(validation_error(None, exc))
    body = json.loads(r.body)["detail"]
    assert body["code"] == "invalid" and body["message"] == "x: bad; query.rate: finite; body: short", body
    detail = body["errors"]
    assert r.status_code == 422 and [e["loc"] for e in detail] == [["body", "x"], ["query", "rate"], ["body"]]
    assert len(detail[0]["input"]) == 200 and detail[0]["input"].endswith("\u2026") and "ctx" not in detail[0]
    assert detail[1]["input"] == "nan" and detail[2] == {"loc": ["body"], "msg": "short", "type": "t",
                                                         "input": {"ok": 1}, "ctx": {"le": 5.0}}


# ---- 7. limits on planning ---------------------------------------------------------------------------------
def _waypoints(n: int) -> list[dict]:
    return [{"position": [float(i % 50), float(i // 50), 1.0 + 0.01 * (i % 7)]} for i in range(n)]


def test_body_size_limit(rig):
    anon, op = rig.http(), rig.http(rig.operator)
    big = b'{"text": "' + b"x" * (3 * 2**20) + b'", "format": "csv"}'
    t0 = time.perf_counter()
    r = op.post("/api/plan", content=big, headers={"Content-Type": "application/json"})
    dt = time.perf_counter() - t0
    assert r.status_code == 413 and str(BODY_MAX) in r.json()["detail"]["message"], r.text
    assert r.json()["detail"]["code"] == "too_large"
    print(f"3 MiB body refused (413) in {dt * 1e3:.0f} ms")

    def chunks():  # no Content-Length: the limit counts what arrives
        for _ in range(48):
            yield b"y" * 65536

    r = op.post("/api/plan", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "more than" in r.json()["detail"]["message"], r.text
    # The operator's trajectory upload has the larger limit (here it reaches the route: no such vehicle);
    # anyone else has the default one there too.
    five = b'{"trajectory": {"pad": "' + b"z" * (5 * 2**20) + b'"}}'
    assert op.post("/api/vehicles/x1/trajectory", content=five,
                   headers={"Content-Type": "application/json"}).status_code == 404
    assert anon.post("/api/vehicles/x1/trajectory", content=five,
                     headers={"Content-Type": "application/json"}).status_code == 413


def test_waypoint_count_limit(rig):
    c = rig.http(rig.operator)
    n = mission.MAX_WAYPOINTS
    csv = "x,y,z\n" + "".join(f"{i},0,1\n" for i in range(5000))
    yaml_flow = "waypoints:\n" + "".join(f"  - {{position: [{i}, 0, 1]}}\n" for i in range(2000))
    as_json = json.dumps({"waypoints": _waypoints(2000)})
    for body, what in (({"waypoints": {"waypoints": _waypoints(n + 1)}}, f"waypoints: {n + 1} waypoints"),
                       ({"text": csv, "format": "csv"}, "waypoint file: 5000 waypoints"),
                       ({"text": yaml_flow, "format": "yaml"}, "waypoint file: 2000 waypoints"),
                       ({"text": as_json, "format": "json"}, "waypoint file: 2000 waypoints")):
        t0 = time.perf_counter()
        r = c.post("/api/plan", json=body)
        dt = time.perf_counter() - t0
        assert r.status_code == 422 and r.json()["detail"]["message"].startswith(what), r.text[:300]
        assert f"at most {n}" in r.json()["detail"]["message"] and r.json()["detail"]["code"] == "invalid"
        print(f"{what}: refused in {dt * 1e3:.0f} ms")
        assert dt < 1.0
    r = c.post("/api/plan", json={"text": "x" * (mission.MAX_TEXT + 1), "format": "csv"})
    assert r.status_code == 422 and r.json()["detail"]["errors"][0]["loc"] == ["body", "text"]
    timed = [{**w, "time": 2.0 * i} for i, w in enumerate(_waypoints(n))]  # no time allocation: fast
    t0 = time.perf_counter()
    r = c.post("/api/plan", json={"waypoints": {"waypoints": timed}, "limits": {"duration_max": 3600}})
    print(f"{n} timed waypoints planned in {time.perf_counter() - t0:.2f} s")
    assert r.status_code == 200 and r.json()["segments"] == n - 1, r.text[:300]


@pytest.mark.parametrize("name, params", [
    ("circle", {}), ("circle", {"laps": 7.3, "ramp": 0.4}), ("figure8", {"laps": 3}), ("lemniscate", {}),
    ("racetrack", {}), ("racetrack", {"length": 40.0, "width": 6.0, "speed": 1.5, "laps": 1.0}),
    ("hover", {}), ("line", {}), ("cruise", {}),
])
def test_the_segment_estimate_matches_what_the_builtin_plans(name, params):
    estimate = mission.builtin_segments(name, params)
    planned = builtins.build(name, **params).position.segments
    assert estimate == planned or (estimate == 0 and planned <= 8), (estimate, planned)


def test_planning_budget_refuses_plans_that_would_take_too_long(rig):
    c = rig.http(rig.operator)
    for params, builtin in (({"laps": 200}, "figure8"), ({"laps": 1000, "radius": 0.2, "accel_g": 6}, "circle"),
                            ({"length": 1000, "width": 1000, "speed": 0.1, "laps": 1000}, "racetrack")):
        t0 = time.perf_counter()
        r = c.post("/api/plan", json={"builtin": builtin, "params": params})
        dt = time.perf_counter() - t0
        m = r.json()["detail"]["message"]
        assert r.status_code == 422 and f"budget is {mission.PLAN_SEGMENTS_MAX}" in m, r.text
        print(f"{builtin} {params}: refused in {dt * 1e3:.0f} ms: {r.json()['detail']['message']}")
        assert dt < 1.0



def test_a_plan_past_the_time_budget_is_stopped_and_refused(tmp_path):
    """What no estimate sees: 1000 untimed waypoints zigzagging (the time allocation runs all its 200
    iterations: 3-10 s here) against a gcs with a 0.5 s budget: stopped there, refused, and the next plan gets
    a fresh planner."""
    budget = 0.5
    rig = GcsRig(tmp_path / "home", vehicles=0, command="gcs", extra=["--plan-budget", str(budget)])
    try:
        c = rig.http(rig.operator)
        assert c.post("/api/plan", json={"builtin": "hover"}, timeout=60).status_code == 200  # workers ready
        t0 = time.perf_counter()
        r = c.post("/api/plan", json={"waypoints": {"waypoints": _waypoints(1000)}, "limits": {"duration_max": 3600}})
        dt = time.perf_counter() - t0
        print(f"1000 zigzag waypoints with a {budget} s budget: {r.status_code} after {dt:.2f} s: {r.text[:120]}")
        assert r.status_code == 422 and f"budget of {budget:g} s" in r.json()["detail"]["message"], r.text[:300]
        assert r.json()["detail"]["code"] == "over_budget"
        assert budget <= dt < budget + 1.0
        assert c.post("/api/plan", json={"builtin": "hover"}, timeout=60).status_code == 200  # a new worker
    finally:
        rig.close()


def test_token_bucket():
    b = TokenBucket(rate=5.0, burst=5.0, max_keys=3)
    assert [b.take("a", 0.0) for _ in range(5)] == [0.0] * 5
    assert b.take("a", 0.0) == pytest.approx(0.2)
    assert b.take("a", 0.19) > 0.0 and b.take("a", 0.4) == 0.0
    assert b.take("b", 0.4) == 0.0  # each client its own bucket
    for k in "cdefg":
        b.take(k, 0.5)
    assert len(b._buckets) == 3  # a flood of addresses never grows it
    with pytest.raises(ValueError, match="rate"):
        TokenBucket(rate=0.0, burst=5.0)


def test_anonymous_planning_is_rate_limited(rig):
    anon, viewer, op = rig.http(), rig.http(rig.viewer), rig.http(rig.operator)
    refill()
    bad = {"no-such-field": 1}  # refused by validation at once: the requests come faster than 5 per second
    codes = [anon.post("/api/plan", json=bad).status_code for _ in range(5)]
    assert codes == [422] * 5
    r = anon.post("/api/plan", json=bad)
    assert r.status_code == 429 and r.headers["retry-after"] == "1", r.text
    assert "5 requests per second" in r.json()["detail"]["message"] and r.json()["detail"]["code"] == "rate_limited"
    assert viewer.post("/api/plan", json=bad).status_code == 429  # a viewer is not exempt
    assert all(op.post("/api/plan", json=bad).status_code == 422 for _ in range(20))
    refill()
    assert anon.post("/api/plan", json=bad).status_code == 422
    # One plan at a time without the operator token: a second one while it runs is refused; the operator's not.
    refill()
    # 3900 segments: 0.5 s on a fast machine (60 laps took 0.27 s there and finished before the second
    # request), about 2 s on a slow one, well within the 10 s budget.
    heavy = {"builtin": "figure8", "params": {"laps": 120}}
    first: list = []
    worker = threading.Thread(target=lambda: first.append(rig.http().post("/api/plan", json=heavy)))
    worker.start()
    for _ in range(3):  # while the first plan runs (the bucket has tokens for these three)
        time.sleep(0.1)
        r = anon.post("/api/plan", json={"builtin": "hover"})
        if r.status_code == 429 or not worker.is_alive():
            break
    assert r.status_code == 429 and "one plan at a time" in r.json()["detail"]["message"], r.text
    assert r.json()["detail"]["code"] == "rate_limited"
    assert r.headers["retry-after"] == "1"
    assert op.post("/api/plan", json={"builtin": "hover"}).status_code == 200
    worker.join()
    assert first[0].status_code == 200, first[0].text[:200]


LOAD = r"""
import json, sys, threading, time
import httpx
url, rounds, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
wps = [{"position": [float(i % 50), float(i // 50), 1.0]} for i in range(100_000)]
bodies = [json.dumps({"waypoints": {"waypoints": wps}}).encode(),
          json.dumps({"text": "x,y,z\n" + "".join(f"{i % 50},{i // 50},1\n" for i in range(100_000)),
                      "format": "csv"}).encode()]
out, lock, start = [], threading.Lock(), threading.Barrier(n)
def client(k):
    body = bodies[k % 2]
    with httpx.Client(timeout=30) as c:
        start.wait()
        for _ in range(rounds):
            t0 = time.perf_counter()
            try:
                code = c.post(url + "/api/plan", content=body, headers={"Content-Type": "application/json"}).status_code
            except httpx.TransportError as err:
                code = type(err).__name__
            with lock:
                out.append((k % 2, code, time.perf_counter() - t0))
threads = [threading.Thread(target=client, args=(k,)) for k in range(n)]
print("ready", flush=True)
sys.stdin.readline()
for t in threads: t.start()
for t in threads: t.join()
print(json.dumps(out))
"""


def _flood(rig: GcsRig, clients: int, rounds: int, nice: int = 10) -> tuple[list, list[float]]:
    """``clients`` concurrent anonymous clients (another process), each posting a 100 000-waypoint plan
    ``rounds`` times in a row, while this process probes /api/health every 5 ms: (their results, the
    health latencies [s]). The clients' process runs ``nice``: on this one 2-core machine it stands in for
    clients on other machines (building and sending 20 x 3.5 MB bodies takes more CPU than refusing them)."""
    load = subprocess.Popen([sys.executable, "-c", LOAD, rig.url, str(rounds), str(clients)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(nice))
    assert load.stdout.readline().strip() == "ready"
    probes: list[tuple[float, float]] = []  # (start, latency) [s]
    stop = threading.Event()

    def probe():
        with httpx.Client(base_url=rig.url, timeout=10) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                assert c.get("/api/health").status_code == 200
                probes.append((t0, time.perf_counter() - t0))
                time.sleep(0.005)

    prober = threading.Thread(target=probe)
    prober.start()
    time.sleep(0.2)
    go = time.perf_counter()
    load.stdin.write("go\n")
    load.stdin.flush()
    out, _ = load.communicate(timeout=120)
    end = time.perf_counter()
    stop.set()
    prober.join()
    return json.loads(out.strip().splitlines()[-1]), [dt for t0, dt in probes if go <= t0 <= end]


def test_100k_waypoint_plans_are_refused_fast_and_health_stays_responsive(rig, record_property):
    wps = _waypoints(100_000)
    as_json = json.dumps({"waypoints": {"waypoints": wps}}).encode()
    as_csv = json.dumps({"text": "x,y,z\n" + "".join(f"{i % 50},{i // 50},1\n" for i in range(100_000)),
                         "format": "csv"}).encode()
    refill()
    anon = rig.http()
    times = {}
    for name, body in (("json", as_json), ("csv", as_csv)):
        t0 = time.perf_counter()
        r = anon.post("/api/plan", content=body, headers={"Content-Type": "application/json"})
        times[name] = time.perf_counter() - t0
        print(f"anonymous 100 000 waypoints ({name}, {len(body) / 1e6:.1f} MB): {r.status_code} in "
              f"{times[name] * 1e3:.0f} ms: {r.text[:160]}")
        assert r.status_code in (413, 422), r.text[:300]
        record_property(f"refused_100k_{name}_ms", round(times[name] * 1e3, 1))
    assert times["json"] < 0.1 and times["csv"] < 0.1, times

    # That and 20 concurrent such plans (json and csv, each client 5 in a row) while /api/health is probed.
    refill()
    results, health = _flood(rig, clients=20, rounds=5)
    by_code: dict = {}
    for _, code, _ in results:
        by_code[code] = by_code.get(code, 0) + 1
    answered = [dt for _, code, dt in results if code in (413, 422, 429)]
    p50, p99 = pct(health, 0.5) * 1e3, pct(health, 0.99) * 1e3
    print(f"20 clients x 5: {len(results)} plans of 100 000 waypoints, by status {by_code}; answered in p50 "
          f"{pct(answered, 0.5) * 1e3:.0f} ms, p99 {pct(answered, 0.99) * 1e3:.0f} ms")
    print(f"GET /api/health meanwhile: {len(health)} probes, p50 {p50:.1f} ms, p99 {p99:.1f} ms, "
          f"max {max(health) * 1e3:.1f} ms")
    record_property("health_p99_ms_with_20_concurrent", round(p99, 1))
    assert len(answered) == len(results) == 100 and 200 not in by_code, by_code
    assert p99 < 50.0, (p50, p99)


def test_plans_run_in_worker_processes_and_the_loop_stays_responsive(rig):
    import inspect

    build_app(Gcs(fleet=None, tokens=Tokens("o" * 16, "v" * 16)))  # builds
    endpoints = {r.path: r.endpoint for router in ROUTERS for r in router.routes if hasattr(r, "methods")}
    for path in ("/api/plan", "/api/vehicles/{vid}/trajectory", "/api/vehicles/{vid}/source", "/api/airframes"):
        assert not inspect.iscoroutinefunction(endpoints[path]), path  # a def route: it waits in the thread pool
    asyncs = sorted(p for p, e in endpoints.items() if inspect.iscoroutinefunction(e) and p.startswith("/api/"))
    assert asyncs == ["/api/health", "/api/replay", "/api/viser/session"], asyncs  # each a few dict reads
    children = subprocess.run(["ps", "-o", "args=", "--ppid", str(rig.proc.pid)], capture_output=True,
                              text=True).stdout
    assert children.count("multiprocessing") >= 2, children  # the planning workers (spawned interpreters)
    # Two heavy plans at once (within the budget) while /api/health is probed.
    health, done = [], []

    def heavy():
        t0 = time.perf_counter()
        # 3900 segments: 0.5 s a plan on a fast machine, 2 s on a slow one (60 laps took 0.27 s on the fast one)
        r = rig.http(rig.operator).post("/api/plan", json={"builtin": "figure8", "params": {"laps": 120}})
        done.append((r.status_code, time.perf_counter() - t0))

    workers = [threading.Thread(target=heavy) for _ in range(2)]
    for w in workers:
        w.start()
    with httpx.Client(base_url=rig.url, timeout=10) as c:
        while len(done) < 2:
            s = time.perf_counter()
            c.get("/api/health")
            health.append(time.perf_counter() - s)
            time.sleep(0.01)
    for w in workers:
        w.join()
    print(f"two plans at once {done}: /api/health meanwhile {len(health)} probes, p50 "
          f"{pct(health, 0.5) * 1e3:.1f} ms, p99 {pct(health, 0.99) * 1e3:.1f} ms, max {max(health) * 1e3:.1f} ms")
    assert all(code == 200 for code, _ in done) and min(dt for _, dt in done) > 0.1 and len(health) >= 20
    # A plan run on the event loop would hold every probe for its whole length (> 0.1 s, asserted above); in
    # the workers no probe waits a quarter of the shorter plan. Relative, not absolute: on CI's slow machine the
    # p99 was 72 ms against 975 ms plans (2026-12-17).
    plan_dt = min(dt for _, dt in done)
    assert max(health) < 0.25 * plan_dt, (max(health), plan_dt)
