"""MAVProxy (1.8, the real program, driven on its console as an operator types) against the gcs's MAVLink
endpoint of a real `xwing up`: the vehicle found, its modes listed, attitude and battery as the REST state, the
parameters fetched and shown as REST has them; on a link signed with MAVProxy's `signing key PASSPHRASE` (its key
is the SHA-256 of the passphrase, so the gcs's key file is made from the same one), a parameter set out of bounds
is refused with the limit named and the old value kept, one in bounds is applied; arm and takeoff fly the
simulated vehicle, MAVProxy's prompt shows LOITER (hold), and DO_SET_MODE to AUTO.LAND lands it."""

from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import threading
import time
from pathlib import Path

import pytest
from gcs_rig import GcsRig, free_port

from gcs.client import Client

pytestmark = pytest.mark.sitl
PASSPHRASE = "xwing-mavproxy-test"
_SCRIPT = Path(sysconfig.get_path("scripts")) / "mavproxy.py"
MAVPROXY = str(_SCRIPT) if _SCRIPT.is_file() else shutil.which("mavproxy.py")
"""The script pip installed beside this interpreter (a PATH without it, or a shim not yet rehashed, still works)."""


class MavProxy:
    """mavproxy.py on a pipe: commands in, its console's lines collected."""

    def __init__(self, master: str, state_dir):
        if MAVPROXY is None:
            raise AssertionError("mavproxy.py is not installed (pyproject's test extra installs MAVProxy)")
        self.proc = subprocess.Popen([sys.executable, MAVPROXY, f"--master={master}", "--target-system=1", "--nowait",
                                      "--state-basedir", str(state_dir)], cwd=state_dir, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})  # its replies as it prints them
        self.lines: list[str] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> int:
        """Type a command; returns the index of the next line (what :meth:`wait` searches from)."""
        with self._lock:
            mark = len(self.lines)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def wait(self, pattern: str, since: int = 0, timeout: float = 20.0) -> re.Match:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                lines = self.lines[since:]
            for line in lines:
                m = rx.search(line)
                if m:
                    return m
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy printed no /{pattern}/ within {timeout} s; its last lines:\n{self.tail()}")

    def tail(self, n: int = 30) -> str:
        with self._lock:
            return "\n".join(self.lines[-n:])

    def close(self) -> None:
        self.proc.kill()  # its own exit waits on its modules' threads
        self.proc.wait(10)


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    home = tmp_path_factory.mktemp("mavproxy")
    key = home / "gcs-mavlink.key"
    key.write_text(hashlib.sha256(PASSPHRASE.encode()).hexdigest() + "\n")
    key.chmod(0o600)
    port = free_port()
    rig = GcsRig(home, extra=["--mavlink", f"udpin:127.0.0.1:{port}"])
    mp = None
    try:
        rig.wait_vehicle("x1")
        state = home / "mavproxy-state"
        state.mkdir()
        mp = MavProxy(f"udpout:127.0.0.1:{port}", state)
        mp.wait(r"Detected vehicle 1:1", timeout=30)
        yield rig, mp
    finally:
        if mp is not None:
            mp.close()
        rig.close()


def _attitude(line: str) -> dict[str, float]:
    return {k: float(v) for k, v in re.findall(r"(\w+) : (-?[\d.e+-]+)", line)}


