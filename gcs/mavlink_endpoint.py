"""The gcs's MAVLink endpoint: QGroundControl, MAVSDK and MAVProxy see every vehicle the gcs knows as a MAVLink
system, read its telemetry and, on a signed link, command it through the gcs (the same checks, the same control
lease as the REST API).

``xwing up --mavlink udpin:127.0.0.1:14550`` listens there (a ground tool sends first, as QGroundControl does);
``udpout:HOST:PORT`` sends to a tool that listens. Several endpoints may be given. Off by default.

What a tool sees (docs/gcs.md, MAVLink endpoint, has the tables):

- each vehicle as its own system (``x1`` is system 1, in the order the gcs first heard them), component 1, a
  quadrotor with PX4's custom-mode encoding of xwing's modes (so a tool names them: hold is AUTO.LOITER,
  tracking AUTO.MISSION, takeoff AUTO.TAKEOFF, landing AUTO.LAND);
- HEARTBEAT, SYS_STATUS (sensor health from the arming checks), ATTITUDE, ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED (xwing's ENU as NED: north = y, east = x, down = -z), GLOBAL_POSITION_INT and
  HOME_POSITION from the hall's origin (``--hall-origin LAT,LON,ALT``, a flat earth around it), BATTERY_STATUS,
  EXTENDED_SYS_STATE (landed state), VFR_HUD, STATUSTEXT for every event, at default rates that
  SET_MESSAGE_INTERVAL changes; AUTOPILOT_VERSION when asked.
- COMMAND_LONG arm/disarm, takeoff, land, DO_SET_MODE (AUTO.LOITER: hold, AUTO.LAND: land, AUTO.MISSION:
  start), each answered with COMMAND_ACK carrying the vehicle's real answer, a STATUSTEXT with the reason of a
  refusal. Commands are taken only from a link whose packets are signed with the endpoint's key
  (``HOME/gcs-mavlink.key``, 0600, or ``--mavlink-key-file``): an unsigned link is read-only (DENIED, and a
  STATUSTEXT saying why). A packet with a wrong signature is dropped.
- PARAM_REQUEST_LIST, PARAM_REQUEST_READ: the controller's and supervisor's parameters; PARAM_SET (signed links
  only) through the gcs's parameter route: its bounds, the vehicle's own check, on the ground only; a refused
  value is answered with the old one and a STATUSTEXT naming why.
- The mission protocol: an upload of waypoints (signed links only) becomes a minimum-snap trajectory from where
  the vehicle is through them, planned and validated by the gcs like any upload (infeasible: MISSION_ACK
  INVALID and a STATUSTEXT naming the violation); MISSION_START or DO_SET_MODE AUTO.MISSION flies it. A download
  returns the last accepted mission. Anything else gets UNSUPPORTED.

The endpoint runs in its own thread; a command's round trip to the vehicle runs beside it (the telemetry never
waits on a vehicle). Nothing a tool sends can stop it: every packet is parsed and handled under one guard.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flight.control.params import controller_params  # noqa: E402
from flight.rotation import matrix_to_quat, quat_to_matrix  # noqa: E402
from flight.supervisor import SupervisorParams  # noqa: E402
from gcs.server import console_limits  # noqa: E402

M = mavlink
EARTH_RADIUS = 6_378_137.0
"""[m] (WGS-84 equatorial): the flat earth around the hall's origin."""
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)
"""The hall's origin when none is given: lat, lon [deg], alt [m AMSL] (PX4's SITL default, so tools show a map)."""
PEER_TIMEOUT = 10.0
"""A udpin peer that sent nothing for this long [s] is no longer sent to."""
MAX_PEERS = 8
COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
GCS_SYSTEM = 255
RATES = {M.MAVLINK_MSG_ID_HEARTBEAT: 10.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
         M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
         M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
         M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0, M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
         M.MAVLINK_MSG_ID_HOME_POSITION: 0.2}
