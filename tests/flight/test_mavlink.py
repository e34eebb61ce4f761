"""MAVLink bridge: the contract's messages round-trip, frames convert once, signing drops what it must,
and no input crashes the reader."""

import math
import os
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.mavlink_bridge import (
    AckMsg,
    ArmCmdMsg,
    BatteryMsg,
    EscMsg,
    HeartbeatMsg,
    ImuMsg,
    MavCodec,
    MotorCmdMsg,
    UdpLink,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
)


def test_frames_convert_and_invert():
    v = (1.0, 2.0, 3.0)
    assert frd_to_flu(v) == (1.0, -2.0, -3.0) and flu_to_frd(frd_to_flu(v)) == v
    assert enu_to_ned(v) == (2.0, 1.0, -3.0) and ned_to_enu(enu_to_ned(v)) == v


def test_contract_messages_round_trip():
    fc, fl = MavCodec(1, 1), MavCodec(1, 191)
    data = (fc.imu(1.5, (0.1, 0.2, 9.81), (0.01, -0.02, 0.03)) + fc.esc((12000, 12100, 12200, 12300), 24.1, 20.0)
            + fc.battery(24.1, 20.0, 0.9) + fc.heartbeat(True, onboard=False) + fc.ack(400, False))
    imu, esc, bat, hb, ack = fl.feed(data)
    assert isinstance(imu, ImuMsg) and imu.t == 1.5
    assert imu.accel == pytest.approx((0.1, 0.2, 9.81), abs=1e-6)  # FLU in, FRD on the wire, FLU out
    assert imu.gyro == pytest.approx((0.01, -0.02, 0.03), abs=1e-7)
    assert isinstance(esc, EscMsg) and esc.rpm == (12000, 12100, 12200, 12300)
    assert esc.voltage == pytest.approx(24.1, abs=0.01) and esc.current == pytest.approx(20.0, abs=0.04)
    assert isinstance(bat, BatteryMsg) and bat.remaining == pytest.approx(0.9)
    assert isinstance(hb, HeartbeatMsg) and hb.armed
    assert isinstance(ack, AckMsg) and not ack.accepted and ack.command == 400
    cmd, arm = fc.feed(fl.motors(2.0, (0.1, 0.2, 0.3, 0.4)) + fl.arm(True))
    assert isinstance(cmd, MotorCmdMsg) and cmd.controls == pytest.approx((0.1, 0.2, 0.3, 0.4), abs=1e-7)
    assert isinstance(arm, ArmCmdMsg) and arm.arm and not arm.force
    assert fl.stats.bad == 0 and fc.stats.received == 2


@pytest.mark.parametrize("bad", [(float("nan"), 0, 0, 0), (0, 0, 1.5, 0), (0, -0.1, 0, 0), (0, 0, 0)])
def test_non_finite_or_out_of_range_motor_commands_never_leave(bad):
    with pytest.raises(ValueError, match="four finite numbers in"):
        MavCodec(1, 191).motors(0.0, bad)


def test_signing_drops_and_counts_unsigned_and_wrongly_signed():
    key = os.urandom(32)
    fc, fl = MavCodec(1, 1, key), MavCodec(1, 191, key)
    stranger, unsigned = MavCodec(1, 1, os.urandom(32)), MavCodec(1, 1)
    assert len(fl.feed(fc.imu(1.0, (0, 0, 9.8), (0, 0, 0)))) == 1
    assert fl.feed(unsigned.imu(1.0, (0, 0, 9.8), (0, 0, 0))) == []
    assert fl.feed(stranger.imu(1.0, (0, 0, 9.8), (0, 0, 0))) == []
    assert fl.stats.unsigned_dropped == 1 and fl.stats.badsig_dropped == 1
    assert len(fl.feed(fc.imu(2.0, (0, 0, 9.8), (0, 0, 0)))) == 1  # and it still decodes the good ones
    # A forged packet (wrong key) with a far-future timestamp must not block the genuine stream.
    stranger.signing.timestamp += 10**12
    assert fl.feed(stranger.imu(3.0, (0, 0, 9.8), (0, 0, 0))) == []
    assert len(fl.feed(fc.imu(3.0, (0, 0, 9.8), (0, 0, 0)))) == 1
    # A replayed genuine packet is refused.
    pkt = fc.imu(4.0, (0, 0, 9.8), (0, 0, 0))
    assert len(fl.feed(pkt)) == 1 and fl.feed(pkt) == []


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=600))
def test_random_bytes_never_crash_the_reader_and_it_keeps_decoding(junk):
    fc, fl = MavCodec(1, 1), MavCodec(1, 191)
    fl.feed(junk)
    # Good packets after the junk: a stray start byte can announce up to 280 bytes, so the parser may
    # swallow the next few packets while it resynchronises; after that every packet decodes.
    got = []
    for i in range(12):
        got += fl.feed(fc.imu(float(i), (0.0, 0.0, 9.81), (0.0, 0.0, 0.0)))
    assert [m.t for m in got if isinstance(m, ImuMsg)][-7:] == [5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0]