def test_modes_attitude_battery_and_parameters_as_rest_has_them(linked):
    rig, mp = linked
    modes = mp.wait(r"Available modes: (.*)", mp.send("mode")).group(1)
    assert {"LOITER", "LAND", "MISSION"} <= {m.strip() for m in modes.split(",")}, modes
    att = _attitude(mp.wait(r"ATTITUDE \{(.*)\}", mp.send("status ATTITUDE")).group(1))
    bat = mp.wait(r"BATTERY_STATUS \{.*voltages : \[(\d+),", mp.send("status BATTERY_STATUS"))
    with Client(rig.url, token=rig.viewer) as c:
        v = c.vehicle("x1")
        params = c.get("/vehicles/x1/params")
    w, qx, qy, qz = v["state"]["q_wxyz"]
    roll = math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    yaw_enu = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    assert abs(math.degrees(att["roll"] - roll)) <= 0.5, (att, v["state"])
    d_yaw = (math.degrees(att["yaw"]) - (90.0 - math.degrees(yaw_enu)) + 180.0) % 360.0 - 180.0
    assert abs(d_yaw) <= 0.5, (att, yaw_enu)  # NED heading from ENU yaw
    # Each reading carries the ESC's voltage noise (sigma 0.02 V): 0.15 V is 5 sigma of two readings' difference.
    assert abs(int(bat.group(1)) * 1e-3 - v["telemetry"]["battery_voltage"]) <= 0.15
    n = int(mp.wait(r"Received (\d+) parameters", mp.send("param fetch"), timeout=30).group(1))
    assert n >= 20
    shown = float(mp.wait(r"C_KP_XY\s+(-?[\d.]+)", mp.send("param show C_KP_XY")).group(1))
    assert shown == pytest.approx(params["controller"]["kp_xy"], rel=1e-6)


def test_signed_parameter_set_is_bounded_and_a_flight_shows_its_modes(linked):
    rig, mp = linked
    mp.wait(r"Setup signing key", mp.send(f"signing key {PASSPHRASE}"))
    mp.wait(r"Received \d+ parameters", mp.send("param fetch"), timeout=30)  # MAVProxy sets only what it fetched
    with Client(rig.url, token=rig.viewer) as c:
        old = c.get("/vehicles/x1/params")["supervisor"]["gcs_timeout"]
    mark = mp.send("param set S_GCS_TIMEOUT 50")  # the bound is 10 s
    mp.wait(r"S_GCS_TIMEOUT refused: .*gcs_timeout.*less than or equal to 10", mark)
    mp.wait(rf"Failed to set S_GCS_TIMEOUT to 50 \(invalid returned value {old:g}", mark)
    with Client(rig.url, token=rig.viewer) as c:
        assert c.get("/vehicles/x1/params")["supervisor"]["gcs_timeout"] == pytest.approx(old)
    mark = mp.send("param set S_GCS_TIMEOUT 2")
    end = time.monotonic() + 10
    with Client(rig.url, token=rig.viewer) as c:
        while time.monotonic() < end and c.get("/vehicles/x1/params")["supervisor"]["gcs_timeout"] != 2.0:
            time.sleep(0.2)
        assert c.get("/vehicles/x1/params")["supervisor"]["gcs_timeout"] == pytest.approx(2.0)
    mp.send(f"param set S_GCS_TIMEOUT {old}")
    # Fly: MAVProxy's arm, then its takeoff command (NAV_TAKEOFF); the prompt names PX4's AUTO.LOITER: hold.
    with Client(rig.url, token=rig.viewer) as c:
        end = time.monotonic() + 30
        while time.monotonic() < end and c.vehicle("x1")["arming_failures"]:
            time.sleep(0.2)
        z0 = c.vehicle("x1")["state"]["position"][2]  # the CG's height standing on its feet
        mp.send("arm throttle")
        c.wait_mode("x1", "armed", timeout=10)
        mark = mp.send("takeoff 1.0")
        c.wait_mode("x1", "hold", timeout=30)
        assert c.vehicle("x1")["state"]["position"][2] > z0 + 0.5
        mp.wait(r"\bLOITER>", mark, timeout=10)
        # MAVProxy 1.8's `mode LAND` cannot send a PX4 mode (it hands pymavlink a tuple: "required argument is
        # not a float"), so the operator's way is the command itself: DO_SET_MODE, custom, AUTO (4), LAND (6).
        mark = mp.send("long DO_SET_MODE 1 4 6")
        try:
            c.wait_mode("x1", "disarmed", timeout=40)
        except TimeoutError as err:
            raise AssertionError(f"{err}; MAVProxy's last lines:\n{mp.tail()}") from None
        assert abs(c.vehicle("x1")["state"]["position"][2] - z0) < 0.05  # back on its feet
