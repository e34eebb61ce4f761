"""The FC emulator against docs/fc-contract.md, spoken to and read by pymavlink (a third party's encoder and
parser, not our codec): every COMMAND_LONG answered with a COMMAND_ACK and the right result, REQUEST_MESSAGE
and SET_MESSAGE_INTERVAL honoured for its streams, and the document's FC -> flight table walked against what
the emulator sends over two seconds of plant time."""

from __future__ import annotations

import os
import re
from collections import Counter
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flight.mavlink_bridge import FC_COMPONENT_ID, FC_SYSTEM_ID, MavCodec  # noqa: E402
from sim.fc_emulator import FcEmulator  # noqa: E402
from sim.plant import Plant, PlantConfig  # noqa: E402
from sim.sensors import SensorParams  # noqa: E402

DOC = Path(__file__).resolve().parents[2] / "docs" / "fc-contract.md"
M = mavlink

COMMON = [
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), M.MAV_RESULT_ACCEPTED),
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (0,), M.MAV_RESULT_ACCEPTED),
    (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HIGHRES_IMU,), M.MAV_RESULT_ACCEPTED),
    (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_BATTERY_STATUS, 200_000), M.MAV_RESULT_ACCEPTED),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, 100_000), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_HIGHRES_IMU, 10), M.MAV_RESULT_DENIED),  # 100 kHz
    (M.MAV_CMD_DO_SET_MODE, (1, 4), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.5), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_NAV_LAND, (), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_PREFLIGHT_CALIBRATION, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_PREFLIGHT_STORAGE, (0,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_GET_HOME_POSITION, (), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_DO_SET_HOME, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_DO_MOTOR_TEST, (1, 0, 10, 2), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_DO_SET_SERVO, (1, 1500), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_DO_FLIGHTTERMINATION, (1,), M.MAV_RESULT_UNSUPPORTED),
    (M.MAV_CMD_DO_CHANGE_SPEED, (1, 2), M.MAV_RESULT_UNSUPPORTED),
]
"""(command, params, the result the contract gives): what QGroundControl, MAVProxy and MAVSDK send first."""


class Ground:
    """pymavlink as the flight process's side of the link: it packs the commands and parses what comes back."""

    def __init__(self):
        self.tx = mavlink.MAVLink(None, srcSystem=FC_SYSTEM_ID, srcComponent=191)
        self.rx = mavlink.MAVLink(None)

    def command(self, cmd: int, params) -> bytes:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self.tx.command_long_encode(FC_SYSTEM_ID, FC_COMPONENT_ID, cmd, 0, *p).pack(self.tx)

    def parse(self, data: bytes) -> list:
        return self.rx.parse_buffer(data) or []


@pytest.fixture
def fc(naca):
    plant = Plant(naca, PlantConfig(sensors=SensorParams(noise=False)))
    return FcEmulator(MavCodec(FC_SYSTEM_ID, FC_COMPONENT_ID, None)), plant


def run(fc_plant, seconds: float, wall0: float = 1000.0) -> Counter:
    """Step the plant disarmed for ``seconds`` [plant time], the heartbeat on a wall clock running with it:
    what the FC sent, by message name (parsed by pymavlink)."""
    fc, plant = fc_plant
    ground = Ground()
    sent: Counter = Counter()
    t0 = plant.t
    while plant.t < t0 + seconds - 1e-9:
        hb = fc.heartbeat(wall0 + plant.t - t0)
        out = [hb] if hb else []
        plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
        out += fc.sample(plant, plant.t)
        for data in out:
            sent.update(m.get_type() for m in ground.parse(data))
    return sent


def test_every_common_command_long_gets_a_command_ack_with_its_result(fc):
    emulator, _ = fc
    ground = Ground()
    assert len(COMMON) >= 20
    for cmd, params, result in COMMON:
        replies = [m for data in emulator.receive(ground.command(cmd, params), 0.0) for m in ground.parse(data)]
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd and acks[0].result == result, (cmd, params, replies)
    assert emulator.codec.stats.bad == 0


def test_request_message_sends_the_message_at_the_next_sample(fc):
    emulator, plant = fc
    ground = Ground()
    run(fc, 0.05)  # the first battery status is sent at t = 0; the next is due at 0.1 s
    emulator.receive(ground.command(M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_BATTERY_STATUS,)), plant.t)
    assert run(fc, 0.001)["BATTERY_STATUS"] == 1
    assert run(fc, 0.02)["BATTERY_STATUS"] == 0  # and the 10 Hz stream goes on as before


def test_set_message_interval_sets_stops_and_restores_a_stream(fc):
    emulator, plant = fc
    ground = Ground()

    def interval(msg_id: int, us: float) -> int:
        replies = emulator.receive(ground.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, us)), plant.t)
        return next(m.result for d in replies for m in ground.parse(d) if m.get_type() == "COMMAND_ACK")

    bat = M.MAVLINK_MSG_ID_BATTERY_STATUS
    assert interval(bat, 50_000) == M.MAV_RESULT_ACCEPTED
    run(fc, 0.1)
    assert run(fc, 1.0)["BATTERY_STATUS"] == 20
    assert interval(bat, -1) == M.MAV_RESULT_ACCEPTED  # off
    assert run(fc, 1.0)["BATTERY_STATUS"] == 0
    assert interval(bat, 0) == M.MAV_RESULT_ACCEPTED  # the default
    run(fc, 0.2)
    assert run(fc, 1.0)["BATTERY_STATUS"] == 10
    imu = M.MAVLINK_MSG_ID_HIGHRES_IMU
    assert interval(imu, 4_000) == M.MAV_RESULT_ACCEPTED  # 250 Hz
    assert run(fc, 1.0)["HIGHRES_IMU"] == pytest.approx(250, abs=1)
    for bad in (float("nan"), -2.0, -0.5, 999.0, 61e6):
        assert interval(imu, bad) == M.MAV_RESULT_DENIED, bad
    assert interval(M.MAVLINK_MSG_ID_HEARTBEAT, -1) == M.MAV_RESULT_DENIED  # the link's liveness stays on
    assert run(fc, 1.0)["HIGHRES_IMU"] == pytest.approx(250, abs=1)  # the refusals changed nothing


def documented_rates() -> dict[str, float | None]:
    """The FC -> flight table of docs/fc-contract.md: each message and its first "N Hz" (None: no rate, e.g.
    COMMAND_ACK on every COMMAND_LONG)."""
    text = DOC.read_text()
    table = text.split("## FC -> flight", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in table.splitlines():
        m = re.match(r"\| `([A-Z0-9_]+)` \| ([^|]*) \|", line)
        if m:
            hz = re.search(r"(\d+(?:\.\d+)?) Hz", m.group(2))
            rows[m.group(1)] = float(hz.group(1)) if hz else None
    return rows


def test_the_documented_fc_to_flight_table_is_what_the_emulator_sends(fc):
    """Every message the table lists at a rate is sent at that rate (within 0.5 % or one message over 2 s; the
    first ESC sample comes a step late), and the
    emulator sends nothing the table does not list."""
    rows = documented_rates()
    assert {"HEARTBEAT", "HIGHRES_IMU", "ESC_TELEMETRY_1_TO_4", "BATTERY_STATUS", "COMMAND_ACK"} <= set(rows), rows
    sent = run(fc, 2.0)
    assert set(sent) <= set(rows), set(sent) - set(rows)
    for name, hz in rows.items():
        if hz is not None:
            assert sent[name] == pytest.approx(2.0 * hz, rel=0.005, abs=1), (name, hz, sent[name])
    assert rows["COMMAND_ACK"] is None  # answered per command: tested above
