"""MAVSDK (MAVSDK-Python 4, the C++ library through ctypes: what MAVSDK scripts use) against the gcs's MAVLink
endpoint of a real `xwing up`: it finds the vehicle as an autopilot, its telemetry (attitude, position global
and NED, battery, armed state, flight mode) updates at >= 5 Hz and agrees with the REST state, and its arm on
this unsigned link (MAVSDK-Python has no signing) is refused: nothing moves."""

from __future__ import annotations

import math
import threading
import time

import pytest
from gcs_rig import GcsRig, free_port
from mavsdk import ComponentType, Configuration, Mavsdk  # a test dependency (pyproject [test])
from mavsdk.plugins.action import Action
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from gcs.client import Client
from sim.sensors import SensorParams

pytestmark = pytest.mark.sitl


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    """xwing up sending its MAVLink to a port MAVSDK listens on (QGroundControl's and MAVSDK's default way)."""
    port = free_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    rig = GcsRig(tmp_path_factory.mktemp("mavsdk"), extra=["--mavlink", f"udpout:127.0.0.1:{port}"])
    try:
        rig.wait_vehicle("x1")
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot on the gcs's endpoint in 20 s"
        yield rig, system
    finally:
        rig.close()
        sdk.destroy()


def test_mavsdk_telemetry_updates_and_agrees_with_the_rest_state(linked):
    rig, system = linked
    tel = Telemetry(system)
    lock = threading.Lock()
    seen: dict[str, list] = {k: [] for k in ("attitude", "position", "ned", "battery", "armed", "mode")}

    def on(name):
        def cb(value, _ud=None):
            with lock:
                seen[name].append(value)
        return cb

    subs = [(tel.unsubscribe_attitude_euler, tel.subscribe_attitude_euler(on("attitude"))),
            (tel.unsubscribe_position, tel.subscribe_position(on("position"))),
            (tel.unsubscribe_position_velocity_ned, tel.subscribe_position_velocity_ned(on("ned"))),
            (tel.unsubscribe_battery, tel.subscribe_battery(on("battery"))),
            (tel.unsubscribe_armed, tel.subscribe_armed(on("armed"))),
            (tel.unsubscribe_flight_mode, tel.subscribe_flight_mode(on("mode")))]
    tel.set_rate_battery(10.0)  # MAVSDK's SET_MESSAGE_INTERVAL for BATTERY_STATUS (1 Hz by default)
    time.sleep(1.0)
    with lock:
        for v in seen.values():
            v.clear()
    time.sleep(4.0)
    for unsub, h in subs:
        unsub(h)
    with Client(rig.url, token=rig.viewer) as c:
        st = c.vehicle("x1")["state"]
        battery_v = c.vehicle("x1")["telemetry"]["battery_voltage"]
    with lock:
        rates = {k: len(v) / 4.0 for k, v in seen.items()}
        last = {k: v[-1] for k, v in seen.items() if v}
    print("MAVSDK update rates [Hz]:", {k: round(r, 1) for k, r in rates.items()})
    for name in ("attitude", "position", "ned", "battery", "armed", "mode"):
        assert rates[name] >= 5.0, (name, rates)
    x, y, z = st["position"]
    p = last["ned"].position
    assert math.dist((p.north_m, p.east_m, p.down_m), (y, x, -z)) <= 0.01, (p, st["position"])
    assert abs(last["position"].relative_altitude_m - z) <= 0.01, (last["position"], z)
    w, qx, qy, qz = st["q_wxyz"]
    roll = math.degrees(math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)))
    assert abs(last["attitude"].roll_deg - roll) <= 0.5, (last["attitude"], roll)
    # each reading carries the ESC's voltage noise (sigma 0.02 V, sim/sensors.py): MAVSDK's mean over 4 s against
    # one REST reading differs by that sigma; 5 sigma is the bound (a 0.05 V bound failed once in CI at 0.06)
    mean_v = sum(b.voltage_v for b in seen["battery"]) / len(seen["battery"])
    noise = SensorParams().esc_voltage_noise
    assert abs(mean_v - battery_v) <= 5 * noise * math.sqrt(1 + 1 / len(seen["battery"])), (mean_v, battery_v)
    assert last["armed"] is False
    assert last["mode"] == FlightMode.READY  # disarmed on the ground: PX4's AUTO.READY


def test_mavsdk_arm_on_an_unsigned_link_is_refused_and_nothing_moves(linked):
    rig, system = linked
    with pytest.raises(Exception) as err:  # noqa: PT011 - MAVSDK's ActionError, whatever its module
        Action(system).arm()
    assert "DENIED" in str(err.value).upper() or "COMMAND_DENIED" in repr(err.value).upper(), err.value
    time.sleep(1.0)
    with Client(rig.url, token=rig.viewer) as c:
        assert c.mode("x1") == "disarmed"
        assert max(c.vehicle("x1")["telemetry"]["motor_command"]) == 0.0
