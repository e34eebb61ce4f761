"""The gcs's MAVLink endpoint (issue 19) against a real `xwing up --mavlink udpin:...`, with pymavlink's mavutil
as the ground tool (what MAVProxy is built on): telemetry at its rates and in agreement with the REST state, an
unsigned link read-only, and a link signed with the endpoint's key arming, taking off and landing the simulated
vehicle through the gcs."""

from __future__ import annotations

import math
import os
import time

import pytest
from gcs_rig import GcsRig, free_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from flight.busauth import load_key  # noqa: E402
from gcs.client import Client  # noqa: E402
from gcs.mavlink_endpoint import DEFAULT_ORIGIN, EARTH_RADIUS  # noqa: E402
from sim.sensors import SensorParams  # noqa: E402

pytestmark = pytest.mark.sitl


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    port = free_port()
    r = GcsRig(tmp_path_factory.mktemp("mavlink"), extra=["--mavlink", f"udpin:127.0.0.1:{port}"])
    r.mavlink_port = port
    try:
        r.wait_vehicle("x1")
        yield r
    finally:
        r.close()


def connect(rig: GcsRig, signed: bool):
    """A ground tool's link to the endpoint, announced by its heartbeat (QGroundControl's way)."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.mavlink_port}", source_system=255,
                                      source_component=190, dialect="ardupilotmega")
    if signed:
        conn.setup_signing(load_key(rig.home / "gcs-mavlink.key"), sign_outgoing=True)
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return conn


def collect(conn, seconds: float) -> dict[str, list]:
    """Every message from system 1 over ``seconds``, by type, a heartbeat of ours each second."""
    out: dict[str, list] = {}
    end = time.monotonic() + seconds
    beat = 0.0
    while time.monotonic() < end:
        if time.monotonic() > beat:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            beat = time.monotonic() + 1.0
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == 1:
            out.setdefault(m.get_type(), []).append((time.monotonic(), m))
    return out


def command(conn, cmd: int, *params: float, timeout: float = 10.0):
    """COMMAND_LONG to system 1: its final COMMAND_ACK (after any IN_PROGRESS) and the STATUSTEXTs meanwhile."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    # What queued while the test did not read (a REST loop, a sleep) first: a full receive buffer drops the
    # datagrams that come next, and the ACKs come within milliseconds (a land's ACK was lost that way in CI's
    # command, 2026-12-24, its STATUSTEXTs received seconds later).
    end = time.monotonic() + 5.0
    while conn.recv_match(blocking=False) is not None and time.monotonic() < end:
        pass
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    texts = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != 1:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.command == cmd and m.result != M.MAV_RESULT_IN_PROGRESS:
            return m, texts
    raise AssertionError(f"no final COMMAND_ACK for {cmd} within {timeout} s (texts {texts})")


