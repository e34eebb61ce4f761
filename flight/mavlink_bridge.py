"""MAVLink 2 between the flight process and the flight controller (real or the simulator's emulator).

The contract (docs/fc-contract.md): FC -> flight HEARTBEAT 1 Hz, HIGHRES_IMU at the inner-loop rate,
ESC_TELEMETRY_1_TO_4 (ardupilotmega dialect), BATTERY_STATUS 10 Hz, COMMAND_ACK; flight -> FC
SET_ACTUATOR_CONTROL_TARGET (controls[0..3] = normalised motor commands 1..4), HEARTBEAT, COMMAND_LONG
MAV_CMD_COMPONENT_ARM_DISARM. The FC stops the motors when no motor command arrived for 100 ms.

Frames are converted here and only here: MAVLink's body FRD and world NED <-> xwing's FLU and ENU.
:class:`MavCodec` is pure (bytes in, typed messages out, never raises on input), with MAVLink 2 signing
optional on both ends; :class:`UdpLink` is the socket edge.
"""

from __future__ import annotations

import hashlib
import math
import os
import socket
import time
from dataclasses import dataclass
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

FC_SYSTEM_ID = 1
FC_COMPONENT_ID = 1
FLIGHT_SYSTEM_ID = 1
FLIGHT_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
ARM_COMMAND = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


# ---- frames (the one place they are converted) --------------------------------------------------------
def frd_to_flu(v):
    """Body FRD (MAVLink) -> body FLU (xwing)."""
    return (v[0], -v[1], -v[2])


def flu_to_frd(v):
    return (v[0], -v[1], -v[2])


def ned_to_enu(v):
    """World NED (MAVLink) -> world ENU (xwing)."""
    return (v[1], v[0], -v[2])


def enu_to_ned(v):
    return (v[1], v[0], -v[2])


# ---- decoded messages -----------------------------------------------------------------------------------
class ImuMsg(NamedTuple):
    t: float
    """FC time [s]."""
    accel: tuple[float, float, float]
    """Specific force, body FLU [m/s^2]."""
    gyro: tuple[float, float, float]
    """Rates, body FLU [rad/s]."""


class EscMsg(NamedTuple):
    rpm: tuple[float, float, float, float]
    voltage: float
    """Battery voltage (mean of the ESCs') [V]."""
    current: float
    """Total current [A]."""


class BatteryMsg(NamedTuple):
    voltage: float
    current: float
    remaining: float
    """State of charge [0..1] (nan when the FC does not know)."""


class HeartbeatMsg(NamedTuple):
    armed: bool
    system_id: int
    component_id: int


class AckMsg(NamedTuple):
    command: int
    accepted: bool
    result: int


class MotorCmdMsg(NamedTuple):
    t: float
    controls: tuple[float, float, float, float]


class ArmCmdMsg(NamedTuple):
    arm: bool
    force: bool


@dataclass
class LinkStats:
    received: int = 0
    bad: int = 0
    """Bytes that did not decode (CRC, length, garbage)."""
    unsigned_dropped: int = 0
    badsig_dropped: int = 0
    ignored: int = 0
    """Valid MAVLink of a kind this contract does not use."""


def load_signing_key(path: str | None = None, env: str = "XWING_MAVLINK_KEY") -> bytes | None:
    """The 32-byte signing key from a file (hex or raw) or the environment (hex); never logged."""
    text = None
    if path:
        with open(path, "rb") as fh:
            raw = fh.read().strip()
        if len(raw) == 32:
            return raw
        text = raw.decode("ascii", "replace")
    elif os.environ.get(env):
        text = os.environ[env]
    if text is None:
        return None
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError("signing key: expected 32 raw bytes or 64 hex digits") from None
    if len(key) != 32:
        raise ValueError(f"signing key: expected 32 bytes (got {len(key)})")
    return key


