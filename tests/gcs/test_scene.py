"""The 3D scene and its proxy, with real parts only: a viser server, a uvicorn gcs on loopback, a
WebSocket client, and headless Chromium rendering the page through the proxy.

Screenshots land in tests/artifacts/ (scene.png through the proxy, empty.png of a blank page).
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import http.client
import math
import os
import re
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import fastapi
import msgspec
import numpy as np
import pytest
import uvicorn
import viser
import websockets
import zstandard
from PIL import Image

from flight.rotation import quat_from_euler, quat_multiply, rotate
from gcs.scene import (
    FOLLOW_INTERVAL,
    PROP_MAX_STEP,
    THRUST_SCALE,
    TRAIL_SECONDS,
    TRAIL_SETTLE_INTERVAL,
    Scene,
    wing_mesh,
)
from gcs.viser_proxy import COOKIE, NO_SESSION_TEXT, ViserSessions, mount_viser

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CHROMIUM = "/usr/bin/chromium"
# --disable-gpu alone still renders (Chromium falls back to SwiftShader WebGL by itself), but it logs that the
# automatic fallback is deprecated; --enable-unsafe-swiftshader asks for it explicitly so it keeps working.
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-background-networking",
    "--disable-component-update", "--no-first-run", "--virtual-time-budget=15000", "--window-size=1024,768",
]
VIEWER_PROTOCOL = f"viser-v{viser.__version__}"
POSE = quat_from_euler(0.15, -0.35, 0.6)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def node(scene: Scene, name: str):
    return scene.server.scene.get_handle_by_name(name)


def same_rotation(a, b, tol=1e-6) -> bool:
    return abs(abs(sum(x * y for x, y in zip(a, b, strict=True))) - 1.0) < tol


# -- the model ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,thickness", [("naca", 0.15), ("ag25", 0.08), ("quad", 1.0)])
def test_wing_mesh_spans_the_arm_with_the_chord_along_the_thrust_axis(request, name, thickness):
    af = request.getfixturevalue(name)
    g = af.params.geometry
    for m in af.motors:
        verts, faces = wing_mesh(af, m.index)
        v = verts.astype(float)
        span = v @ np.array(m.arm)
        across = v @ np.array(m.normal)
        assert span.min() == pytest.approx(g.hub_radius, abs=1e-6)
        assert span.max() == pytest.approx(g.hub_radius + g.wing_length, abs=1e-6)
        # Leading edge c/4 above the quarter-chord line, trailing edge 3c/4 below it.
        assert v[:, 2].max() == pytest.approx(af.quarter_chord_z + 0.25 * g.chord, abs=1e-6)
        assert v[:, 2].min() == pytest.approx(af.quarter_chord_z - 0.75 * g.chord, abs=1e-6)
        # Section depth over chord: the thickness for the symmetric NACA 0015 and for the quad's round arm
        # (as thick as its "chord", the diameter); thickness plus up to twice the camber for the AG25.
        depth = (across.max() - across.min()) / g.chord
        if name == "ag25":
            assert thickness < depth < thickness + 2 * 0.025
            # The camber bulges towards the upper (suction) side, body -x, as sim/aero.py has it.
            assert across.mean() * m.normal[0] < 0.0
        else:
            assert depth == pytest.approx(thickness, rel=0.03)
        assert faces.max() == len(verts) - 1 and faces.min() == 0


def test_x_seen_along_the_thrust_axis(naca):
    # Arms dihedral_deg from body y, one wing per quadrant: the X of DESIGN section 5.
    quadrants = set()
    for m in naca.motors:
        v = wing_mesh(naca, m.index)[0].astype(float)
        tip = v[np.argmax(v @ np.array(m.arm))]
        assert math.degrees(math.atan2(abs(tip[0]), abs(tip[1]))) == pytest.approx(45.0, abs=2.0)
        quadrants.add((tip[0] > 0, tip[1] > 0))
    assert len(quadrants) == 4


# -- scene behaviour ---------------------------------------------------------------------------------------


@pytest.fixture
def local_scene():
    clock = FakeClock()
    scene = Scene(clock=clock)
    yield scene, clock
    scene.close()


def test_update_state_moves_the_vehicle_and_draws_forces(local_scene, naca):
    scene, clock = local_scene
    scene.add_vehicle("x1", naca)
    thrusts = [6.0, 7.0, 8.0, -1.0]
    aero = (-4.0, 2.0, 1.0)
    scene.update_state("x1", (1.0, 2.0, 3.0), tuple(2.0 * q for q in POSE), motor_thrust=thrusts, aero_accel=aero)
    frame = node(scene, "/vehicles/x1")
    assert np.allclose(frame.position, (1.0, 2.0, 3.0), atol=1e-9)
    assert same_rotation(frame.wxyz, POSE)  # normalised on the way in
    segs = np.asarray(node(scene, "/vehicles/x1/thrust").points, dtype=float)
    for m, t, (start, end) in zip(naca.motors, thrusts, segs, strict=True):
        assert np.allclose(start, m.position, atol=1e-6)
        assert np.allclose(end - start, np.array(m.thrust_axis) * max(t, 0.0) * THRUST_SCALE, atol=1e-6)
    arrow = node(scene, "/aero/x1")
    start, end = np.asarray(arrow.points, dtype=float)[0]
    assert np.allclose(start, (1.0, 2.0, 3.0), atol=1e-6)
    assert np.allclose(end - start, naca.mass * np.array(aero) * THRUST_SCALE, atol=1e-6)
    assert arrow.visible

    # Within the detail interval the pose moves but the vectors are not redrawn; after it, both are.
    clock.t += 0.02
    scene.update_state("x1", (1.5, 2.0, 3.0), POSE, motor_thrust=[9.0] * 4, aero_accel=(0.0, 0.0, 0.1))
    assert np.allclose(node(scene, "/vehicles/x1").position, (1.5, 2.0, 3.0), atol=1e-9)
    assert np.allclose(node(scene, "/vehicles/x1/thrust").points, segs, atol=1e-9)
    clock.t += 0.05
    scene.update_state("x1", (1.5, 2.0, 3.0), POSE, motor_thrust=[9.0] * 4, aero_accel=(0.0, 0.0, 0.1))
    segs = np.asarray(node(scene, "/vehicles/x1/thrust").points, dtype=float)
    lengths = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    assert np.allclose(lengths, 9.0 * THRUST_SCALE, atol=1e-6)
    assert not node(scene, "/aero/x1").visible  # 0.005 m: shorter than the arrow head


def test_props_turn_with_their_spin_and_never_more_than_the_step_limit(local_scene, naca):
    scene, clock = local_scene
    scene.add_vehicle("x1", naca)
    tilt = [node(scene, f"/vehicles/x1/prop{m.index}").wxyz.copy() for m in naca.motors]
    scene.update_state("x1", (0, 0, 1), POSE, motor_krpm=[15.0] * 4)  # first call: no elapsed time
    for dt, krpm, expected in ((1.0 / 15.0, 15.0, 2 * math.pi * 0.1 * 15.0 / 15.0), (0.5, 30.0, PROP_MAX_STEP)):
        before = [node(scene, f"/vehicles/x1/prop{m.index}").wxyz.copy() for m in naca.motors]
        clock.t += dt
        scene.update_state("x1", (0, 0, 1), POSE, motor_krpm=[krpm] * 4)
        for m, t0, b in zip(naca.motors, tilt, before, strict=True):
            after = node(scene, f"/vehicles/x1/prop{m.index}").wxyz
            # Relative turn about the prop's own z (the thrust axis), signed: clockwise (spin +1) is negative.
            rel = quat_multiply((b[0], -b[1], -b[2], -b[3]), tuple(after))
            axis_world = rotate(tuple(t0), (0.0, 0.0, 1.0))
            assert np.allclose(rotate(tuple(after), (0, 0, 1)), axis_world, atol=1e-9)
            turn = 2.0 * math.atan2(rel[3], rel[0])
            turn = (turn + math.pi) % (2 * math.pi) - math.pi
            assert turn == pytest.approx(-m.spin * expected, abs=1e-6)


def test_an_idle_scene_draws_nothing_until_a_viewer_connects_then_the_newest_pose_and_the_whole_trail(naca):
    """``idle_without_viewers`` (the gcs's scene): with no browser connected, 10 s of poses move nothing in viser
    (no update is encoded for nobody) but the scene knows the newest pose; a real viewer's WebSocket connecting
    gets the vehicle at that pose (1e-9) and the trail of all 10 s (a point each 0.1 s, to 1e-6 m); after it
    leaves, the scene is idle again."""
    clock = FakeClock()
    scene = Scene(clock=clock, idle_without_viewers=True)
    try:
        scene.add_vehicle("x1", naca)
        frame = node(scene, "/vehicles/x1")
        for i in range(300):  # 10 s at 30 Hz
            clock.t += 1.0 / 30.0
            scene.update_state("x1", (0.01 * i, 0.5, 1.0), POSE, motor_thrust=(5.0, 5.0, 5.0, 5.0))
        assert np.allclose(frame.position, (0.0, 0.0, 0.0))  # not drawn
        assert scene.trail_segments("x1") is None
        assert scene.pose("x1")[0] == pytest.approx((2.99, 0.5, 1.0), abs=1e-9)

        async def visit(seconds: float):
            async with websockets.connect(f"ws://127.0.0.1:{scene.port}", subprotocols=[VIEWER_PROTOCOL],
                                          proxy=None) as ws:
                # viser counts a client connected at its first camera report, as a browser sends it.
                await ws.send(msgspec.msgpack.encode({
                    "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (3.0, -3.0, 2.0),
                    "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
                    "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)}))
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(ws.recv(), 0.2)
                    if np.allclose(frame.position, (2.99, 0.5, 1.0), atol=1e-9):
                        return True
                return False

        assert asyncio.run(visit(10.0)), frame.position
        segs = scene.trail_segments("x1")
        assert segs is not None and 98 <= len(segs) <= 101, None if segs is None else len(segs)
        assert segs[0, 0, 0] == pytest.approx(0.0, abs=0.011) and segs[-1, 1, 0] == pytest.approx(2.99, abs=1e-6)
        assert np.allclose(segs[1:, 0], segs[:-1, 1])  # one connected polyline
        end = time.monotonic() + 5.0
        while scene._viewers and time.monotonic() < end:  # the viewer's leaving reaches viser's thread
            time.sleep(0.05)
        assert not scene._viewers
        clock.t += 1.0
        scene.update_state("x1", (5.0, 0.5, 1.0), POSE)
        assert np.allclose(frame.position, (2.99, 0.5, 1.0), atol=1e-9)  # idle again: not drawn
        assert scene.pose("x1")[0] == pytest.approx((5.0, 0.5, 1.0))
    finally:
        scene.close()


def test_trail_is_decimated_and_bounded_to_the_last_minute(local_scene, naca):
    scene, clock = local_scene
    scene.add_vehicle("x1", naca)
    for i in range(30 * 90):  # 90 s at 30 Hz
        clock.t += 1.0 / 30.0
        scene.update_state("x1", (0.01 * i, 0.0, 1.0), POSE)
    segs = scene.trail_segments("x1")
    assert 590 <= len(segs) <= 620  # one point each 0.1 s over 60 s (and up to 2 s before the next settling)
    # The settled part is re-sent every 2 s; the newest points go as a short line of their own.
    assert len(node(scene, "/trails-recent/x1").points) <= 20
    assert np.allclose(segs[1:, 0], segs[:-1, 1])  # one connected polyline
    newest, oldest = segs[-1, 1, 0], segs[0, 0, 0]
    assert newest == pytest.approx(0.01 * (30 * 90 - 1), abs=1e-4)
    # Seconds of history: a minute, and up to one settling interval more (the settled part ages between re-sends).
    assert TRAIL_SECONDS - 0.2 <= (newest - oldest) / 0.01 / 30.0 <= TRAIL_SECONDS + TRAIL_SETTLE_INTERVAL + 0.2


def test_path_geofence_and_removal(local_scene, naca, quad):
    scene, _ = local_scene
    scene.add_vehicle("x1", naca)
    scene.add_vehicle("q1", quad)
    pts = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 2], [0, 1, 1.5]], dtype=float)
    scene.set_path("x1", pts)
    segs = np.asarray(node(scene, "/paths/x1").points, dtype=float)
    assert segs.shape == (3, 2, 3) and np.allclose(segs[:, 0], pts[:-1]) and np.allclose(segs[:, 1], pts[1:])
    scene.set_path("x1", None)
    assert node(scene, "/paths/x1") is None

    scene.set_geofence((-2.0, -3.0, 0.0, 2.0, 3.0, 2.5))
    edges = np.asarray(node(scene, "/geofence").points, dtype=float)
    d = np.abs(edges[:, 1] - edges[:, 0])
    assert len(edges) == 12 and np.all((d > 0).sum(axis=1) == 1)  # twelve axis-aligned edges
    assert d.sum() == pytest.approx(4 * (4.0 + 6.0 + 2.5), abs=1e-5)
    scene.set_geofence(None)
    assert node(scene, "/geofence") is None

    scene.update_state("x1", (0, 0, 1), POSE, aero_accel=(5.0, 0.0, 0.0))
    scene.update_state("x1", (0, 0, 1), POSE)
    scene.remove_vehicle("x1")
    for name in ("/vehicles/x1", "/aero/x1"):
        assert node(scene, name) is None
    assert node(scene, "/vehicles/q1/wing1") is not None  # the other vehicle stays


def test_bad_input_is_refused(local_scene, naca):
    scene, _ = local_scene
    scene.add_vehicle("x1", naca)
    with pytest.raises(ValueError, match="position"):
        scene.update_state("x1", (0.0, float("nan"), 1.0), POSE)
    with pytest.raises(ValueError, match="motor_thrust"):
        scene.update_state("x1", (0, 0, 1), POSE, motor_thrust=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="q_wxyz"):
        scene.update_state("x1", (0, 0, 1), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(KeyError):
        scene.update_state("nobody", (0, 0, 1), POSE)
    with pytest.raises(ValueError, match="vehicle_id"):
        scene.add_vehicle("../x", naca)
    with pytest.raises(ValueError, match="points"):
        scene.set_path("x1", np.zeros((5, 2)))
    with pytest.raises(ValueError, match="box"):
        scene.set_geofence((1, 0, 0, 0, 1, 1))


def test_calls_from_many_threads(local_scene, naca):
    scene, clock = local_scene
    scene.add_vehicle("x1", naca)
    errors = []

    def worker(k):
        try:
            for i in range(200):
                scene.update_state("x1", (0.001 * i, k, 1.0), POSE, motor_krpm=[15] * 4, motor_thrust=[6] * 4)
                if i % 50 == 0:
                    scene.set_path("x1", np.array([[0, 0, 0], [k, i, 1.0]]))
        except Exception as err:  # collected: an exception in a thread would not fail the test
            errors.append(err)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


# -- through the proxy -------------------------------------------------------------------------------------


class Stack:
    """The proxy test's pieces: the scene, the gcs's port and origin, and a live session cookie header."""

    def __init__(self, scene: Scene, port: int, origin: str, sessions: ViserSessions):
        self.scene, self.port, self.origin, self.sessions = scene, port, origin, sessions
        self.cookie = {"Cookie": f"{COOKIE}={sessions.issue(time.monotonic())}"}

    def __iter__(self):  # scene, port, origin = stack
        return iter((self.scene, self.port, self.origin))


@pytest.fixture(scope="module")
def stack():
    """A scene with one X-wing flying a circle, served by a real uvicorn gcs on a free loopback port; the
    proxy wants a session cookie (``stack.cookie``; ``GET /session`` sets one in a browser and goes to the view,
    as the console's POST /api/viser/session does before it loads the frame)."""
    from flight.airframe import get_airframe

    scene = Scene()
    scene.add_vehicle("x1", get_airframe("xwing-naca0015"))
    t = np.linspace(0.0, 2.0 * np.pi, 120)
    scene.set_path("x1", np.c_[1.5 * np.cos(t), 1.5 * np.sin(t), 0.8 + 0.3 * np.sin(2 * t)])
    scene.set_geofence((-2.5, -2.5, 0.0, 2.5, 2.5, 2.5))
    for i in range(20):
        scene.update_state("x1", (-0.8 + 0.04 * i, 0.0, 0.8), POSE, motor_krpm=[15.0] * 4,
                           motor_thrust=[6.0, 7.0, 8.0, 9.0], aero_accel=(-6.0, 3.0, 2.0))
        time.sleep(0.02)

    app = fastapi.FastAPI()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    origin = f"http://127.0.0.1:{port}"
    sessions = ViserSessions()
    # Routes may be added after start-up: the router is read per request.
    mount_viser(app, scene.port, allowed_origins={origin}, sessions=sessions)

    @app.get("/session")
    def session():
        out = fastapi.responses.RedirectResponse("/viser/?darkMode", status_code=307)
        out.set_cookie(COOKIE, sessions.issue(time.monotonic()), path="/viser", httponly=True, samesite="strict")
        return out

    # A second mount whose viser is not running, for the failure path.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead_port = s.getsockname()[1]
    mount_viser(app, dead_port, prefix="/dead", sessions=sessions)
    yield Stack(scene, port, origin, sessions)
    server.should_exit = True
    thread.join(10.0)
    scene.close()
    assert not thread.is_alive()


def get(port, path, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers=headers or {})
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        conn.close()


def test_http_through_the_proxy(stack):
    port, cookie = stack.port, stack.cookie
    page = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()
    status, headers, _ = get(port, "/viser?x=1", cookie)
    assert status == 307 and headers["location"] == "/viser/?x=1"
    status, headers, body = get(port, "/viser/", cookie)
    assert status == 200 and headers["content-type"].startswith("text/html") and body == page
    assert b"<title>Viser</title>" in body
    status, headers, body = get(port, "/viser/", {"Accept-Encoding": "gzip", **cookie})
    assert status == 200 and headers["content-encoding"] == "gzip" and gzip.decompress(body) == page
    # The build is one file: every src/href in the page is inline (data:), and the file itself is an asset
    # the proxy serves by name.
    refs = re.findall(rb"""(?:src|href)\s*=\s*["']([^"']*)""", page)
    assert refs and all(r.startswith(b"data:") for r in refs)
    status, headers, body = get(port, "/viser/index.html", cookie)
    assert status == 200 and headers["content-type"] == "text/html; charset=utf-8" and body == page
    assert get(port, "/viser/no-such-file.js", cookie)[0] == 404
    assert get(port, "/viser/../../../etc/passwd", cookie)[0] == 404
    assert get(port, "/dead/", cookie)[0] == 502


def test_http_without_a_session_cookie_is_refused(stack):
    port = stack.port
    for path in ("/viser/", "/viser", "/viser/index.html", "/dead/"):
        for headers in ({}, {"Cookie": f"{COOKIE}=forged-value"}, {"Cookie": f"other={COOKIE}"}):
            status, h, body = get(port, path, headers)
            assert status == 401 and body.decode() == NO_SESSION_TEXT, (path, headers, status, body[:80])
            assert h["content-type"].startswith("text/plain")
    assert "POST /api/viser/session" in NO_SESSION_TEXT


def test_session_cookies_expire_and_the_oldest_is_forgotten():
    sessions = ViserSessions(lifetime=100.0, max_sessions=3)
    a = sessions.issue(0.0)
    assert sessions.valid(a, 99.9) and not sessions.valid(a, 100.0)
    assert not sessions.valid(a, 50.0)  # an expired value is forgotten, not revived
    values = [sessions.issue(10.0 + i) for i in range(4)]
    assert len(sessions) == 3 and not sessions.valid(values[0], 20.0)
    assert all(sessions.valid(v, 20.0) for v in values[1:])
    assert len(set(values)) == 4 and all(len(v) >= 40 for v in values)  # 32 random bytes, URL-safe
    assert not sessions.valid(None, 0.0) and not sessions.valid("", 0.0)


def established(port: int) -> int:
    """Open TCP connections accepted on 127.0.0.1:``port`` (server side), from /proc/net/tcp."""
    local = f"0100007F:{port:04X}"
    with open("/proc/net/tcp") as f:
        rows = [line.split() for line in f.readlines()[1:]]
    return sum(1 for r in rows if r[1] == local and r[3] == "01")


def decode_viser_frame(data: bytes) -> list[dict]:
    """Messages in one viser WebSocket frame: 16-byte sizes, zstd msgpack, raw buffers (viser's infra)."""
    raw_len = int.from_bytes(data[0:8], "little")
    packed_len = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16:16 + packed_len], max_output_size=raw_len)
    return msgspec.msgpack.decode(inner)["messages"]