def test_telemetry_comes_at_its_rates_and_agrees_with_the_rest_state(rig):
    conn = connect(rig, signed=False)
    try:
        got = collect(conn, 4.0)
    finally:
        conn.close()
    rates = {k: len(v) / 4.0 for k, v in got.items()}
    print("MAVLink endpoint rates [Hz]:", {k: round(r, 1) for k, r in sorted(rates.items())})
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        assert rates.get(name, 0) >= 8.0, (name, rates)
    for name in ("SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "VFR_HUD"):
        assert rates.get(name, 0) >= 0.7, (name, rates)
    assert rates.get("HEARTBEAT", 0) >= 9.0, rates  # 10 Hz: armed state and mode within 0.1 s
    hb = got["HEARTBEAT"][-1][1]
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the vehicle sits disarmed
    assert got["EXTENDED_SYS_STATE"][-1][1].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    with Client(rig.url, token=rig.viewer) as c:
        st = c.vehicle("x1")["state"]
        tel = c.vehicle("x1")["telemetry"]
    x, y, z = st["position"]
    ned = got["LOCAL_POSITION_NED"][-1][1]
    assert math.dist((ned.x, ned.y, ned.z), (y, x, -z)) <= 0.01, (ned, st["position"])
    glob = got["GLOBAL_POSITION_INT"][-1][1]
    lat0, lon0, alt0 = DEFAULT_ORIGIN
    north = math.radians(glob.lat * 1e-7 - lat0) * EARTH_RADIUS
    east = math.radians(glob.lon * 1e-7 - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    assert math.dist((north, east), (y, x)) <= 0.02 and abs(glob.relative_alt * 1e-3 - z) <= 0.01, (glob, st)
    # Level on the ground, heading as the state's: roll and pitch within 0.5 deg of the state's.
    w, qx, qy, qz = st["q_wxyz"]
    roll = math.atan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch_flu = math.asin(max(-1.0, min(1.0, 2 * (w * qy - qz * qx))))
    att = got["ATTITUDE"][-1][1]
    assert abs(math.degrees(att.roll - roll)) <= 0.5 and abs(math.degrees(att.pitch + pitch_flu)) <= 0.5, (att, st)
    yaw_enu = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    d_yaw = (math.degrees(att.yaw) - (90.0 - math.degrees(yaw_enu)) + 180.0) % 360.0 - 180.0
    assert abs(d_yaw) <= 0.5, (att.yaw, yaw_enu)
    bat = got["BATTERY_STATUS"][-1][1]
    # Two single readings, each with the ESC's voltage noise (sigma 0.02 V, sim/sensors.py): 5 sigma of their
    # difference is 0.14 V (0.05 V failed at 0.0500 once).
    noise = SensorParams().esc_voltage_noise
    assert abs(bat.voltages[0] * 1e-3 - tel["battery_voltage"]) <= 5 * noise * math.sqrt(2), (bat.voltages[0], tel)


def test_an_unsigned_link_is_read_only(rig):
    conn = connect(rig, signed=False)
    try:
        ack, texts = command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED, ack
        assert "read-only" in "".join(texts), texts
        time.sleep(1.0)
        with Client(rig.url, token=rig.viewer) as c:
            assert c.mode("x1") == "disarmed"
        # An unsupported command is answered, not ignored.
        ack, _ = command(conn, M.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED
    finally:
        conn.close()


def test_a_signed_link_arms_takes_off_and_lands_the_vehicle(rig):
    conn = connect(rig, signed=True)
    try:
        with Client(rig.url, token=rig.viewer) as c:
            c.wait_ready("x1", timeout=60)
            ack, texts = command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack.result == M.MAV_RESULT_ACCEPTED, (ack, texts)
            c.wait_mode("x1", "armed", timeout=5)  # the REST status follows at the vehicle's 5 Hz
            ack, texts = command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
            assert ack.result == M.MAV_RESULT_ACCEPTED, (ack, texts)
            c.wait_mode("x1", "hold", timeout=30)
            got = collect(conn, 1.5)
            hb = got["HEARTBEAT"][-1][1]
            assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 3  # PX4's AUTO.LOITER
            assert got["EXTENDED_SYS_STATE"][-1][1].landed_state == M.MAV_LANDED_STATE_IN_AIR
            assert got["LOCAL_POSITION_NED"][-1][1].z < -0.5  # up (NED: z down)
            ack, texts = command(conn, M.MAV_CMD_NAV_LAND)
            assert ack.result == M.MAV_RESULT_ACCEPTED, (ack, texts)
            c.wait_mode("x1", "disarmed", timeout=40)
        # The command went through the gcs as a console of its own: the lease names the tool's address.
        with rig.http(rig.operator) as h:
            holder = h.get("/api/vehicles").json()[0]["controlled_by"]
        assert holder == "mavlink-127.0.0.1", holder
    finally:
        conn.close()


def param(conn, name: str, value: float | None = None, timeout: float = 5.0):
    """PARAM_SET (or PARAM_REQUEST_READ without a value): the PARAM_VALUE that answers, and STATUSTEXTs meanwhile."""
    if value is None:
        conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    else:
        conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    texts = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != 1:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.param_id == name:
            return m, texts
    raise AssertionError(f"no PARAM_VALUE for {name} within {timeout} s (texts {texts})")


def test_parameters_listed_set_within_bounds_and_refused_outside(rig):
    """The controller's and supervisor's parameters as PARAM_VALUEs (MAVProxy's `param show`); PARAM_SET on a
    signed link goes through the gcs's parameter route: in bounds it is applied (REST shows it), out of bounds
    the old value comes back with a STATUSTEXT naming the limit; an unsigned link cannot set one."""
    conn = connect(rig, signed=True)
    try:
        conn.mav.param_request_list_send(1, 1)
        listed = {}
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 1:
                listed[m.param_id] = m.param_value
                if len(listed) == m.param_count:
                    break
        with Client(rig.url, token=rig.viewer) as c:
            rest = c.get("/vehicles/x1/params")
        assert listed["C_KP_XY"] == pytest.approx(rest["controller"]["kp_xy"], rel=1e-6)
        assert listed["S_GCS_TIMEOUT"] == pytest.approx(rest["supervisor"]["gcs_timeout"], rel=1e-6)
        assert len(listed) >= 20, sorted(listed)
        old = listed["S_GCS_TIMEOUT"]
        got, texts = param(conn, "S_GCS_TIMEOUT", 0.8)
        assert got.param_value == pytest.approx(0.8, rel=1e-6), (got, texts)
        with Client(rig.url, token=rig.viewer) as c:
            assert c.get("/vehicles/x1/params")["supervisor"]["gcs_timeout"] == pytest.approx(0.8)
        got, texts = param(conn, "S_GCS_TIMEOUT", 50.0)  # the bound is 10 s
        assert got.param_value == pytest.approx(0.8, rel=1e-6)
        said = "".join(texts)  # one STATUSTEXT in 50-character chunks
        assert "gcs_timeout" in said and "less than or equal to 10" in said, texts
        got, texts = param(conn, "S_GCS_TIMEOUT", old)
        assert got.param_value == pytest.approx(old, rel=1e-6)
    finally:
        conn.close()
    unsigned = connect(rig, signed=False)
    try:
        got, texts = param(unsigned, "S_GCS_TIMEOUT", 2.0)
        assert got.param_value == pytest.approx(old, rel=1e-6) and "read-only" in "".join(texts), (got, texts)
    finally:
        unsigned.close()


def upload_mission(conn, items: list[tuple], timeout: float = 20.0):
    """pymavlink's side of the mission protocol (QGroundControl's): MISSION_COUNT, an item per request, the
    final MISSION_ACK; ``items`` are (frame, command, param2, x, y, z). Returns (the ack, the STATUSTEXTs)."""
    texts = []
    end = time.monotonic() + timeout
    asked, resend = False, 0.0
    while time.monotonic() < end:
        if not asked and time.monotonic() >= resend:  # unanswered: sent again, as QGroundControl does
            conn.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
            resend = time.monotonic() + 2.0
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"],
                            blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != 1:
            continue
        asked = asked or m.get_type() != "STATUSTEXT"
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_type() == "MISSION_ACK":
            return m, "".join(texts)
        else:
            frame, command, p2, x, y, z = items[m.seq]
            conn.mav.mission_item_int_send(1, 1, m.seq, frame, command, 0, 1, 0, p2, 0, 0, x, y, z,
                                           M.MAV_MISSION_TYPE_MISSION)
    raise AssertionError(f"no MISSION_ACK within {timeout} s ({texts})")


def test_a_mission_of_six_waypoints_becomes_a_trajectory_that_flies_within_10_cm(rig):
    """A QGroundControl-style mission (global frame, altitudes relative to home) uploaded with the mission
    protocol on a signed link: planned by the gcs from where the vehicle holds, started with MISSION_START,
    flown within 10 cm; an infeasible one (a waypoint outside the geofence) is refused with the violation named,
    and a download returns the accepted mission."""
    lat0, lon0, _ = DEFAULT_ORIGIN

    def wp(east: float, north: float, up: float):
        lat = lat0 + math.degrees(north / EARTH_RADIUS)
        lon = lon0 + math.degrees(east / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        return (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0.0, int(round(lat * 1e7)),
                int(round(lon * 1e7)), up)

    conn = connect(rig, signed=True)
    try:
        with Client(rig.url, token=rig.viewer) as c:
            c.wait_ready("x1", timeout=60)
            assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == M.MAV_RESULT_ACCEPTED
            assert command(conn, M.MAV_CMD_NAV_TAKEOFF)[0].result == M.MAV_RESULT_ACCEPTED
            c.wait_mode("x1", "hold", timeout=30)
            x0, y0, _ = c.vehicle("x1")["state"]["position"]
            far = [wp(x0 + 1.0, y0, 1.2), wp(x0 + 40.0, y0, 1.2)]  # 40 m east: out of the +-10 m hall
            ack, said = upload_mission(conn, far)
            assert ack.type == M.MAV_MISSION_INVALID and "geofence" in said.lower(), (ack, said)
            speed = (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1.5, 0, 0, 0.0)
            loop = [speed] + [wp(x0 + dx, y0 + dy, 1.2) for dx, dy in
                              ((1.0, 0.0), (1.0, 1.0), (0.0, 1.5), (-1.0, 1.0), (-1.0, 0.0), (0.0, 0.0))]
            ack, said = upload_mission(conn, loop)
            assert ack.type == M.MAV_MISSION_ACCEPTED, (ack, said)
            assert "mission planned: 7 waypoints" in said, said
            conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
            count = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=3)
            assert count is not None and count.count == len(loop)
            assert command(conn, M.MAV_CMD_MISSION_START)[0].result == M.MAV_RESULT_ACCEPTED
            errors, t_end = [], time.monotonic() + 60
            while time.monotonic() < t_end:
                v = c.vehicle("x1")
                if v["mode"] == "tracking":
                    errors.append(v["state"]["position_error"])
                elif errors:
                    break
                time.sleep(0.05)
            assert c.mode("x1") == "hold"
            print(f"mission of 6 waypoints: {len(errors)} samples tracking, worst {100 * max(errors):.1f} cm")
            assert len(errors) > 50 and max(errors) <= 0.10, (len(errors), max(errors))
            assert command(conn, M.MAV_CMD_NAV_LAND)[0].result == M.MAV_RESULT_ACCEPTED
            c.wait_mode("x1", "disarmed", timeout=40)
    finally:
        conn.close()