class _CheckedMAVLink(mavlink.MAVLink):
    """pymavlink's parser with the signature verified BEFORE the stream's replay timestamp is advanced.

    pymavlink advances the timestamp first, so one forged packet with a future timestamp would make every
    genuine packet after it look like a replay (a denial of service by anyone on the link).
    """

    def check_signature(self, msgbuf, srcSystem, srcComponent):  # noqa: N803 - pymavlink's signature
        sg = self.signing
        digest = hashlib.sha256(sg.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            return False
        stamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        key = (msgbuf[-13], srcSystem, srcComponent)
        last = sg.stream_timestamps.get(key)
        if last is not None and stamp <= last:
            return False  # replayed or reordered
        if last is None and stamp + 6000 * 1000 < sg.timestamp:
            return False  # a new stream more than a minute in the past
        sg.stream_timestamps[key] = stamp
        sg.timestamp = max(sg.timestamp, stamp)
        return True


class MavCodec:
    """Encode and decode the contract's messages; ``feed`` never raises on any input."""

    def __init__(self, system_id: int, component_id: int, signing_key: bytes | None = None,
                 sign_outgoing: bool = True, accept_unsigned: bool = False, link_id: int = 0):
        self.mav = _CheckedMAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = LinkStats()
        self.signed = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("signing key must be 32 bytes")
            s = self.mav.signing
            s.secret_key = signing_key
            s.link_id = link_id
            s.sign_outgoing = sign_outgoing
            s.timestamp = int((time.time() - 1420070400) * 100000)  # 10 us since 2015-01-01
            s.allow_unsigned_callback = (lambda mav, msgid: True) if accept_unsigned else (lambda mav, msgid: False)

    # ---- encode -----------------------------------------------------------------------------------
    def _pack(self, msg) -> bytes:
        return msg.pack(self.mav)

    def heartbeat(self, armed: bool, onboard: bool = True) -> bytes:
        base = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        kind = mavlink.MAV_TYPE_ONBOARD_CONTROLLER if onboard else mavlink.MAV_TYPE_QUADROTOR
        return self._pack(mavlink.MAVLink_heartbeat_message(kind, mavlink.MAV_AUTOPILOT_GENERIC, base, 0,
                                                            mavlink.MAV_STATE_ACTIVE, 3))

    def imu(self, t: float, accel_flu, gyro_flu) -> bytes:
        a = flu_to_frd(accel_flu)
        g = flu_to_frd(gyro_flu)
        return self._pack(mavlink.MAVLink_highres_imu_message(
            int(t * 1e6), a[0], a[1], a[2], g[0], g[1], g[2], 0, 0, 0, 0, 0, 0, 0, 0b111111, 0))

    def esc(self, rpm, voltage: float, current: float) -> bytes:
        v = int(min(max(voltage, 0.0), 655.0) * 100)
        c = int(min(max(current / 4.0, 0.0), 655.0) * 100)
        r = [int(min(max(x, 0.0), 65535.0)) for x in rpm]
        return self._pack(mavlink.MAVLink_esc_telemetry_1_to_4_message([0] * 4, [v] * 4, [c] * 4, [0] * 4, r, [0] * 4))

    def battery(self, voltage: float, current: float, remaining: float) -> bytes:
        mv = int(min(max(voltage, 0.0), 65.0) * 1000)
        return self._pack(mavlink.MAVLink_battery_status_message(
            0, 0, 0, 0, [mv] + [65535] * 9, int(current * 100), -1, -1,
            int(max(0.0, min(1.0, remaining)) * 100) if math.isfinite(remaining) else -1, 0, 0, [0] * 4, 0, 0))

    def ack(self, command: int, accepted: bool) -> bytes:
        result = mavlink.MAV_RESULT_ACCEPTED if accepted else mavlink.MAV_RESULT_DENIED
        return self._pack(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))

    def motors(self, t: float, controls) -> bytes:
        """SET_ACTUATOR_CONTROL_TARGET with controls[0..3] = motor commands 1..4 in [0, 1]; refuses non-finite."""
        c = [float(x) for x in controls]
        if len(c) != 4 or not all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in c):
            raise ValueError(f"motor commands must be four finite numbers in [0, 1] (got {controls!r})")
        return self._pack(mavlink.MAVLink_set_actuator_control_target_message(
            int(t * 1e6), 0, FC_SYSTEM_ID, FC_COMPONENT_ID, c + [0.0] * 4))

    def arm(self, arm: bool, force: bool = False) -> bytes:
        return self._pack(mavlink.MAVLink_command_long_message(
            FC_SYSTEM_ID, FC_COMPONENT_ID, ARM_COMMAND, 0, 1.0 if arm else 0.0, 21196.0 if force else 0.0,
            0, 0, 0, 0, 0))

    # ---- decode -----------------------------------------------------------------------------------
    def feed(self, data: bytes) -> list:
        """Decode bytes into contract messages; bad bytes and foreign messages are counted, not raised."""
        out = []
        s = self.mav.signing
        before_bad, before_reject = s.badsig_count, s.reject_count
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - input from a wire: never let it crash the reader
            self.stats.bad += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            msgs = []
        # pymavlink counts every refused packet in reject_count; signed-but-refused ones also in badsig_count.
        badsig = s.badsig_count - before_bad
        self.stats.badsig_dropped += badsig
        self.stats.unsigned_dropped += (s.reject_count - before_reject) - badsig
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                if getattr(m, "reason", "") != "Invalid signature":
                    self.stats.bad += 1
                continue
            self.stats.received += 1
            try:
                msg = self._decode(kind, m)
            except Exception:  # noqa: BLE001
                self.stats.bad += 1
                continue
            if msg is None:
                self.stats.ignored += 1
            else:
                out.append(msg)
        return out

    @staticmethod
    def _decode(kind: str, m):
        if kind == "HIGHRES_IMU":
            vals = (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro)
            if not all(math.isfinite(v) for v in vals):
                raise ValueError("non-finite IMU")
            return ImuMsg(m.time_usec * 1e-6, frd_to_flu(vals[:3]), frd_to_flu(vals[3:]))
        if kind == "ESC_TELEMETRY_1_TO_4":
            return EscMsg(tuple(float(r) for r in m.rpm), sum(m.voltage) / 400.0, sum(m.current) / 100.0)
        if kind == "BATTERY_STATUS":
            rem = m.battery_remaining / 100.0 if m.battery_remaining >= 0 else math.nan
            return BatteryMsg(m.voltages[0] / 1000.0, m.current_battery / 100.0, rem)
        if kind == "HEARTBEAT":
            return HeartbeatMsg(bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), m.get_srcSystem(),
                                m.get_srcComponent())
        if kind == "COMMAND_ACK":
            return AckMsg(m.command, m.result == mavlink.MAV_RESULT_ACCEPTED, m.result)
        if kind == "SET_ACTUATOR_CONTROL_TARGET":
            c = tuple(float(x) for x in m.controls[:4])
            return MotorCmdMsg(m.time_usec * 1e-6, c)
        if kind == "COMMAND_LONG" and m.command == ARM_COMMAND:
            return ArmCmdMsg(m.param1 > 0.5, abs(m.param2 - 21196.0) < 0.5)
        return None


