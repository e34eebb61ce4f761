"""Starts, supervises and stops the local processes behind each simulated vehicle.

One simulated vehicle is two real processes, as on the vehicle: ``xwing sim`` (plant + FC emulator, mocap)
and ``xwing flight`` (the onboard process), wired by MAVLink over a loopback UDP port and by Zenoh:

    sim     listens on tcp/127.0.0.1:P_sim
    flight  listens on tcp/127.0.0.1:P_fl, connects to the sim (its mocap) and to the gcs
    gcs     listens on its own endpoint and connects to both

so the vehicle's own traffic (mocap into flight) never passes through the gcs, and a gcs restart leaves the
vehicle flying on its heartbeat failsafe. With a router (``router=[endpoint]``, the gcs in client mode) the
router takes the gcs's place as the hub; the vehicle's processes stay peers of each other, so a new session
joining the router (a restarted gcs) never delays the mocap into flight (it did, through the router, for long
enough to lose the estimate: tests/system/test_fleet.py). A process that dies
unexpectedly is reported and restarted (``max_restarts`` times, with a back-off); a vehicle can be switched to
another airframe or, for a real airframe, to a flight process on a real link.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from flight.airframe import DEFAULT_AIRFRAME
from flight.process import Priority


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class VehicleSpec:
    """How one vehicle's processes are started."""

    id: str
    airframe: str = DEFAULT_AIRFRAME
    controller: str = "indi"
    fc: str | None = None
    """None: simulated (a sim process plays the FC on a free UDP port); else the real FC link of flight."""
    geofence: tuple[float, float, float, float, float, float] | None = None
    seed: int = 0
    air_density: float | None = None
    """The simulated hall's air density [kg/m^3] (None: the sim's default)."""

    @property
    def simulated(self) -> bool:
        return self.fc is None


@dataclass
class _Proc:
    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen | None = None
    restarts: int = 0
    started: float = 0.0
    exit_codes: list[int] = field(default_factory=list)


@dataclass
class _Vehicle:
    spec: VehicleSpec
    procs: list[_Proc]
    endpoints: list[str]
    """Zenoh endpoints the gcs connects to for this vehicle."""


