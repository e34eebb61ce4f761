"""MAVSDK commanding the simulated vehicle of a real `xwing up` on a signed link: MAVSDK-Python 4 cannot sign, so
it speaks through `xwing mavlink-sign` (a relay beside it that signs its packets with the endpoint's key).
`action.arm()`, `takeoff()` and `land()` fly the vehicle and it is disarmed at the end (without the relay the same
arm is refused: tests/system/test_mavsdk.py)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from gcs_rig import GcsRig, free_port
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action

from gcs.client import Client

pytestmark = pytest.mark.sitl


def test_mavsdk_arms_takes_off_and_lands_through_the_signing_relay(tmp_path):
    gcs_port, tool_port = free_port(), free_port()
    rig = GcsRig(tmp_path / "home", extra=["--mavlink", f"udpin:127.0.0.1:{gcs_port}"])
    relay = sdk = None
    try:
        rig.wait_vehicle("x1")
        relay = subprocess.Popen([sys.executable, "-m", "xwing", "mavlink-sign", "--gcs", f"127.0.0.1:{gcs_port}",
                                  "--tool", f"127.0.0.1:{tool_port}", "--home", str(rig.home)],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        sdk.add_any_connection(f"udpin://127.0.0.1:{tool_port}")
        # MAVSDK listens and waits for the vehicle's heartbeat; the relay's own signed heartbeat announces the link
        # to the endpoint, which then streams to it (and the relay on to MAVSDK).
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot through the relay in 20 s"
        action = Action(system)
        with Client(rig.url, token=rig.viewer) as c:
            end = time.monotonic() + 30
            while time.monotonic() < end and c.vehicle("x1")["arming_failures"]:
                time.sleep(0.2)
            z0 = c.vehicle("x1")["state"]["position"][2]
            action.arm()
            c.wait_mode("x1", "armed", timeout=10)
            action.takeoff()
            c.wait_mode("x1", "hold", timeout=30)
            z = c.vehicle("x1")["state"]["position"][2]
            assert z > z0 + 0.5, z
            action.land()
            c.wait_mode("x1", "disarmed", timeout=40)
            assert abs(c.vehicle("x1")["state"]["position"][2] - z0) < 0.05
        print(f"MAVSDK through the signing relay: took off to {z:.2f} m, landed and disarmed")
    finally:
        if sdk is not None:
            sdk.destroy()
        if relay is not None:
            relay.terminate()
            out = relay.communicate(timeout=10)[0]
            print(out[-800:])
        rig.close()