"""The telemetry streams and their default rates [Hz]; SET_MESSAGE_INTERVAL sets each per vehicle. The heartbeat at
10 Hz, not MAVLink's customary 1 Hz: tools take the armed state and the mode from it, and an operator's tool
should see a failsafe within 0.1 s (it is 21 bytes per vehicle)."""
MAX_RATE = 50.0
PX4_AUTO = 4
PX4_SUB = {"ready": 1, "takeoff": 2, "loiter": 3, "mission": 4, "rtl": 5, "land": 6}
MODES = {"disarmed": "ready", "armed": "ready", "takeoff": "takeoff", "hold": "loiter", "tracking": "mission",
         "landing": "land", "failsafe-hold": "loiter", "failsafe-land": "land", "killed": "ready"}
"""xwing's modes as PX4's AUTO sub-modes (custom_mode = main << 16 | sub << 24)."""
SET_MODE_VERBS = {"loiter": "hold", "land": "land", "mission": "start"}
"""DO_SET_MODE's AUTO sub-modes the gcs carries out, as xwing's verbs."""
SEVERITY = {"error": M.MAV_SEVERITY_ERROR, "warning": M.MAV_SEVERITY_WARNING, "info": M.MAV_SEVERITY_INFO}
STATUSTEXT_CHARS = 50
MAX_MISSION_ITEMS = 200
"""A longer mission is refused (MAV_MISSION_NO_SPACE): the planner's own waypoint limit is far above."""


def custom_mode(mode: str | None) -> int:
    return (PX4_AUTO << 16) | (PX4_SUB[MODES.get(mode or "", "ready")] << 24)


def enu_flu_to_ned_frd(q_wxyz) -> tuple[float, float, float, float]:
    """An attitude body FLU -> world ENU as body FRD -> world NED (MAVLink's), q_wxyz."""
    r = quat_to_matrix(*q_wxyz)
    # R_ned_frd = T R F: T swaps x, y and flips z (ENU -> NED); F = diag(1, -1, -1) (FRD -> FLU).
    rows = ((r[3], -r[4], -r[5]), (r[0], -r[1], -r[2]), (-r[6], r[7], r[8]))
    return matrix_to_quat(rows)


def euler_zyx(q) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of an attitude q_wxyz (ZYX)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def parse_url(url: str) -> tuple[str, tuple[str, int]]:
    """``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` -> (kind, address); ValueError naming the form otherwise."""
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udpin", "udpout") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"mavlink endpoint '{url[:80]}': expected udpin:HOST:PORT or udpout:HOST:PORT")
    return kind, (host, int(port))


@dataclass
class _Peer:
    mav: mavlink.MAVLink
    """Its parser (signing state per peer)."""
    last: float
    signed: bool = False
    """Its last packet was signed with the endpoint's key."""


@dataclass
class _Upload:
    """A mission upload in progress from one tool to one vehicle."""

    count: int
    items: list = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)


@dataclass
class _System:
    sysid: int
    intervals: dict[int, float] = field(default_factory=dict)
    """Message id -> period [s] (0: off)."""
    next: dict[int, float] = field(default_factory=dict)
    events_sent: int = 0
    boot: float = field(default_factory=time.monotonic)
    mission: list = field(default_factory=list)
    """The last mission accepted (MISSION_ITEM_INTs), what a download gets."""
    uploads: dict = field(default_factory=dict)
    """Tool address -> _Upload in progress."""