class Launcher:
    """Local sim + flight processes per vehicle."""

    def __init__(self, gcs_endpoint: str, run_dir: Path, on_event: Callable[[str, str, str], None] | None = None,
                 max_restarts: int = 3, python: str = sys.executable, onboard_dir: Path | None = None,
                 router: Sequence[str] | None = None, bus_key_file: Path | None = None,
                 mavlink_key_file: Path | None = None, priority: Priority = "high"):
        self.gcs_endpoint = gcs_endpoint
        self.bus_key_file = bus_key_file
        """The bus key every process started here seals and checks with (None: --insecure-bus)."""
        self.mavlink_key_file = mavlink_key_file
        """The MAVLink 2 signing key of the simulated FC links (None: unsigned)."""
        self.priority = priority
        """The CPU priority each process started here asks for (flight/process.py raise_priority)."""
        self.router = list(router) if router else None
        """Client mode: every process is a Zenoh client of these router endpoints (else peers of the gcs)."""
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.on_event = on_event or (lambda vid, level, text: None)
        self.max_restarts = max_restarts
        self.python = python
        self.onboard_dir = onboard_dir
        """Where the flight processes keep their onboard logs (None: their default)."""
        self.vehicles: dict[str, _Vehicle] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watchdog, name="launcher-watchdog", daemon=True)
        self._watch.start()

    # ---- starting ----------------------------------------------------------------------------------
    def start(self, spec: VehicleSpec) -> list[str]:
        """Start the vehicle's processes; returns the Zenoh endpoints to connect to."""
        with self._lock:
            if spec.id in self.vehicles:
                raise ValueError(f"vehicle '{spec.id}' is already running")
            py = [self.python, "-m", "xwing"]
            p_fl = free_port()
            # The hub every process of the vehicle connects to: the gcs (peer mode) or the router.
            hub = [a for ep in (self.router or [self.gcs_endpoint]) for a in ("--zenoh-connect", ep)]
            procs, endpoints = [], [f"tcp/127.0.0.1:{p_fl}"]
            # What both processes are told alike: the bus key (or none) and their CPU priority.
            shared = (["--bus-key-file", str(self.bus_key_file)] if self.bus_key_file is not None
                      else ["--insecure-bus"]) + ["--priority", self.priority]
            signing = ["--signing-key-file", str(self.mavlink_key_file)] if self.mavlink_key_file is not None else []
            flight_argv = [*py, "flight", "--vehicle", spec.id, "--airframe", spec.airframe,
                           "--controller", spec.controller, "--zenoh-listen", f"tcp/127.0.0.1:{p_fl}", *hub, *shared]
            if self.onboard_dir is not None:
                flight_argv += ["--log-dir", str(self.onboard_dir)]
            if spec.geofence is not None:
                flight_argv += ["--geofence", ",".join(f"{x:g}" for x in spec.geofence)]
            if spec.simulated:
                p_sim = free_port()
                fc = f"udp:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
                sim_argv = [*py, "sim", "--vehicle", spec.id, "--airframe", spec.airframe, "--fc", fc,
                            "--seed", str(spec.seed), "--zenoh-listen", f"tcp/127.0.0.1:{p_sim}", *hub, *shared,
                            *signing]
                if spec.air_density is not None:
                    sim_argv += ["--air-density", repr(float(spec.air_density))]
                procs.append(_Proc("sim", sim_argv, self.run_dir / f"{spec.id}-sim.log"))
                # The vehicle's own traffic (mocap into flight) on a direct link, never through the hub.
                flight_argv += ["--zenoh-connect", f"tcp/127.0.0.1:{p_sim}", "--fc", fc, *signing]
                endpoints.append(f"tcp/127.0.0.1:{p_sim}")
            else:
                flight_argv += ["--fc", spec.fc]
            procs.append(_Proc("flight", flight_argv, self.run_dir / f"{spec.id}-flight.log"))
            for pr in procs:
                self._spawn(pr)
            self.vehicles[spec.id] = _Vehicle(spec, procs, endpoints)
            return endpoints

    def _spawn(self, pr: _Proc) -> None:
        log = open(pr.log_path, "ab")  # noqa: SIM115 - owned by the child for its lifetime
        try:
            pr.popen = subprocess.Popen(pr.argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1",
                                             "XWING_PARENT_PID": str(os.getpid())})
        finally:
            log.close()
        pr.started = time.monotonic()

    # ---- supervision -------------------------------------------------------------------------------
    def _watchdog(self) -> None:
        while not self._stop.wait(0.5):
            with self._lock:
                for vid, v in self.vehicles.items():
                    for pr in v.procs:
                        rc = pr.popen.poll() if pr.popen is not None else None
                        if rc is None:
                            continue
                        pr.exit_codes.append(rc)
                        tail = _tail(pr.log_path)
                        if pr.restarts >= self.max_restarts:
                            pr.popen = None
                            self.on_event(vid, "error", f"{pr.name} process exited (code {rc}) and was restarted "
                                                        f"{pr.restarts} times: giving up. Last output: {tail}")
                            continue
                        # Back off: a process that keeps crashing at start must not spin the machine.
                        if time.monotonic() - pr.started < 2.0 * (pr.restarts + 1):
                            time.sleep(0.5)
                        pr.restarts += 1
                        self.on_event(vid, "error", f"{pr.name} process exited (code {rc}); restarting "
                                                    f"({pr.restarts}/{self.max_restarts}). Last output: {tail}")
                        self._spawn(pr)

    def status(self) -> dict[str, dict]:
        with self._lock:
            out = {}
            for vid, v in self.vehicles.items():
                out[vid] = {
                    "airframe": v.spec.airframe, "simulated": v.spec.simulated, "fc": v.spec.fc,
                    "controller": v.spec.controller,
                    "processes": {pr.name: {"pid": pr.popen.pid if pr.popen else None,
                                            "running": pr.popen is not None and pr.popen.poll() is None,
                                            "restarts": pr.restarts, "log": pr.log_path.name}
                                  for pr in v.procs},
                }
            return out

    def spec(self, vid: str) -> VehicleSpec | None:
        with self._lock:
            v = self.vehicles.get(vid)
            return v.spec if v else None

    def endpoints(self, vid: str) -> list[str]:
        with self._lock:
            v = self.vehicles.get(vid)
            return list(v.endpoints) if v else []

    # ---- stopping ----------------------------------------------------------------------------------
    def stop(self, vid: str, timeout: float = 5.0) -> None:
        with self._lock:
            v = self.vehicles.pop(vid, None)
        if v is None:
            return
        # flight first: its supervisor disarms on the way out while the FC is still there to hear it.
        for pr in reversed(v.procs):
            _terminate(pr.popen, timeout)

    def replace(self, spec: VehicleSpec) -> list[str]:
        self.stop(spec.id)
        return self.start(spec)

    def close(self) -> None:
        self._stop.set()
        self._watch.join(timeout=2.0)
        for vid in list(self.vehicles):
            self.stop(vid)


def _terminate(p: subprocess.Popen | None, timeout: float) -> None:
    if p is None or p.poll() is not None:
        return
    try:
        p.send_signal(signal.SIGINT)
        p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(2.0)


def _tail(path: Path, n: int = 400) -> str:
    try:
        data = path.read_bytes()[-n:]
    except OSError:
        return ""
    return data.decode(errors="replace").strip().replace("\n", " | ")
