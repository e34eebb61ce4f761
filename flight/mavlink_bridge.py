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

import math
import os
import socket
import time
from typing import NamedTuple

from flight.mavlink_wire import DecodeCounts, Decoder, Encoder, Frame, Signing, mavlink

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
    failsafe: bool = False
    """system_status CRITICAL or EMERGENCY: the FC flies its own failsafe (PX4's convention)."""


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


class CommandMsg(NamedTuple):
    """Any other COMMAND_LONG: the FC answers each with a COMMAND_ACK (docs/fc-contract.md)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]


LinkStats = DecodeCounts
"""What a codec's decoder counted: received, bad, unsigned_dropped, badsig_dropped, ignored."""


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


def _clamp(x: float, lo: float, hi: float) -> float:
    """``x`` within [lo, hi]; NaN is ``lo`` (nothing non-finite or out of range is packed)."""
    return lo if not x >= lo else hi if x > hi else x  # NaN fails every comparison


def _finite(x: float) -> float:
    """A float32 field's value: finite and within float32's range (NaN sends 0, +-inf the range's end)."""
    if -3.0e38 < x < 3.0e38:
        return x
    return 0.0 if x != x else (3.0e38 if x > 0 else -3.0e38)


def _us(t: float) -> int:
    """A uint64 microsecond stamp from seconds (clamped to the type)."""
    return int(_clamp(t * 1e6, 0.0, 1.8e19))


class MavCodec:
    """Encode and decode the contract's messages; ``feed`` never raises on any input, and every packed
    field is clamped to its wire type (no state, however wild, makes a pack fail)."""

    def __init__(self, system_id: int, component_id: int, signing_key: bytes | None = None,
                 sign_outgoing: bool = True, link_id: int = 0):
        self.signing = Signing(signing_key, link_id) if signing_key is not None else None
        self.signed = self.signing is not None
        self._enc = Encoder(system_id, component_id, self.signing if sign_outgoing else None)
        self._dec = Decoder(self.signing)
        self.stats = self._dec.counts

    # ---- encode -----------------------------------------------------------------------------------
    def _pack(self, name: str, values) -> bytes:
        return self._enc.pack(name, values, time.time())

    def heartbeat(self, armed: bool, onboard: bool = True, failsafe: bool = False) -> bytes:
        """``failsafe``: the FC flies its own failsafe (system_status CRITICAL, as PX4 reports one)."""
        base = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        kind = mavlink.MAV_TYPE_ONBOARD_CONTROLLER if onboard else mavlink.MAV_TYPE_QUADROTOR
        state = mavlink.MAV_STATE_CRITICAL if failsafe else mavlink.MAV_STATE_ACTIVE
        # custom_mode, type, autopilot, base_mode, system_status, mavlink_version
        return self._pack("HEARTBEAT", (0, kind, mavlink.MAV_AUTOPILOT_GENERIC, base, state, 3))

    def imu(self, t: float, accel_flu, gyro_flu) -> bytes:
        a = flu_to_frd(accel_flu)
        g = flu_to_frd(gyro_flu)
        f = _finite
        return self._pack("HIGHRES_IMU", (_us(t), f(a[0]), f(a[1]), f(a[2]), f(g[0]), f(g[1]), f(g[2]),
                                          0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0b111111, 0))

    def esc(self, rpm, voltage: float, current: float) -> bytes:
        v = int(_clamp(voltage, 0.0, 655.0) * 100)
        c = int(_clamp(current / 4.0, 0.0, 655.0) * 100)
        r = [int(_clamp(x, 0.0, 65535.0)) for x in rpm]
        # voltage[4], current[4], totalcurrent[4], rpm[4], count[4], temperature[4]
        return self._pack("ESC_TELEMETRY_1_TO_4", (v, v, v, v, c, c, c, c, 0, 0, 0, 0, *r, 0, 0, 0, 0, 0, 0, 0, 0))

    def battery(self, voltage: float, current: float, remaining: float) -> bytes:
        mv = int(_clamp(voltage, 0.0, 65.0) * 1000)
        ca = int(_clamp(current * 100, -32768.0, 32767.0))
        rem = int(_clamp(remaining, 0.0, 1.0) * 100) if math.isfinite(remaining) else -1
        # current_consumed, energy_consumed, temperature, voltages[10], current_battery, id, battery_function,
        # type, battery_remaining, time_remaining, charge_state, voltages_ext[4], mode, fault_bitmask
        return self._pack("BATTERY_STATUS", (-1, -1, 32767, mv, *([65535] * 9), ca, 0, 0, 0, rem, 0, 0,
                                             0, 0, 0, 0, 0, 0))

    def ack(self, command: int, accepted: bool, result: int | None = None) -> bytes:
        """COMMAND_ACK: ``result`` (a MAV_RESULT) if given, else ACCEPTED or DENIED by ``accepted``."""
        if result is None:
            result = mavlink.MAV_RESULT_ACCEPTED if accepted else mavlink.MAV_RESULT_DENIED
        return self._pack("COMMAND_ACK", (int(command) & 0xFFFF, int(result) & 0xFF, 0, 0, 0, 0))

    def command(self, command: int, *params: float) -> bytes:
        """COMMAND_LONG ``command`` with up to seven params (the rest 0) to the FC."""
        p = [_finite(float(x)) for x in params[:7]] + [0.0] * (7 - min(7, len(params)))
        return self._pack("COMMAND_LONG", (*p, int(command) & 0xFFFF, FC_SYSTEM_ID, FC_COMPONENT_ID, 0))

    def motors(self, t: float, controls) -> bytes:
        """SET_ACTUATOR_CONTROL_TARGET with controls[0..3] = motor commands 1..4 in [0, 1]; refuses non-finite."""
        try:
            c0, c1, c2, c3 = controls
            ok = 0.0 <= c0 <= 1.0 and 0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0  # NaN fails too
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"motor commands must be four finite numbers in [0, 1] (got {controls!r})")
        # time_usec, controls[8], group_mlx, target_system, target_component
        return self._pack("SET_ACTUATOR_CONTROL_TARGET", (_us(t), c0, c1, c2, c3, 0.0, 0.0, 0.0, 0.0, 0,
                                                          FC_SYSTEM_ID, FC_COMPONENT_ID))

    def arm(self, arm: bool, force: bool = False) -> bytes:
        # param1..7, command, target_system, target_component, confirmation
        return self._pack("COMMAND_LONG", (1.0 if arm else 0.0, 21196.0 if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                           ARM_COMMAND, FC_SYSTEM_ID, FC_COMPONENT_ID, 0))

    # ---- decode -----------------------------------------------------------------------------------
    def feed(self, data: bytes) -> list:
        """Decode bytes into contract messages; bad bytes and foreign messages are counted, not raised."""
        out = []
        for fr in self._dec.feed(data):
            msg = self._decode(fr)
            if msg is None:
                self.stats.ignored += 1
            elif msg is False:
                self.stats.bad += 1
            else:
                out.append(msg)
        return out

    @staticmethod
    def _decode(fr: Frame):
        """A contract message, None for a message of no use here, False for one with impossible values."""
        name, v = fr.name, fr.fields
        if name == "HIGHRES_IMU":
            vals = v[1:7]
            if not all(math.isfinite(x) for x in vals):
                return False
            return ImuMsg(v[0] * 1e-6, (vals[0], -vals[1], -vals[2]), (vals[3], -vals[4], -vals[5]))
        if name == "ESC_TELEMETRY_1_TO_4":
            return EscMsg((float(v[12]), float(v[13]), float(v[14]), float(v[15])), sum(v[0:4]) / 400.0,
                          sum(v[4:8]) / 100.0)
        if name == "BATTERY_STATUS":
            rem = v[17] / 100.0 if v[17] >= 0 else math.nan
            return BatteryMsg(v[3] / 1000.0, v[13] / 100.0, rem)
        if name == "HEARTBEAT":
            return HeartbeatMsg(bool(v[3] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), fr.sysid, fr.compid,
                                v[4] in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY))
        if name == "COMMAND_ACK":
            return AckMsg(v[0], v[1] == mavlink.MAV_RESULT_ACCEPTED, v[1])
        if name == "SET_ACTUATOR_CONTROL_TARGET":
            return MotorCmdMsg(v[0] * 1e-6, (v[1], v[2], v[3], v[4]))
        if name == "COMMAND_LONG" and v[7] == ARM_COMMAND:
            return ArmCmdMsg(v[0] > 0.5, abs(v[1] - 21196.0) < 0.5)
        if name == "COMMAND_LONG":
            return CommandMsg(v[7], tuple(v[0:7]))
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
    # Bound to loopback for a loopback FC, and connected: the kernel then delivers only the FC's datagrams
    # (a forged HIGHRES_IMU from another local port never reaches the parser).
    local = "127.0.0.1" if addr.startswith("127.") else "0.0.0.0"
    link = UdpLink((local, 0), peer=(addr, port))
    link.sock.connect((addr, port))
    return link