class MavlinkEndpoint:
    """One endpoint; ``start()`` it, ``close()`` it. ``gcs``: the gcs's shared state (gcs/server.py Gcs)."""

    def __init__(self, gcs, url: str, signing_key: bytes | None, origin=DEFAULT_ORIGIN, period: float = 0.01):
        self.gcs = gcs
        self.kind, self.addr = parse_url(url)
        self.url = url
        self.key = signing_key
        self.origin = origin
        self.period = period
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.kind == "udpin":
            self.sock.bind(self.addr)
        else:
            self.sock.bind(("127.0.0.1" if self.addr[0] in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
        self.out = mavlink.MAVLink(None, srcSystem=1, srcComponent=COMPONENT)
        if signing_key is not None:
            self.out.signing.secret_key = signing_key
            self.out.signing.sign_outgoing = True
            self.out.signing.timestamp = self._sign_time()
        self.peers: dict[tuple[str, int], _Peer] = {}
        if self.kind == "udpout":
            self.peers[self.addr] = self._peer()
        self.systems: dict[str, _System] = {}
        self.counts = {"received": 0, "bad": 0, "unsigned_commands": 0, "commands": 0, "errors": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"mavlink {url}", daemon=True)
        self._workers = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mavlink-cmd")
        self._lock = threading.Lock()
        """Held while a message is packed: the command workers and the loop share the packer (seq, signing)."""

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def start(self) -> MavlinkEndpoint:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._workers.shutdown(wait=False, cancel_futures=True)
        self.sock.close()

    # ---- the loop -----------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], self.period)
            if ready:
                self._receive()
            try:
                self._telemetry(time.monotonic())
            except Exception:  # noqa: BLE001 - one bad vehicle message never stops the endpoint
                self.counts["errors"] += 1

    def _peer(self) -> _Peer:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=COMPONENT)
        mav.robust_parsing = True
        if self.key is not None:
            mav.signing.secret_key = self.key
            mav.signing.allow_unsigned_callback = lambda _mav, _msgid: True  # parsed, then read-only
        return _Peer(mav, time.monotonic())

    def _receive(self) -> None:
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, OSError):
                return
            peer = self.peers.get(addr)
            if peer is None:
                if len(self.peers) >= MAX_PEERS:
                    oldest = min(self.peers, key=lambda a: self.peers[a].last)
                    del self.peers[oldest]
                peer = self.peers[addr] = self._peer()
            peer.last = time.monotonic()
            try:
                msgs = peer.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - garbage from a tool is counted, never raised
                self.counts["bad"] += 1
                continue
            for msg in msgs:
                self.counts["received"] += 1
                try:
                    self._handle(msg, addr, peer)
                except Exception:  # noqa: BLE001
                    self.counts["errors"] += 1
            if not select.select([self.sock], [], [], 0)[0]:
                return

    def _sign_time(self) -> int:
        return int((time.time() - 1420070400) * 100_000)

    def _emit(self, msg, sysid: int, addr=None) -> None:
        """Pack ``msg`` as system ``sysid`` and send it to ``addr``, or to every live peer."""
        with self._lock:
            self.out.srcSystem, self.out.srcComponent = sysid, COMPONENT
            if self.key is not None:  # signing time keeps up with the clock (a new tool takes no stale stamp)
                self.out.signing.timestamp = max(self.out.signing.timestamp + 1, self._sign_time())
            buf = msg.pack(self.out)
            self.out.seq = (self.out.seq + 1) % 256
        now = time.monotonic()
        targets = [addr] if addr else [a for a, p in list(self.peers.items())
                                       if self.kind == "udpout" or now - p.last < PEER_TIMEOUT]
        for a in targets:
            try:
                self.sock.sendto(buf, a)
            except OSError:
                pass

    # ---- the vehicles as systems ----------------------------------------------------------------------------
    def _system(self, vid: str) -> _System:
        s = self.systems.get(vid)
        if s is None:
            s = self.systems[vid] = _System(min(250, len(self.systems) + 1))
        return s

    def _vehicle_of(self, sysid: int) -> str | None:
        return next((vid for vid, s in self.systems.items() if s.sysid == sysid), None)

    def _telemetry(self, now: float) -> None:
        fleet = self.gcs.fleet
        # Nobody to send to (a udpin endpoint no tool has spoken to lately): nothing is packed, the systems are
        # still numbered and their events counted, so a tool that comes gets only what happens from then on.
        listening = self.kind == "udpout" or any(now - p.last < PEER_TIMEOUT for p in list(self.peers.values()))
        for vid in fleet.ids():
            v = fleet.get(vid)
            if v is None or v.status is None:
                continue
            s = self._system(vid)
            if not listening:
                s.events_sent = len(v.events)
                continue
            for msgid, rate in RATES.items():
                period = s.intervals.get(msgid, 1.0 / rate)
                if period <= 0 or now < s.next.get(msgid, 0.0):
                    continue
                s.next[msgid] = max(s.next.get(msgid, 0.0) + period, now)  # on its grid: the rate exact
                msg = self._message(msgid, v, s)
                if msg is not None:
                    self._emit(msg, s.sysid)
            self._statustexts(v, s)

    def _statustexts(self, v, s: _System) -> None:
        events = list(v.events)
        new = events[s.events_sent:] if s.events_sent <= len(events) else events[-1:]
        s.events_sent = len(events)
        for e in new[-8:]:
            self._text(s.sysid, SEVERITY.get(e.get("level", "info"), M.MAV_SEVERITY_INFO),
                       f"{e.get('topic', 'event')}: {e.get('text', '')}")

    def _text(self, sysid: int, severity: int, text: str, addr=None) -> None:
        """A STATUSTEXT, in 50-character chunks with one id (MAVLink 2's long texts)."""
        chunks = [text[i:i + STATUSTEXT_CHARS] for i in range(0, max(1, len(text)), STATUSTEXT_CHARS)][:20]
        ident = (int(time.monotonic() * 1000) % 65535) + 1 if len(chunks) > 1 else 0
        for k, c in enumerate(chunks):
            self._emit(M.MAVLink_statustext_message(severity, c.encode()[:STATUSTEXT_CHARS], ident, k), sysid, addr)

    def _message(self, msgid: int, v, s: _System):
        st, tel, status = v.state or {}, v.telemetry or {}, v.status or {}
        boot_ms = int((time.monotonic() - s.boot) * 1000) & 0xFFFFFFFF
        mode = status.get("mode")
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | \
                M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            if status.get("armed"):
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            state = M.MAV_STATE_EMERGENCY if mode in ("failsafe-land", "killed") else \
                M.MAV_STATE_CRITICAL if mode == "failsafe-hold" else \
                M.MAV_STATE_ACTIVE if status.get("armed") else M.MAV_STATE_STANDBY
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, custom_mode(mode),
                                               state, 3)
        if msgid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = M.MAV_LANDED_STATE_ON_GROUND if mode in ("disarmed", "armed", "killed") else \
                M.MAV_LANDED_STATE_TAKEOFF if mode == "takeoff" else \
                M.MAV_LANDED_STATE_LANDING if mode in ("landing", "failsafe-land") else M.MAV_LANDED_STATE_IN_AIR
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)
        if msgid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status(status, tel)
        if msgid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            if not tel:
                return None
            volts = [min(65534, int(tel["battery_voltage"] * 1000))] + [65535] * 9
            return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767,
                                                    volts, int(max(-1, min(32767, tel["battery_current"] * 100))),
                                                    -1, -1, self._remaining(v, tel))
        if msgid == M.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.origin
            return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0.0, 0.0, 0.0,
                                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if not st:
            return None
        x, y, z = st["position"]
        vx, vy, vz = st["velocity"]
        q = enu_flu_to_ned_frd(st["q_wxyz"])
        wx, wy, wz = st["omega_body"]
        if msgid == M.MAVLINK_MSG_ID_ATTITUDE:
            r, p, yw = euler_zyx(q)
            return M.MAVLink_attitude_message(boot_ms, r, p, yw, wx, -wy, -wz)
        if msgid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message(boot_ms, *q, wx, -wy, -wz, [0.0, 0.0, 0.0, 0.0])
        if msgid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAVLink_local_position_ned_message(boot_ms, y, x, -z, vy, vx, -vz)
        heading = math.degrees(euler_zyx(q)[2]) % 360.0
        if msgid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.global_of(x, y, z)
            return M.MAVLink_global_position_int_message(
                boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), int(round(z * 1000)),
                int(vy * 100), int(vx * 100), int(-vz * 100), int(heading * 100) % 36000)
        if msgid == M.MAVLINK_MSG_ID_VFR_HUD:
            speed = math.hypot(vx, vy)
            throttle = int(100 * sum(tel.get("motor_command") or (0.0,)) / 4) if tel else 0
            return M.MAVLink_vfr_hud_message(speed, speed, int(heading) % 360, max(0, min(100, throttle)),
                                             self.origin[2] + z, vz)
        return None

    def global_of(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Latitude, longitude [deg] and altitude [m AMSL] of a hall position (ENU from the origin)."""
        lat0, lon0, alt0 = self.origin
        lat = lat0 + math.degrees(y / EARTH_RADIUS)
        lon = lon0 + math.degrees(x / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        return lat, lon, alt0 + z

    def _remaining(self, v, tel) -> int:
        """The battery's remaining % as the console estimates it (the limits' cells and cell span), -1 without."""
        supervisor = self.gcs.params.get(v.id, {}).get("supervisor", {})
        lim = console_limits(v.id, (v.status or {}).get("airframe"), supervisor)
        if not lim.cells:
            return -1
        share = (tel["battery_voltage"] / lim.cells - lim.cell_empty) / (lim.cell_full - lim.cell_empty)
        return int(max(0.0, min(1.0, share)) * 100)

    def _sys_status(self, status: dict, tel: dict):
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL)
        # Every xwing vehicle flies in a geofence its supervisor enforces: present and enabled, unhealthy while
        # the vehicle is outside it or a breach is latched (a tool that tracks the bit, as MAVProxy's fence
        # module does, otherwise announces "fence breach" at the first SYS_STATUS without it).
        sensors |= M.MAV_SYS_STATUS_GEOFENCE
        health = sensors
        failing = " ".join(status.get("arming_failures", [])).lower()
        for words, bit in ((("fc", "imu"), M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
                           (("mocap", "estimate"), M.MAV_SYS_STATUS_SENSOR_VISION_POSITION),
                           (("battery",), M.MAV_SYS_STATUS_SENSOR_BATTERY),
                           (("geofence",), M.MAV_SYS_STATUS_GEOFENCE)):
            if any(w in failing for w in words):
                health &= ~bit
        if "geofence" in status.get("latched", []):
            health &= ~M.MAV_SYS_STATUS_GEOFENCE
        mv = int(tel.get("battery_voltage", 0.0) * 1000) if tel else 0
        ca = int(tel.get("battery_current", 0.0) * 100) if tel else -1
        return M.MAVLink_sys_status_message(sensors, sensors, health, 0, min(65535, mv), max(-1, min(32767, ca)),
                                            -1, 0, 0, 0, 0, 0, 0)

    # ---- what a tool sends ------------------------------------------------------------------------------------
    def _handle(self, msg, addr, peer: _Peer) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counts["bad"] += 1
            return
        peer.signed = bool(getattr(msg, "_signed", False))
        if kind == "COMMAND_LONG":
            self._command(msg, addr, peer)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._params(msg, addr, peer)
        elif kind.startswith("MISSION_"):
            self._mission(msg, addr, peer)

    def _ack(self, msg, result: int, addr) -> None:
        self._emit(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent()), msg.target_system, addr)

    def _command(self, msg, addr, peer: _Peer) -> None:
        vid = self._vehicle_of(msg.target_system)
        if vid is None or msg.target_component not in (0, COMPONENT):
            return  # not for a system of this endpoint
        s = self.systems[vid]
        cmd = msg.command
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid, us = int(msg.param1), msg.param2
            if msgid not in RATES:
                return self._ack(msg, M.MAV_RESULT_UNSUPPORTED, addr)
            if not math.isfinite(us) or (us > 0 and us < 1e6 / MAX_RATE) or us < -1:
                return self._ack(msg, M.MAV_RESULT_DENIED, addr)
            s.intervals[msgid] = 0.0 if us == -1 else 1.0 / RATES[msgid] if us == 0 else us * 1e-6
            s.next[msgid] = 0.0
            return self._ack(msg, M.MAV_RESULT_ACCEPTED, addr)
        if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msgid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd != M.MAV_CMD_REQUEST_MESSAGE else int(msg.param1)
            reply = self._autopilot_version() if msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION else \
                self._message(msgid, self.gcs.fleet.get(vid), s) if msgid in RATES else None
            self._ack(msg, M.MAV_RESULT_ACCEPTED if reply is not None else M.MAV_RESULT_UNSUPPORTED, addr)
            if reply is not None:
                self._emit(reply, s.sysid, addr)
            return
        verb = self._verb(msg)
        if verb is None:
            return self._ack(msg, M.MAV_RESULT_UNSUPPORTED, addr)
        if self.key is None or not peer.signed:
            self.counts["unsigned_commands"] += 1
            why = "no signing key set on the gcs" if self.key is None else "this link is not signed with the gcs's key"
            # The reason first: a tool stops listening at the final ACK.
            self._text(s.sysid, M.MAV_SEVERITY_WARNING, f"{verb} refused: read-only link ({why})", addr)
            return self._ack(msg, M.MAV_RESULT_DENIED, addr)
        self.counts["commands"] += 1
        self._ack(msg, M.MAV_RESULT_IN_PROGRESS, addr)
        self._workers.submit(self._carry_out, msg, vid, verb, addr)

    def _verb(self, msg) -> str | None:
        cmd = msg.command
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 > 0.5:
                return "arm"
            return "kill" if abs(msg.param2 - 21196.0) < 0.5 else "disarm"
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return "takeoff"
        if cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return "land"
        if cmd == M.MAV_CMD_DO_SET_MODE and int(msg.param2) == PX4_AUTO:
            sub = next((k for k, n in PX4_SUB.items() if n == int(msg.param3)), None)
            return SET_MODE_VERBS.get(sub or "")
        if cmd == M.MAV_CMD_MISSION_START:
            return "start"
        return None

    def _carry_out(self, msg, vid: str, verb: str, addr) -> None:
        """A command through the gcs, as a console named after the tool's host (``mavlink-127.0.0.1``: a tool that
        reconnects from another port keeps the control it had; a tool on another host waits until it is released)."""
        from fastapi import HTTPException

        from gcs.api.deps import Control

        console = f"mavlink-{addr[0]}"
        try:
            reply = Control(self.gcs, console).command(vid, verb)
            ok = bool(reply.get("accepted"))
            reason = str(reply.get("reason", ""))
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        except HTTPException as err:
            detail = err.detail if isinstance(err.detail, dict) else {"message": str(err.detail)}
            ok, reason = False, str(detail.get("message", "refused"))
            result = M.MAV_RESULT_TEMPORARILY_REJECTED if err.status_code == 409 else M.MAV_RESULT_FAILED
        except Exception as err:  # noqa: BLE001
            ok, reason, result = False, str(err), M.MAV_RESULT_FAILED
        if not ok:
            self._text(self.systems[vid].sysid, M.MAV_SEVERITY_WARNING, f"{verb} refused: {reason}", addr)
        self._ack(msg, result, addr)

    def _autopilot_version(self):
        caps = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        return M.MAVLink_autopilot_version_message(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    # ---- missions ------------------------------------------------------------------------------------------
    def _mission(self, msg, addr, peer: _Peer) -> None:
        """The mission protocol: an upload of waypoints becomes a minimum-snap trajectory through them, planned
        and validated by the gcs like any upload (signed links only); a download returns the last accepted."""
        vid = self._vehicle_of(msg.target_system)
        if vid is None or getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            if vid is not None:
                self._mission_ack(msg, M.MAV_MISSION_UNSUPPORTED, addr)
            return
        s = self.systems[vid]
        kind = msg.get_type()
        if kind == "MISSION_REQUEST_LIST":
            self._emit(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(s.mission),
                                                       0), s.sysid, addr)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < len(s.mission):
                item = s.mission[msg.seq]
                self._emit(M.MAVLink_mission_item_int_message(msg.get_srcSystem(), msg.get_srcComponent(), *item),
                           s.sysid, addr)
        elif kind == "MISSION_COUNT":
            if self.key is None or not peer.signed:
                self.counts["unsigned_commands"] += 1
                self._text(s.sysid, M.MAV_SEVERITY_WARNING, "mission upload refused: read-only link (not signed "
                                                            "with the gcs's key)", addr)
                return self._mission_ack(msg, M.MAV_MISSION_DENIED, addr)
            if msg.count > MAX_MISSION_ITEMS:
                self._text(s.sysid, M.MAV_SEVERITY_WARNING, f"mission of {msg.count} items refused: at most "
                                                            f"{MAX_MISSION_ITEMS}", addr)
                return self._mission_ack(msg, M.MAV_MISSION_NO_SPACE, addr)
            if msg.count == 0:
                return self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, addr)
            s.uploads[addr] = _Upload(msg.count)
            self._request_item(msg, s, 0, addr)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = s.uploads.get(addr)
            if up is None or msg.seq != len(up.items):
                return
            if kind == "MISSION_ITEM":  # the float form: degrees as they are
                item = (msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                        msg.param3, msg.param4, int(round(msg.x * 1e7)), int(round(msg.y * 1e7)), msg.z)
            else:
                item = (msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                        msg.param3, msg.param4, msg.x, msg.y, msg.z)
            up.items.append(item)
            if len(up.items) < up.count:
                return self._request_item(msg, s, len(up.items), addr)
            del s.uploads[addr]
            self._workers.submit(self._plan_mission, msg, vid, up.items, addr)
        elif kind == "MISSION_CLEAR_ALL":
            s.mission = []
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, addr)

    def _request_item(self, msg, s: _System, seq: int, addr) -> None:
        self._emit(M.MAVLink_mission_request_int_message(msg.get_srcSystem(), msg.get_srcComponent(), seq, 0),
                   s.sysid, addr)

    def _mission_ack(self, msg, result: int, addr) -> None:
        self._emit(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, 0),
                   msg.target_system, addr)

    def mission_waypoints(self, items, start) -> dict:
        """The waypoint file (docs/planner.md) of a mission's items, starting where the vehicle is (``start``,
        ENU [m]): each NAV_WAYPOINT in a global frame (altitude relative to the origin or AMSL) or local NED;
        DO_CHANGE_SPEED sets the speed limit; takeoff, land and return items are the vehicle's own (skipped).
        ValueError naming the item for anything else."""
        points, v_max = [list(start)], None
        for seq, frame, command, _cur, _auto, _p1, p2, _p3, _p4, x, y, z in items:
            if command == M.MAV_CMD_DO_CHANGE_SPEED:
                if math.isfinite(p2) and p2 > 0:
                    v_max = float(p2)
                continue
            if command in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                continue
            if command != M.MAV_CMD_NAV_WAYPOINT:
                raise ValueError(f"mission item {seq}: command {command} is not supported (waypoints, speed)")
            if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         M.MAV_FRAME_GLOBAL):
                lat0, lon0, alt0 = self.origin
                north = math.radians(x * 1e-7 - lat0) * EARTH_RADIUS
                east = math.radians(y * 1e-7 - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
                up = z if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT) else z - alt0
                points.append([east, north, up])
            elif frame == M.MAV_FRAME_LOCAL_NED:
                points.append([float(y), float(x), -float(z)])
            else:
                raise ValueError(f"mission item {seq}: frame {frame} is not supported (global or local NED)")
            if math.dist(points[-1], points[-2]) < 0.01:  # a waypoint where the vehicle already is
                points.pop()
        if len(points) < 2:
            raise ValueError("the mission has no waypoint")
        wp = {"name": "mavlink-mission", "yaw": "fixed", "waypoints": [{"position": p} for p in points]}
        if v_max is not None:
            wp["v_max"] = v_max
        return wp

    def _plan_mission(self, msg, vid: str, items, addr) -> None:
        from fastapi import HTTPException

        from gcs.api.control import upload
        from gcs.api.deps import Control
        from gcs.server import UploadRequest

        s = self.systems[vid]
        try:
            state = (self.gcs.fleet.get(vid).state or {})
            wp = self.mission_waypoints(items, state.get("position", (0.0, 0.0, 0.0)))
            reply = upload(vid, Control(self.gcs, f"mavlink-{addr[0]}"), UploadRequest(waypoints=wp))
            s.mission = list(items)
            self._text(s.sysid, M.MAV_SEVERITY_INFO, f"mission planned: {len(wp['waypoints'])} waypoints, "
                                                     f"{reply['duration']:.1f} s; MISSION_START flies it", addr)
            return self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, addr)
        except HTTPException as err:
            d = err.detail if isinstance(err.detail, dict) else {"message": str(err.detail)}
            why = "; ".join(v.get("message", "") for v in d.get("violations", [])[:3]) or d.get("message", "refused")
            result = M.MAV_MISSION_INVALID if err.status_code == 422 else M.MAV_MISSION_DENIED
        except ValueError as err:
            why, result = str(err), M.MAV_MISSION_UNSUPPORTED
        except Exception as err:  # noqa: BLE001
            why, result = str(err), M.MAV_MISSION_ERROR
        self._text(s.sysid, M.MAV_SEVERITY_WARNING, f"mission refused: {why}", addr)
        self._mission_ack(msg, result, addr)

    # ---- parameters ------------------------------------------------------------------------------------------
    def param_table(self, vid: str) -> list[tuple[str, str, str, float, type]]:
        """The parameters a tool lists: (MAVLink name of 16 characters at most, group, field, value as set through
        the gcs, its type) for each numeric controller (``C_``) and supervisor (``S_``) parameter."""
        given = self.gcs.params.get(vid, {})
        ctrl = controller_params(**given.get("controller", {}))
        sup = SupervisorParams(**given.get("supervisor", {}))
        rows, names = [], set()
        for prefix, group, model in (("C_", "controller", ctrl), ("S_", "supervisor", sup)):
            for name, value in model.model_dump().items():
                if isinstance(value, bool) or not isinstance(value, int | float):
                    continue
                short = (prefix + name).upper()[:16]
                k = 1
                while short in names:  # two long names alike in their first 16 characters
                    short = f"{(prefix + name).upper()[:14]}{k:02d}"
                    k += 1
                names.add(short)
                rows.append((short, group, name, float(value), type(value)))
        return rows

    def _param_value(self, sysid: int, rows, i: int, addr) -> None:
        name, _, _, value, _ = rows[i]
        self._emit(M.MAVLink_param_value_message(name.encode(), value, M.MAV_PARAM_TYPE_REAL32, len(rows), i),
                   sysid, addr)

    def _params(self, msg, addr, peer: _Peer) -> None:
        vid = self._vehicle_of(msg.target_system)
        if vid is None:
            return
        rows = self.param_table(vid)
        kind = msg.get_type()
        name = "" if kind == "PARAM_REQUEST_LIST" else str(msg.param_id).rstrip("\x00")
        if kind == "PARAM_REQUEST_LIST":
            pick = range(len(rows))
        elif kind == "PARAM_REQUEST_READ" and msg.param_index >= 0:
            pick = [msg.param_index] if msg.param_index < len(rows) else []
        else:
            pick = [i for i, r in enumerate(rows) if r[0] == name]
        if kind == "PARAM_SET":
            if not pick:
                return self._text(msg.target_system, M.MAV_SEVERITY_WARNING, f"param {name[:16]}: no such parameter",
                                  addr)
            if self.key is None or not peer.signed:
                self.counts["unsigned_commands"] += 1
                self._text(msg.target_system, M.MAV_SEVERITY_WARNING,
                           f"param {name} refused: read-only link (not signed with the gcs's key)", addr)
                return self._param_value(msg.target_system, rows, pick[0], addr)
            self._workers.submit(self._set_param, msg, vid, rows, pick[0], addr)
            return
        for i in pick:
            self._param_value(msg.target_system, rows, i, addr)

    def _set_param(self, msg, vid: str, rows, i: int, addr) -> None:
        """PARAM_SET through the gcs's parameter route (its bounds, the vehicle's own check, on the ground only):
        PARAM_VALUE with the new value, or with the old one and a STATUSTEXT naming why."""
        from fastapi import HTTPException

        from gcs.api.deps import Control
        from gcs.api.parameters import params_set
        from gcs.server import ParamsRequest

        name, group, field_name, _, kind = rows[i]
        value = msg.param_value
        try:
            if not math.isfinite(value):
                raise ValueError(f"{value} is not a finite number")
            typed = int(round(value)) if kind is int else float(value)
            console = Control(self.gcs, f"mavlink-{addr[0]}")
            params_set(vid, console, ParamsRequest(**{group: {field_name: typed}}))
        except HTTPException as err:
            detail = err.detail if isinstance(err.detail, dict) else {"message": str(err.detail)}
            self._text(msg.target_system, M.MAV_SEVERITY_WARNING, f"param {name} refused: {detail.get('message')}",
                       addr)
        except Exception as err:  # noqa: BLE001
            self._text(msg.target_system, M.MAV_SEVERITY_WARNING, f"param {name} refused: {err}", addr)
        self._param_value(msg.target_system, self.param_table(vid), i, addr)
