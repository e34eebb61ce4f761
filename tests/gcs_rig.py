"""A real `xwing up` (gcs + sim + flight processes) on free ports, for the API, browser and bench runs; and, for
tests that need no vehicle process, the gcs's app served in this process (:func:`serve`) over a real Fleet on
loopback Zenoh whose vehicles are known from a status message of their own (:func:`loopback_fleet`)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def socket_inodes(pid: int) -> set[str]:
    """The inodes of the sockets process ``pid`` holds (match them against /proc/net/tcp, udp, ...)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


class GcsRig:
    def __init__(self, home: Path, vehicles: int = 1, scene: bool = False, extra=(), router: str | None = None,
                 command: str = "up", port: int | None = None, nice: int = 0):
        """``router``: the gcs and its vehicles are Zenoh clients of it (else peers, the gcs listening)."""
        self.home = Path(home)
        self.port = port or free_port()
        self.zenoh = router or f"tcp/127.0.0.1:{free_port()}"
        zenoh = ["--zenoh-mode", "client", "--zenoh-connect", router] if router else ["--zenoh-listen", self.zenoh]
        argv = [sys.executable, "-m", "xwing", command, "--no-browser", "--home", str(self.home), "--port",
                str(self.port), "--vehicles", str(vehicles), *zenoh, *extra]
        self.view_port = free_port() if scene else None  # the 3D view's own port (its own origin)
        if not scene:
            argv.append("--no-3d")
        elif "--view-port" not in extra:
            argv += ["--view-port", str(self.view_port)]
        env = {k: v for k, v in os.environ.items() if k not in ("XWING_TOKEN", "XWING_VIEWER_TOKEN")}
        self.log_path = self.home / "gcs.out"
        self.home.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - the child's for its lifetime
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=bool(nice))
        if nice:
            # Linux groups a session's processes for the scheduler (autogroup): nice alone only ranks a
            # process within its session, so the session's group is niced too.
            try:
                Path(f"/proc/{self.proc.pid}/autogroup").write_text(str(nice))
            except OSError:
                pass
        self.url = f"http://127.0.0.1:{self.port}"
        self._wait_up()
        tokens = json.loads((self.home / "tokens.json").read_text())
        self.operator, self.viewer = tokens["operator"], tokens["viewer"]

    def _wait_up(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"xwing up exited {self.proc.returncode}: {self.output()}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"xwing up did not serve within {timeout} s: {self.output()}")

    def output(self) -> str:
        try:
            return self.log_path.read_text()[-3000:]
        except OSError:
            return ""

    def http(self, token: str | None = None, console: str = "test") -> httpx.Client:
        headers = {"X-Xwing-Console": console}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        return httpx.Client(base_url=self.url, headers=headers, timeout=30.0)

    def wait_vehicle(self, vid: str = "x1", timeout: float = 40.0, ready: bool = True) -> dict:
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            r = httpx.get(f"{self.url}/api/vehicles/{vid}", timeout=5.0)
            if r.status_code == 200:
                last = r.json()
                if last["online"] and (not ready or not last["arming_failures"]):
                    return last
            time.sleep(0.2)
        raise AssertionError(f"vehicle {vid} not ready in {timeout} s: {last}; gcs: {self.output()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._log.close()


def ws_auth(token: str | None) -> dict:
    """``websockets.connect`` keywords that send ``token`` as a browser does: the subprotocols ``xwing`` and
    ``xwing-token.TOKEN`` (the gcs accepts with ``xwing``)."""
    return {"subprotocols": ["xwing", f"xwing-token.{token}"] if token else ["xwing"]}


def ws_refused(url: str, token: str | None = None, **kw):
    """The close or refusal a WebSocket at ``url`` meets (None if it was accepted and sent a frame); ``token``
    is offered as a subprotocol (:func:`ws_auth`)."""
    import asyncio

    import websockets

    if token is not None:
        kw = {**ws_auth(token), **kw}

    async def attempt():
        try:
            async with websockets.connect(url, open_timeout=5, **kw) as ws:
                await asyncio.wait_for(ws.recv(), 3)
        except (websockets.exceptions.InvalidStatus, websockets.exceptions.ConnectionClosed) as err:
            return err
        return None

    return asyncio.run(attempt())


@contextmanager
def serve(app) -> Iterator[str]:
    """``app`` served by uvicorn on a free loopback port in a thread of this process: its base URL."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20.0
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{server.servers[0].sockets[0].getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(10.0)


@contextmanager
def loopback_fleet(vehicles: tuple[str, ...] = ("x1",)):
    """A gcs Fleet on a loopback Zenoh session (no heartbeat) that has heard each of ``vehicles`` publish a
    disarmed status on a session of its own, the way a flight process joins."""
    from flight import schemas as S
    from flight.bus import Bus
    from gcs.fleet import Fleet

    ep = f"tcp/127.0.0.1:{free_port()}"
    gcs_bus = Bus(listen=[ep])
    fleet = Fleet(gcs_bus, heartbeat=False)
    vehicle_bus = Bus(connect=[ep])
    try:
        time.sleep(0.5)
        for vid in vehicles:
            status = S.Status(vehicle=vid, seq=1, t=1.0, wall=time.time(), mode="disarmed", armed=False,
                              arming_failures=[], latched=[], fc_link_age=0.1, mocap_age=0.01, gcs_age=0.1,
                              airframe="xwing-naca0015", controller="indi")
            vehicle_bus.publish(f"xwing/{vid}/status", S.encode(status), reliable=True)
            if fleet.wait_for(vid, 5.0) is None:
                raise RuntimeError(f"the fleet did not hear {vid}'s status")
        yield fleet
    finally:
        fleet.close()
        vehicle_bus.close()
        gcs_bus.close()