def test_udp_link_real_sockets_on_loopback():
    a = UdpLink(("127.0.0.1", 0))
    b = UdpLink(("127.0.0.1", 0), peer=a.sock.getsockname())
    fc, fl = MavCodec(1, 1), MavCodec(1, 191)
    b.send(fc.imu(0.5, (0, 0, 9.81), (0, 0, 0)))
    deadline = time.monotonic() + 1.0
    got = []
    while not got and time.monotonic() < deadline:
        for pkt in a.recv_all():
            got += fl.feed(pkt)
    assert got and got[0].t == 0.5
    assert a.peer == b.sock.getsockname()  # learnt the peer from the first packet
    a.close()
    b.close()
    with pytest.raises(ValueError, match="expected udp:HOST:PORT"):
        UdpLink.parse("tcp:1.2.3.4:5")
    with pytest.raises(ValueError, match="outside 1..65535"):
        UdpLink.parse("udp:127.0.0.1:70000")
    assert socket is not None


def test_serial_link_on_a_real_pty():
    from flight.mavlink_bridge import SerialLink, open_link

    master, slave = os.openpty()
    name = os.ttyname(slave)
    link = open_link(f"serial:{name}:921600")
    assert isinstance(link, SerialLink)
    fc, fl = MavCodec(1, 1), MavCodec(1, 191)
    os.write(master, fc.imu(0.25, (0.0, 0.0, 9.81), (0.1, 0.0, 0.0)))
    got = []
    deadline = time.monotonic() + 1.0
    while not got and time.monotonic() < deadline:
        for chunk in link.recv_all():
            got += fl.feed(chunk)
    assert got and got[0].t == 0.25 and got[0].gyro[0] == pytest.approx(0.1)
    link.send(fl.motors(0.3, (0.1, 0.2, 0.3, 0.4)))
    time.sleep(0.05)
    cmds = fc.feed(os.read(master, 4096))
    assert isinstance(cmds[0], MotorCmdMsg) and cmds[0].controls == pytest.approx((0.1, 0.2, 0.3, 0.4), abs=1e-6)
    link.close()
    os.close(master)
    os.close(slave)
    with pytest.raises(ValueError, match="unsupported baud rate 12345"):
        SerialLink(name, 12345)
    with pytest.raises(ValueError, match="cannot open /nonexistent"):
        SerialLink("/nonexistent", 115200)
    with pytest.raises(ValueError, match="expected serial:DEVICE:BAUD"):
        SerialLink.parse("serial:/dev/ttyS0")


def _pymavlink(key: bytes | None = None, sysid: int = 1, compid: int = 1):
    """pymavlink's own parser/packer: the reference the lean framing is checked against."""
    from flight.mavlink_wire import mavlink

    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100000)
        mav.signing.allow_unsigned_callback = lambda m, i: False
    return mav