def test_websocket_through_the_proxy(stack):
    scene, port, origin = stack
    url = f"ws://127.0.0.1:{port}/viser"

    async def session():
        names: set[str] = set()
        t0 = time.monotonic()
        async with websockets.connect(url, subprotocols=[VIEWER_PROTOCOL], origin=origin, proxy=None,
                                      additional_headers=stack.cookie) as ws:
            assert ws.subprotocol == VIEWER_PROTOCOL
            first = await asyncio.wait_for(ws.recv(), 5.0)
            latency = time.monotonic() - t0
            assert isinstance(first, bytes) and len(first) > 16
            frames = [first]
            while {"/vehicles/x1", "/paths/x1", "/geofence"} - names and time.monotonic() - t0 < 5.0:
                names |= {m.get("name") for f in frames for m in decode_viser_frame(f) if isinstance(m, dict)}
                frames = [await asyncio.wait_for(ws.recv(), 5.0)]
            upstream_during = established(scene.port)
        return names, latency, upstream_during

    names, latency, upstream_during = asyncio.run(session())
    assert {"/vehicles/x1", "/vehicles/x1/wing1", "/paths/x1", "/geofence", "/ground"} <= names
    assert latency < 3.0
    assert upstream_during == 1
    # Closing the browser side closes the proxy's upstream connection too: nothing left open to viser.
    deadline = time.monotonic() + 3.0
    while established(scene.port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert established(scene.port) == 0


def test_websocket_refuses_foreign_origins_and_passes_close_codes(stack):
    _, port, origin = stack
    url = f"ws://127.0.0.1:{port}/viser"

    async def refused(target=url, cookie=True, **kw):
        headers = kw.pop("additional_headers", stack.cookie if cookie else None)
        with pytest.raises(websockets.exceptions.InvalidStatus) as err:
            async with websockets.connect(target, subprotocols=[VIEWER_PROTOCOL], proxy=None,
                                          additional_headers=headers, **kw):
                pass
        return err.value.response.status_code

    async def version_mismatch():
        async with websockets.connect(url, subprotocols=["viser-v0.0.0"], origin=origin, proxy=None,
                                      additional_headers=stack.cookie) as ws:
            with pytest.raises(websockets.exceptions.ConnectionClosedError):
                await asyncio.wait_for(ws.recv(), 5.0)
            return ws.close_code

    assert asyncio.run(refused(origin="http://evil.example")) == 403
    assert asyncio.run(refused(origin=None)) == 403
    # No session cookie, or one the gcs never issued: closed with 1008 before accept (the upgrade gets 403),
    # and nothing reaches viser.
    before = established(stack.scene.port)
    assert asyncio.run(refused(origin=origin, cookie=False)) == 403
    assert asyncio.run(refused(origin=origin, cookie=False,
                               additional_headers={"Cookie": f"{COOKIE}=forged-value"})) == 403
    assert established(stack.scene.port) == before
    assert asyncio.run(version_mismatch()) == 1002  # viser's own refusal, through the proxy
    # No viser behind the mount: the upgrade is refused rather than accepted and dropped.
    assert asyncio.run(refused(f"ws://127.0.0.1:{port}/dead", origin=None)) == 403


# -- a real browser ----------------------------------------------------------------------------------------


def screenshot(url: str, out: Path, profile: Path) -> None:
    """Headless Chromium screenshot of ``url`` (Chromium ends after --virtual-time-budget; 150 s at most: a cold
    start on a loaded 2-core machine has taken more than 60)."""
    out.unlink(missing_ok=True)
    # A second, fresh start when the first hangs: a CI run saw one headless Chromium never end (its virtual
    # time never ran out) while the next started normally. The page and every threshold stay the same.
    for attempt in range(2):
        proc = subprocess.Popen(
            [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}-{attempt}", f"--screenshot={out}", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )
        try:
            proc.wait(timeout=150)
        except subprocess.TimeoutExpired:
            pass
        finally:
            # Chromium leaves GPU and renderer children behind if the parent dies: end its whole session.
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if out.exists():
            break
    assert out.exists(), f"chromium wrote no screenshot in two starts (exit {proc.returncode})"


def pixels(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 25) -> int:
    return int((np.abs(img - np.array(rgb)).max(axis=2) <= tol).sum())


@pytest.mark.browser
def test_chromium_renders_the_scene_through_the_proxy(stack, tmp_path):
    _, port, _ = stack
    ARTIFACTS.mkdir(exist_ok=True)
    scene_png, empty_png = ARTIFACTS / "scene.png", ARTIFACTS / "empty.png"
    screenshot("data:text/html,<html><body></body></html>", empty_png, tmp_path / "profile-empty")

    def counts(img):
        """(blue, red) pixels of the 3D view left of the control panel, below the software-WebGL notice, by hue
        so that the count does not hang on the theme: the path (30, 100, 255) renders (44, 106, 227) on the light
        theme, (29, 56, 108) on the dark; the geofence (220, 30, 30) as (220, 30, 30) / (109, 16, 23)."""
        view = img[190:, :680]
        r, g, b = view[..., 0], view[..., 1], view[..., 2]
        return int(((b > r + 60) & (b > g + 40)).sum()), int(((r > g + 60) & (r > b + 60)).sum())

    # Up to five page loads: on a loaded machine a headless Chromium takes its screenshot with only the grid
    # drawn (the scene's nodes not yet in over the proxied WebSocket), in about one load of three under the
    # full suite here. Every threshold below holds for the load that is kept.
    for attempt in range(5):
        # /session sets the cookie and redirects to /viser/ (the console asks POST /api/viser/session first).
        screenshot(f"http://127.0.0.1:{port}/session", scene_png, tmp_path / f"profile-{attempt}")
        img = pixels(scene_png)
        path_px, fence_px = counts(img)
        if path_px > 1000 and fence_px > 600:
            break
    empty = pixels(empty_png)
    assert img.shape == empty.shape == (768, 1024, 3)
    distinct = len(np.unique(img.reshape(-1, 3), axis=0))
    # Measured (1024 x 768, SwiftShader, dark theme): this scene 2750-3300 colours, standard deviation 23-26;
    # on the light theme with only the grid and origin axes about 1280 colours; the empty page one colour.
    assert distinct > 2000 and img.std() > 15.0, (distinct, img.std())
    assert len(np.unique(empty.reshape(-1, 3), axis=0)) <= 2
    assert (np.abs(img - empty).max(axis=2) > 30).mean() > 0.05
    # Measured on the dark theme (the console's, ?darkMode): path 1938, geofence 1192 px with the scene; with
    # only the grid and the origin's axes each is the origin's one axis, under 200.
    assert path_px > 1000 and fence_px > 600, (path_px, fence_px, attempt)


def test_a_fleet_shares_the_view_each_vehicle_labelled_and_moved_alone(local_scene, naca, quad):
    scene, clock = local_scene
    for i, (vid, af) in enumerate((("x1", naca), ("x2", naca), ("x3", quad))):
        scene.add_vehicle(vid, af, label=vid)
        scene.update_state(vid, (float(i), 0.0, 1.0), POSE)
    assert node(scene, "/vehicles/x3/label").text == "x3"
    clock.t += 0.1
    scene.update_state("x2", (1.0, 4.0, 2.0), POSE)
    where = {vid: tuple(node(scene, f"/vehicles/{vid}").position) for vid in ("x1", "x2", "x3")}
    assert np.allclose(where["x1"], (0.0, 0.0, 1.0)) and np.allclose(where["x3"], (2.0, 0.0, 1.0))
    assert np.allclose(where["x2"], (1.0, 4.0, 2.0))


@pytest.mark.browser
def test_each_viewers_camera_follows_the_first_live_vehicle_and_keeps_its_angle(stack, browser):
    """A viewer (Chromium on the proxied view, as the console's frame is) follows the first live vehicle by
    default: when the vehicle moves, its camera moves by the same offset, at most every 0.1 s, so the point looked
    at is the vehicle and the eye keeps its angle and distance; the browser's own camera report (viser's client
    sends it back) agrees. 'none' leaves the camera where it is."""
    scene = stack.scene
    page = browser.new_page()
    try:
        page.goto(f"{stack.origin}/session", timeout=60_000)
        end = time.monotonic() + 60.0
        while not scene.server.get_clients() and time.monotonic() < end:
            time.sleep(0.1)
        (client,) = scene.server.get_clients().values()
        scene.update_state("x1", (0.0, 0.0, 0.8), POSE)
        time.sleep(0.5)
        eye0, look0 = np.array(client.camera.position), np.array(client.camera.look_at)
        assert np.linalg.norm(look0 - (0.0, 0.0, 0.8)) < 1e-6, look0
        reported = []
        client.camera.on_update(lambda cam: reported.append(np.array(cam.look_at)))
        for k in range(1, 13):  # 0.6 s of poses at 20 Hz along a line
            scene.update_state("x1", (0.1 * k, 0.05 * k, 0.8), POSE)
            time.sleep(0.05)
        time.sleep(FOLLOW_INTERVAL + 0.05)
        scene.update_state("x1", (1.2, 0.6, 0.8), POSE)  # the vehicle still, its poses still coming
        last = np.array(scene.pose("x1")[0])
        look, eye = np.array(client.camera.look_at), np.array(client.camera.position)
        end = time.monotonic() + 15.0  # the browser's camera report comes back (a busy host's takes seconds)
        while time.monotonic() < end and not (reported and np.linalg.norm(reported[-1] - look) < 1e-3):
            time.sleep(0.1)
        viewer = next(iter(scene._viewers.values()))
        viewer.target = "none"
        scene.update_state("x1", (1.5, 1.5, 0.8), POSE)
        still = np.array(client.camera.look_at)
    finally:
        page.close()
        scene._viewers.clear()
    # Once a pose comes after the interval, the point looked at is the vehicle's. (While it moves, the server's
    # camera state is what the browser last reported: a busy browser's lags, so it is not judged there.)
    assert np.linalg.norm(look - last) <= 1e-6, (look, last)
    assert np.allclose(eye - look, eye0 - look0, atol=1e-3), (eye - look, eye0 - look0)  # angle and distance kept
    assert reported and np.linalg.norm(reported[-1] - look) < 1e-3, (reported[-3:], look)  # the browser's own
    assert np.allclose(still, look)  # 'none': a free camera
