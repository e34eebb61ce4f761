"""MAVLink 2 framing for the FC contract's few messages: header, CRC, signing, zero-trimmed payloads.

Why not pymavlink's parser and packer: on the vehicle's class of computer they cost 45-65 us to pack one
message and ~190 us to parse an IMU + ESC datagram (bench/bench_mavlink.py), a third of the flight process's
CPU at 500 Hz. This module does only what the contract needs, with the message definitions (ids, CRC extras,
field layouts) taken from pymavlink's dialect, and it is tested byte for byte against pymavlink in both
directions (tests/flight/test_mavlink.py). Pure: bytes in, bytes or frames out; time is an argument.

Wire format (MAVLink 2): STX 0xFD, len, incompat flags (0x01 = signed), compat flags, seq, sysid, compid,
msgid (3 bytes LE), payload (trailing zeros trimmed), CRC-16/MCRF4XX over everything after STX plus the
message's CRC extra, then for signed frames link id, 48-bit timestamp (10 us since 2015-01-01) and the first
6 bytes of SHA-256(key + frame up to and including the timestamp).
"""

from __future__ import annotations

import binascii
import hashlib
import os
import struct
from dataclasses import dataclass, field
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

STX = 0xFD
SIGNED = 0x01
HEADER = struct.Struct("<BBBBBBBHB")
"""STX, len, incompat, compat, seq, sysid, compid, msgid low 16 bits, msgid high 8 bits."""
EPOCH_2015 = 1420070400
MINUTE_10US = 6000 * 1000
"""A new signed stream may start at most a minute behind the newest timestamp seen [10 us]."""

_REV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc16(data: bytes, extra: int | None = None) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of ``data`` (+ the CRC extra byte), with the C-coded CCITT CRC of
    binascii on bit-reversed bytes: the reflected CRC equals the bit-reversed CRC of the reflected input."""
    if extra is not None:
        data = data + bytes((extra,))
    c = binascii.crc_hqx(data.translate(_REV), 0xFFFF)
    return (_REV[c & 0xFF] << 8) | _REV[c >> 8]


class MessageDef(NamedTuple):
    id: int
    crc_extra: int
    layout: struct.Struct
    """The payload's fields in wire order (pymavlink's unpacker)."""
    id3: bytes
    """The message id as the header's three little-endian bytes."""


def _def(cls) -> MessageDef:
    return MessageDef(cls.id, cls.crc_extra, struct.Struct(cls.unpacker.format), cls.id.to_bytes(3, "little"))


DEFS = {
    "HEARTBEAT": _def(mavlink.MAVLink_heartbeat_message),
    "HIGHRES_IMU": _def(mavlink.MAVLink_highres_imu_message),
    "ESC_TELEMETRY_1_TO_4": _def(mavlink.MAVLink_esc_telemetry_1_to_4_message),
    "BATTERY_STATUS": _def(mavlink.MAVLink_battery_status_message),
    "COMMAND_LONG": _def(mavlink.MAVLink_command_long_message),
    "COMMAND_ACK": _def(mavlink.MAVLink_command_ack_message),
    "SET_ACTUATOR_CONTROL_TARGET": _def(mavlink.MAVLink_set_actuator_control_target_message),
}
BY_ID = {d.id: (name, d) for name, d in DEFS.items()}


class Frame(NamedTuple):
    name: str
    fields: tuple
    """The payload's values in wire order (arrays flattened)."""
    sysid: int
    compid: int
    signed: bool


@dataclass
class Signing:
    """One end's signing state: the key, its own timestamp, and the newest stamp of every stream it heard."""

    key: bytes
    link_id: int = 0
    timestamp: int = 0
    """The newest timestamp sent or accepted [10 us since 2015-01-01]."""
    streams: dict = field(default_factory=dict)
    """(link id, sysid, compid) -> newest accepted timestamp."""

    def __post_init__(self):
        if len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")


@dataclass
class DecodeCounts:
    received: int = 0
    bad: int = 0
    """Frames with a bad CRC, length or flags, and garbage between frames (once per resynchronisation)."""
    unsigned_dropped: int = 0
    badsig_dropped: int = 0
    """Signed frames whose signature is wrong, replayed or too old."""
    ignored: int = 0
    """Valid-looking frames of a message this contract does not use."""