@pytest.mark.parametrize("signed", [False, True])
def test_every_contract_message_is_read_by_pymavlink_with_the_same_values(signed):
    key = os.urandom(32) if signed else None
    fc, fl = MavCodec(1, 1, key), MavCodec(1, 191, key)
    mav = _pymavlink(key)
    data = (fc.imu(1.5, (0.1, 0.2, 9.81), (0.01, -0.02, 0.03)) + fc.esc((12000, 12100, 12200, 12300), 24.1, 20.0)
            + fc.battery(24.1, 20.0, 0.9) + fc.heartbeat(True, onboard=False) + fc.ack(400, False)
            + fl.motors(2.0, (0.1, 0.2, 0.3, 0.4)) + fl.arm(True) + fl.heartbeat(False))
    msgs = mav.parse_buffer(data)
    assert [m.get_type() for m in msgs] == ["HIGHRES_IMU", "ESC_TELEMETRY_1_TO_4", "BATTERY_STATUS", "HEARTBEAT",
                                            "COMMAND_ACK", "SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG", "HEARTBEAT"]
    imu, esc, bat, hb, ack, act, cmd, hb2 = msgs
    assert imu.time_usec == 1500000 and (imu.xacc, imu.yacc, imu.zacc) == pytest.approx((0.1, -0.2, -9.81))
    assert (imu.xgyro, imu.ygyro, imu.zgyro) == pytest.approx((0.01, 0.02, -0.03))
    assert list(esc.rpm) == [12000, 12100, 12200, 12300] and list(esc.voltage) == [2410] * 4
    assert bat.voltages[0] == 24100 and bat.current_battery == 2000 and bat.battery_remaining == 90
    assert hb.base_mode & 128 and hb.get_srcComponent() == 1 and hb2.get_srcComponent() == 191
    assert ack.command == 400 and ack.result == 2  # MAV_RESULT_DENIED
    assert list(act.controls[:4]) == pytest.approx([0.1, 0.2, 0.3, 0.4]) and act.time_usec == 2000000
    assert cmd.command == 400 and cmd.param1 == 1.0
    assert all(m.get_signed() == signed for m in msgs)


@pytest.mark.parametrize("signed", [False, True])
def test_what_pymavlink_packs_decodes_here(signed):
    from flight.mavlink_wire import mavlink

    key = os.urandom(32) if signed else None
    mav = _pymavlink(key)
    data = (mavlink.MAVLink_highres_imu_message(2500000, 0.5, -0.25, -9.8, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0, 0,
                                                0b111111, 0).pack(mav)
            + mavlink.MAVLink_esc_telemetry_1_to_4_message([0] * 4, [2400] * 4, [500] * 4, [0] * 4,
                                                           [1000, 2000, 3000, 4000], [0] * 4).pack(mav)
            + mavlink.MAVLink_heartbeat_message(2, 0, 128, 0, 4, 3).pack(mav)
            + mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))  # not in the contract
    fl = MavCodec(1, 191, key)
    imu, esc, hb = fl.feed(data)
    assert imu.t == 2.5 and imu.accel == pytest.approx((0.5, 0.25, 9.8))
    assert imu.gyro == pytest.approx((0.1, -0.2, -0.3))
    assert esc.rpm == (1000, 2000, 3000, 4000)
    assert esc.voltage == pytest.approx(24.0) and esc.current == pytest.approx(20)
    assert hb.armed
    assert fl.stats.received == 3 and fl.stats.ignored == 1 and fl.stats.bad == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e40, 1e40)),
                min_size=12, max_size=12))
def test_extreme_and_non_finite_values_pack_clamped_into_every_message(x):
    """No state of the plant or the estimator, however wild, makes a pack raise (the sim once crashed packing
    an unclamped current into BATTERY_STATUS); what arrives is finite and within the field's type."""
    fc, fl = MavCodec(1, 1), MavCodec(1, 191)
    data = (fc.imu(x[0], x[1:4], x[4:7]) + fc.esc(x[7:11], x[11], x[0]) + fc.battery(x[1], x[2], x[3])
            + fc.ack(400, True) + fc.heartbeat(True))
    msgs = fl.feed(data)
    assert len(msgs) == 5 and fl.stats.bad == 0
    imu, esc, bat = msgs[:3]
    assert all(math.isfinite(v) for v in (*imu.accel, *imu.gyro, imu.t, *esc.rpm, esc.voltage, esc.current,
                                          bat.voltage, bat.current))
    assert 0.0 <= esc.voltage <= 655.0 and 0.0 <= bat.voltage <= 65.0

