"""``xwing up`` and ``xwing gcs``: bring the ground server (and, for ``up``, simulated vehicles) up.

The pieces: one Zenoh session (the gcs listens, vehicles connect to it), the fleet on it, the launcher for
local sim + flight processes, the viser scene on 127.0.0.1 behind the gcs's /viser, and uvicorn serving the
FastAPI app. Ctrl-C (or SIGTERM) stops uvicorn, then the vehicles' processes, then the rest.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from flight.airframe import AIR_DENSITY_LIMITS, DEFAULT_AIRFRAME, RHO_AIR, get_airframe
from flight.bus import Bus
from flight.busauth import BusAuth, ensure_key
from flight.control.params import VARIANTS
from flight.process import Priority
from gcs.api import build_app
from gcs.auth import load_tokens
from gcs.fleet import Fleet
from gcs.guards import ViewPort, allowed_hosts, with_port
from gcs.launcher import Launcher, VehicleSpec
from gcs.mavlink_endpoint import DEFAULT_ORIGIN, MavlinkEndpoint, parse_url
from gcs.plan_workers import PLAN_TIME_BUDGET, PlanWorkers
from gcs.recorder import Recorder
from gcs.server import WEB_DIR, Gcs

DEFAULT_FENCE = (-10.0, -10.0, -1.0, 10.0, 10.0, 8.0)
_HOST_NAME = re.compile(r"[a-z0-9]([a-z0-9.-]{0,251}[a-z0-9])?|\[[0-9a-f:.]{2,45}\]")
"""An allowed Host name: a DNS name or IPv4 address, or an IPv6 address in brackets; no port."""
VIEW3D_AGENT = WEB_DIR / "view3d-agent.js"
"""The script the /viser proxy puts into viser's page: it paces the view's frames and tells the console its frame
rate through postMessage (the frame is another origin)."""
SCENE_POSE_INTERVAL = 1.0 / 25.0
"""The 3D view moves a vehicle at most this often [s]: a screen needs no more, and each viser update costs
the gcs ~0.5 ms on a slow machine (at the state's 100 Hz that was two thirds of the gcs's CPU)."""


class GcsSettings(BaseModel):
    """Settings of the ground server, validated at start (``xwing up --help`` lists them)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    host: str = Field("127.0.0.1", description="HTTP bind address (the console and API)")
    port: int = Field(8000, ge=0, le=65535)
    vehicles: int = Field(1, ge=0, le=16, description="simulated vehicles to start")
    airframe: str = DEFAULT_AIRFRAME
    controller: Literal[VARIANTS] = "indi"  # type: ignore[valid-type]
    geofence: tuple[float, float, float, float, float, float] | None = DEFAULT_FENCE
    air_density: float = Field(RHO_AIR, ge=AIR_DENSITY_LIMITS[0], le=AIR_DENSITY_LIMITS[1], allow_inf_nan=False,
                               description="air density of the simulated vehicles' hall [kg/m^3]")
    zenoh_mode: Literal["peer", "client"] = Field(
        "peer", description="peer: vehicles connect to the gcs's listen endpoint; client: all go through a router")
    zenoh_listen: list[str] = Field(default_factory=list,
                                    description="peer mode: where vehicles reach the gcs (default tcp/127.0.0.1:7447)")
    zenoh_connect: list[str] = Field(default_factory=list, description="client mode: the router's endpoints")
    zenoh_config: Path | None = Field(None, description="a Zenoh JSON5 config file under the settings above")
    zenoh_multicast: bool = False
    home: Path = Field(default_factory=lambda: Path(os.environ.get("XWING_HOME", Path.home() / ".xwing")))
    scene: bool = Field(True, description="the viser 3D view under /viser")
    view_port: int | None = Field(
        None, ge=0, le=65535,
        description="the 3D view's own port (default: port + 1): a second origin, so a browser draws the view in a "
                    "process of its own, not on the console's thread; 0: through the console's port (docs/console.md)")
    origins: list[str] = Field(default_factory=list, description="extra allowed browser origins")
    allowed_hosts: list[str] = Field(
        default_factory=list, description="extra Host names the gcs answers to (beside 127.0.0.1, localhost, [::1], "
                                          "the bind address and the hosts of the origins)")
    plan_budget: float = Field(PLAN_TIME_BUDGET, ge=0.5, le=600.0,
                               description="planning time budget [s]: a plan taking longer is refused")
    bus_key_file: Path | None = Field(None, description="the bus key (default HOME/bus.key, created 0600 at first "
                                                        "start); the vehicles' processes get the same file")
    insecure_bus: bool = Field(False, description="no bus key: vehicles obey anyone on the Zenoh network")
    mavlink: list[str] = Field(default_factory=list, description="MAVLink endpoints for ground tools (udpin:HOST:PORT "
                                                                 "or udpout:HOST:PORT; gcs/mavlink_endpoint.py)")
    mavlink_key_file: Path | None = Field(None, description="the MAVLink endpoints' signing key (default "
                                                            "HOME/gcs-mavlink.key, created 0600)")
    hall_origin: tuple[float, float, float] = Field(DEFAULT_ORIGIN, description="lat, lon [deg], alt [m AMSL] of "
                                                                                "the hall's origin")
    foxglove: bool = Field(False, description="a live Foxglove WebSocket server at /foxglove (gcs/foxglove.py)")
    vehicle_priority: Priority = Field(
        "high", description="the CPU priority of the simulated vehicles' sim and flight processes (--priority)")

    @field_validator("mavlink")
    @classmethod
    def _mavlink(cls, v):
        for url in v:
            parse_url(url)  # its ValueError names the form
        return v

    @field_validator("hall_origin")
    @classmethod
    def _origin(cls, v):
        lat, lon, alt = v
        if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and -500.0 <= alt <= 9000.0):
            raise ValueError("hall_origin: latitude within -90..90, longitude -180..180, altitude -500..9000 m")
        return v

    @model_validator(mode="after")
    def _view_port(self):
        if self.view_port is None:
            self.view_port = self.port + 1 if 0 < self.port < 65535 else 0
        if self.view_port and self.view_port == self.port:
            raise ValueError(f"view_port: {self.view_port} is the console's own port (use 0 to serve the 3D view "
                             "through it)")
        return self

    @model_validator(mode="after")
    def _zenoh(self):
        if self.zenoh_mode == "client" and not self.zenoh_connect:
            raise ValueError("zenoh_connect: client mode needs the router's endpoint (--zenoh-connect ENDPOINT)")
        if self.zenoh_mode == "peer" and not self.zenoh_listen:
            self.zenoh_listen = ["tcp/127.0.0.1:7447"]
        return self

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts(cls, v):
        out = []
        for name in v:
            low = name.strip().lower()
            if not _HOST_NAME.fullmatch(low):
                raise ValueError(f"'{name[:64]}' is not a host name (letters, digits, '.', '-'; an IPv6 address in "
                                 "brackets; no port, no scheme)")
            out.append(low)
        return out

    @field_validator("geofence")
    @classmethod
    def _fence(cls, v):
        if v is not None and not all(math.isfinite(x) for x in v):
            raise ValueError("geofence: finite numbers only")
        if v is not None and not (v[0] < v[3] and v[1] < v[4] and v[2] < v[5]):
            raise ValueError("geofence: each minimum must be below its maximum (x0,y0,z0,x1,y1,z1)")
        return v