PEER_TTL = 3.0
"""A peer the FC end has not heard a valid packet from for this long [s] gets no more of its streams."""
MAX_PEERS = 4


class UdpLink:
    """A UDP endpoint: ``udp:HOST:PORT`` to listen on, sending to a given peer, or (the FC's end) to every
    peer it heard a valid packet from within PEER_TTL (:meth:`hear`), at most MAX_PEERS, newest kept."""

    def __init__(self, bind: tuple[str, int], peer: tuple[str, int] | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.peer = peer
        """The peer heard last (or the one given)."""
        self._heard: dict[tuple[str, int], float] = {}
        self._targets: tuple = (peer,) if peer is not None else ()
        self._expiry = math.inf

    def hear(self, addr: tuple[str, int], now: float) -> bool:
        """``addr`` sent a valid packet at ``now`` (monotonic s): it gets the streams for PEER_TTL more. True
        when ``addr`` is a new peer.

        Several peers at once: a restarted flight process gets the FC back at once, and a second tool on the
        link (a MAVLink console that armed the FC behind the flight process's back) does not take the stream
        from the flight process, which then sees the FC armed and disarms it."""
        self.peer = addr
        fresh = addr not in self._heard
        self._heard[addr] = now
        if fresh:
            while len(self._heard) > MAX_PEERS:
                del self._heard[min(self._heard, key=self._heard.get)]
            self._retarget(now)
        return fresh

    def _retarget(self, now: float) -> None:
        self._heard = {a: t for a, t in self._heard.items() if now - t <= PEER_TTL}
        self._targets = tuple(self._heard) or ((self.peer,) if self.peer is not None else ())  # the last, still
        self._expiry = min(self._heard.values(), default=math.inf) + PEER_TTL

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
        if self._heard and time.monotonic() > self._expiry:
            self._retarget(time.monotonic())
        for addr in self._targets:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                pass

    def recv_from_all(self, max_packets: int = 256) -> list[tuple[bytes, tuple[str, int]]]:
        """Every datagram waiting, with its sender (the caller decides whom to answer)."""
        out = []
        for _ in range(max_packets):
            try:
                out.append(self.sock.recvfrom(4096))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
        return out

    def recv_all(self, max_packets: int = 256) -> list[bytes]:
        """Every datagram waiting; with no peer yet, the first sender becomes it."""
        got = self.recv_from_all(max_packets)
        if self.peer is None and got:
            self.peer = got[0][1]
            self._targets = (self.peer,)
        return [data for data, _ in got]

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