class SerialLink:
    """A serial port (``serial:DEVICE:BAUD``), raw 8N1 through termios: the FC's UART on the vehicle."""

    BAUDS = {9600: "B9600", 57600: "B57600", 115200: "B115200", 230400: "B230400", 460800: "B460800",
             500000: "B500000", 921600: "B921600", 1000000: "B1000000", 1500000: "B1500000", 2000000: "B2000000"}

    def __init__(self, device: str, baud: int):
        import termios
        import tty

        if baud not in self.BAUDS or not hasattr(termios, self.BAUDS[baud]):
            raise ValueError(f"serial: unsupported baud rate {baud} (use one of {sorted(self.BAUDS)})")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            raise ValueError(f"serial: cannot open {device}: {err.strerror}") from None
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        speed = getattr(termios, self.BAUDS[baud])
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        self.sock = self  # select() works on the object through fileno()
        self.peer = device

    @staticmethod
    def parse(url: str) -> tuple[str, int]:
        """'serial:DEVICE:BAUD' -> (device, baud)."""
        parts = url.split(":")
        if len(parts) != 3 or parts[0] != "serial":
            raise ValueError(f"link '{url}': expected serial:DEVICE:BAUD")
        try:
            return parts[1], int(parts[2])
        except ValueError:
            raise ValueError(f"link '{url}': baud '{parts[2]}' is not a number") from None

    def send(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except (BlockingIOError, OSError):
            pass  # a full UART buffer drops the packet: the next tick sends a fresh one

    def recv_all(self, max_packets: int = 64) -> list[bytes]:
        out = []
        for _ in range(max_packets):
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            out.append(data)
        return out

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def open_link(url: str):
    """The FC link for ``udp:HOST:PORT`` (sending to the FC there) or ``serial:DEVICE:BAUD``."""
    if url.startswith("serial:"):
        return SerialLink(*SerialLink.parse(url))
    host, port = UdpLink.parse(url)
    try:  # once here, not by sendto on every packet (a DNS round trip each time in a container network)
        addr = socket.gethostbyname(host)
    except OSError as err:
        raise ValueError(f"link '{url}': cannot resolve host '{host}' ({err})") from None
    return UdpLink(("0.0.0.0", 0), peer=(addr, port))


class UdpLink:
    """A UDP endpoint: ``udp:HOST:PORT`` to listen on, sending to the last peer heard (or a given one)."""

    def __init__(self, bind: tuple[str, int], peer: tuple[str, int] | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.peer = peer

    @staticmethod
    def parse(url: str) -> tuple[str, int]:
        """'udp:HOST:PORT' -> (host, port); a clear error otherwise."""
        parts = url.split(":")
        if len(parts) != 3 or parts[0] != "udp":
            raise ValueError(f"link '{url}': expected udp:HOST:PORT")
        try:
            port = int(parts[2])
        except ValueError:
            raise ValueError(f"link '{url}': port '{parts[2]}' is not a number") from None
        if not (1 <= port <= 65535):
            raise ValueError(f"link '{url}': port {port} outside 1..65535")
        return parts[1], port

    def send(self, data: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(data, self.peer)
            except OSError:
                pass

    def recv_all(self, max_packets: int = 256) -> list[bytes]:
        out = []
        for _ in range(max_packets):
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self.peer is None:
                self.peer = addr
            out.append(data)
        return out

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