class GroundStation:
    """The running pieces; ``start()`` then ``serve()`` (blocking) or ``close()``."""

    def __init__(self, settings: GcsSettings):
        self.settings = settings
        self.tokens = load_tokens(settings.home)
        self.run_dir = settings.home / "runs" / time.strftime("%Y%m%d-%H%M%S")
        self.bus: Bus | None = None
        self.fleet: Fleet | None = None
        self.launcher: Launcher | None = None
        self.scene = None
        self.mavlink: list[MavlinkEndpoint] = []
        self.app = None
        self.recorder: Recorder | None = None
        self.foxglove = None
        self.planner: PlanWorkers | None = None
        self._closing = threading.Event()
        self._known: set[str] = set()
        self._scene_next: dict[str, float] = {}
        self._view_socket = None
        self._view_server = None

    def start(self) -> None:
        s = self.settings
        # The ports first: one taken is a usage error before anything starts.
        listen_socket(s.host, s.port, "--port").close()  # uvicorn binds it again in serve()
        self._view_socket = listen_socket(s.host, s.view_port, "--view-port") if s.scene and s.view_port else None
        # The keys: created once (0600) in the home, handed to every process started here by path. The bus key
        # seals the gcs's commands and checks the vehicles' messages; the MAVLink key signs the FC link of the
        # simulated vehicles (a real vehicle's FC has its own, set up with the firmware: docs/security.md).
        key_file = None if s.insecure_bus else (s.bus_key_file or s.home / "bus.key")
        auth = None if key_file is None else BusAuth(ensure_key(key_file), "gcs")
        mavlink_key = s.home / "mavlink.key"
        ensure_key(mavlink_key)
        self.bus = Bus(s.zenoh_mode, s.zenoh_listen, s.zenoh_connect, True if s.zenoh_multicast else None,
                       s.zenoh_config, auth=auth)
        self.fleet = Fleet(self.bus, operator="gcs")
        if s.scene:
            try:
                from gcs.scene import Scene

                self.scene = Scene(idle_without_viewers=True)
                if s.geofence is not None and s.vehicles:
                    self.scene.set_geofence(s.geofence)
            except Exception as err:  # noqa: BLE001 - the console works without the 3D view
                print(f"xwing gcs: 3D view off: {err}", file=sys.stderr)
                self.scene = None
                if self._view_socket is not None:
                    self._view_socket.close()
                    self._view_socket = None
        # Peer mode: the vehicles' processes connect to the gcs. Client mode: they are clients of the same router.
        router = s.zenoh_connect if s.zenoh_mode == "client" else None
        self.launcher = Launcher(s.zenoh_listen[0] if s.zenoh_listen else "", self.run_dir,
                                 on_event=self._process_event, onboard_dir=s.home / "onboard", router=router,
                                 bus_key_file=key_file, mavlink_key_file=mavlink_key,
                                 priority=s.vehicle_priority)
        port = s.port
        origins = {f"http://127.0.0.1:{port}", f"http://localhost:{port}", *s.origins}
        # The 3D view's frame has an origin of its own (the view port): its WebSocket says so.
        view_origins = origins | {with_port(o, s.view_port) for o in origins} if s.view_port else origins
        self.recorder = Recorder(s.home / "logs", meta=self._flight_meta)
        hosts = allowed_hosts(s.host, origins, s.allowed_hosts)
        self.planner = PlanWorkers(budget=s.plan_budget)
        self.planner.start()  # the workers import the planner while the rest starts
        gcs = Gcs(self.fleet, self.tokens, self.launcher, self.scene, origins, allowed_hosts=hosts,
                  planner=self.planner, log_dirs=[s.home / "logs", s.home / "onboard", self.run_dir],
                  recorder=self.recorder,
                  view_port=s.view_port if self._view_socket is not None else None)
        self.gcs = gcs
        self.fleet.add_listener(self.recorder.on_message)
        self._flusher = threading.Thread(target=self._flush_logs, name="log-flush", daemon=True)
        self._flusher.start()
        self.app = build_app(gcs)
        if s.mavlink:
            key_path = s.mavlink_key_file or s.home / "gcs-mavlink.key"
            key = ensure_key(key_path)
            for url in s.mavlink:
                self.mavlink.append(MavlinkEndpoint(gcs, url, key, s.hall_origin).start())
                print(f"xwing gcs: MAVLink endpoint {url} (commands only from links signed with {key_path})",
                      flush=True)
        if s.foxglove:
            from gcs.foxglove import LiveServer, mount_live

            self.foxglove = gcs.foxglove = LiveServer()
            mount_live(self.app, self.foxglove.port, self.tokens)
            self.fleet.add_listener(self.foxglove.on_message)
        if self.scene is not None:
            from gcs.viser_proxy import mount_viser

            mount_viser(self.app, self.scene.port, "/viser", allowed_origins=view_origins, sessions=gcs.viser_sessions,
                        agent=VIEW3D_AGENT)
            self.fleet.add_listener(self._to_scene)
        for i in range(s.vehicles):
            self.launcher.start(VehicleSpec(f"x{i + 1}", s.airframe, s.controller, None, s.geofence, seed=i,
                                              air_density=s.air_density))

    def _flight_meta(self, vid: str) -> dict:
        v = self.fleet.get(vid)
        st = (v.status if v else None) or {}
        spec = self.launcher.spec(vid) if self.launcher else None
        meta = {"airframe": st.get("airframe"), "controller": st.get("controller"),
                "simulated": spec.simulated if spec else "unknown",
                "parameters": json.dumps(self.gcs.params.get(vid, {}))}
        traj = self.gcs.trajectories.get(vid)
        if traj is not None:
            meta["trajectory"] = traj["trajectory"]
        return meta

    def _flush_logs(self) -> None:
        while self.recorder is not None and not self._closing.wait(0.25):
            self.recorder.flush()

    def _process_event(self, vid: str, level: str, text: str) -> None:
        print(f"xwing gcs: {vid}: {text}", file=sys.stderr)
        if self.fleet is not None:
            self.fleet.inject_event(vid, level, "process", text)

    def _to_scene(self, vid: str, kind: str, _payload: bytes) -> None:
        # The fleet stored the decoded message before calling its listeners: read it there, not parse it again.
        v = self.fleet.get(vid) if self.fleet else None
        if v is None:
            return
        if kind == "status" and vid not in self._known:
            self._known.add(vid)
            try:
                # Labelled with its id: the fleet shares one view.
                self.scene.add_vehicle(vid, get_airframe((v.status or {}).get("airframe", DEFAULT_AIRFRAME)),
                                       label=vid)
            except Exception:  # noqa: BLE001 - an unknown airframe name draws nothing, the rest still works
                self._known.discard(vid)
        elif kind == "state" and vid in self._known and v.state is not None:
            now = time.monotonic()
            if now < self._scene_next.get(vid, 0.0):
                return
            self._scene_next[vid] = now + SCENE_POSE_INTERVAL
            st, tel = v.state, v.telemetry or {}
            rpm = tel.get("motor_rpm")
            self.scene.update_state(vid, st["position"], st["q_wxyz"],
                                    motor_krpm=[r * 1e-3 for r in rpm] if rpm else None,
                                    motor_thrust=tel.get("motor_thrust"), aero_accel=tel.get("aero_accel"))

    def console_url(self) -> str:
        host = "127.0.0.1" if self.settings.host in ("0.0.0.0", "") else self.settings.host
        return f"http://{host}:{self.settings.port}/?token={self.tokens.operator}"

    def serve(self, open_browser: bool = False) -> int:
        import uvicorn

        s = self.settings
        config = uvicorn.Config(self.app, host=s.host, port=s.port, log_level="warning", ws_ping_interval=20.0)
        server = uvicorn.Server(config)
        if self._view_socket is not None:
            # The 3D view on its own port: another origin, which Chromium (Origin-Agent-Cluster) draws in a renderer
            # process of its own, so a frame of software WebGL never holds up the console's thread. A second
            # server on a thread of its own: only the /viser routes answer there (ViewPort), and they share
            # nothing with the console's event loop but the session cookies (a lock) and viser's loopback port.
            view = uvicorn.Server(uvicorn.Config(ViewPort(self.app, s.view_port, "/viser"), log_level="warning",
                                                 ws_ping_interval=20.0, lifespan="off"))
            self._view_server = view
            threading.Thread(target=view.run, kwargs={"sockets": [self._view_socket]}, name="view-port",
                             daemon=True).start()
            print(f"xwing gcs: 3D view on port {s.view_port} (its own origin; --view-port)", flush=True)
        print(f"xwing gcs: console at {self.console_url()}", flush=True)
        print(f"xwing gcs: viewer link  http://127.0.0.1:{self.settings.port}/?token={self.tokens.viewer}")
        if self.foxglove is not None:
            print(f"xwing gcs: Foxglove live at ws://127.0.0.1:{self.settings.port}/foxglove?token={self.tokens.viewer}")
        print(f"xwing gcs: API docs at http://127.0.0.1:{self.settings.port}/docs; "
              f"process logs in {self.run_dir}", flush=True)
        if open_browser:
            import webbrowser

            threading.Timer(1.5, webbrowser.open, args=(self.console_url(),)).start()
        # uvicorn re-raises the signal that stopped it once it has shut down, with the handler found at start:
        # with SIGTERM's default that would kill the process before it stops its vehicles' processes (which
        # live in their own sessions), leaving them orphaned. Turn SIGTERM (docker stop, systemd) into an exit.
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        try:
            server.run()
        except KeyboardInterrupt:
            pass  # Ctrl-C: uvicorn shut down and re-raised it; a stop, not a crash (no traceback)
        finally:
            self.close()
        print("xwing gcs: stopped", flush=True)
        return 0

    def close(self) -> None:
        self._closing.set()
        if self._view_server is not None:
            self._view_server.should_exit = True
            self._view_server = None
        if self._view_socket is not None:
            self._view_socket.close()
            self._view_socket = None
        for endpoint in self.mavlink:
            endpoint.close()
        self.mavlink = []
        if self.launcher is not None:
            self.launcher.close()
            self.launcher = None
        if self.fleet is not None:
            self.fleet.close()
            self.fleet = None
        if self.scene is not None:
            self.scene.close()
            self.scene = None
        if self.recorder is not None:
            self.recorder.close()
        if self.foxglove is not None:
            self.foxglove.close()
            self.foxglove = None
        if self.planner is not None:
            self.planner.close()
            self.planner = None
        if self.bus is not None:
            self.bus.close()
            self.bus = None


def listen_socket(host: str, port: int, option: str):
    """A listening TCP socket on ``host``:``port`` (the 3D view's server is given it; the console's port is only
    tried with it, uvicorn binds that one itself); a UsageError naming ``option`` when the port is taken or the
    address is not this machine's."""
    import socket

    from flight.cli_common import UsageError

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host or "0.0.0.0", port))
    except OSError as err:
        sock.close()
        raise UsageError(f"{option} {port}: cannot listen on {host or '0.0.0.0'}:{port} ({err.strerror})") from None
    sock.listen(2048)
    return sock