class Encoder:
    """Packs frames from one system/component; signs them when given a :class:`Signing`."""

    def __init__(self, sysid: int, compid: int, signing: Signing | None = None):
        self.sysid, self.compid, self.signing = sysid, compid, signing
        self.seq = 0

    def pack(self, name: str, values, wall_time: float) -> bytes:
        d = DEFS[name]
        payload = d.layout.pack(*values).rstrip(b"\x00") or b"\x00"  # MAVLink 2 trims trailing zeros
        sg = self.signing
        body = bytes((STX, len(payload), SIGNED if sg else 0, 0, self.seq, self.sysid, self.compid)) + d.id3 + payload
        self.seq = (self.seq + 1) & 0xFF
        return seal(body, d.crc_extra, sg, wall_time)


def seal(body: bytes, crc_extra: int, signing: Signing | None, wall_time: float) -> bytes:
    """A frame from its ``body`` (STX up to the payload's end, the signed flag already set when signing): the CRC,
    then with ``signing`` the link id, the next timestamp and the signature."""
    frame = body + crc16(body[1:], crc_extra).to_bytes(2, "little")
    if signing is None:
        return frame
    signing.timestamp = max(signing.timestamp + 1, int((wall_time - EPOCH_2015) * 100000))
    tail = bytes((signing.link_id,)) + signing.timestamp.to_bytes(6, "little")
    return frame + tail + hashlib.sha256(signing.key + frame + tail).digest()[:6]


class Decoder:
    """Splits a byte stream into contract frames; never raises on input. With a :class:`Signing`, only
    frames signed with its key, newer than the last one of their stream, are returned."""

    def __init__(self, signing: Signing | None = None):
        self.signing = signing
        self.counts = DecodeCounts()
        self._buf = b""

    def feed(self, data: bytes) -> list[Frame]:
        buf = self._buf + data if self._buf else data
        out = []
        i, n = 0, len(buf)
        counts = self.counts
        skipped = False
        while True:
            j = buf.find(b"\xfd", i)
            if j < 0:
                skipped = skipped or i < n
                i = n
                break
            if j > i:
                skipped = True
            i = j
            if n - i < 12:
                break  # a header not yet complete: wait for more bytes
            _stx, plen, incompat, _compat, _seq, sysid, compid, id_lo, id_hi = HEADER.unpack_from(buf, i)
            signed = bool(incompat & SIGNED)
            total = 12 + plen + (13 if signed else 0)
            if incompat & ~SIGNED:
                counts.bad += 1  # an incompatibility flag this parser does not know: not a frame it can read
                i += 1
                continue
            if n - i < total:
                break
            msgid = id_lo | (id_hi << 16)
            known = BY_ID.get(msgid)
            if known is None:
                counts.ignored += 1  # foreign but well-formed as far as can be told: skip the whole frame
                i += total
                continue
            name, d = known
            end = i + 10 + plen
            if crc16(buf[i + 1:end], d.crc_extra) != int.from_bytes(buf[end:end + 2], "little"):
                counts.bad += 1
                i += 1  # a stray start byte or a damaged frame: resynchronise on the next one
                continue
            if not self._signature_ok(buf, i, end + 2, signed, sysid, compid):
                i += total
                continue
            payload = buf[i + 10:end]
            if plen < d.layout.size:
                payload = payload + bytes(d.layout.size - plen)
            counts.received += 1
            out.append(Frame(name, d.layout.unpack_from(payload), sysid, compid, signed))
            i += total
        if skipped:
            counts.bad += 1
        self._buf = buf[i:] if i < n else b""
        if len(self._buf) > 4096:
            self._buf = self._buf[-300:]  # never grow without bound on garbage
        return out

    def _signature_ok(self, buf: bytes, start: int, crc_end: int, signed: bool, sysid: int, compid: int) -> bool:
        sg = self.signing
        if sg is None:
            return True
        if not signed:
            self.counts.unsigned_dropped += 1
            return False
        link_id = buf[crc_end]
        stamp = int.from_bytes(buf[crc_end + 1:crc_end + 7], "little")
        digest = hashlib.sha256(sg.key + buf[start:crc_end + 7]).digest()[:6]
        # The signature first, then the replay test: a forged frame must not advance any timestamp.
        if digest != buf[crc_end + 7:crc_end + 13]:
            self.counts.badsig_dropped += 1
            return False
        stream = (link_id, sysid, compid)
        last = sg.streams.get(stream)
        if (last is not None and stamp <= last) or (last is None and stamp + MINUTE_10US < sg.timestamp):
            self.counts.badsig_dropped += 1  # replayed, reordered, or a new stream from the past
            return False
        sg.streams[stream] = stamp
        sg.timestamp = max(sg.timestamp, stamp)
        return True
