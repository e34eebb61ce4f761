"""``xwing mavlink-sign``: a relay that signs a MAVLink tool's packets for the gcs's endpoint.

The gcs's MAVLink endpoint takes commands only from a link signed with its key (docs/gcs.md). MAVSDK (C++ and
its Python wrapper, 4.x) cannot sign. Run this beside the tool, on the same machine, with a copy of the key: it
relays the tool's MAVLink 2 frames to the endpoint signed (a new CRC for the signed flag, then MAVLink 2's
signature with its own timestamp), and the endpoint's frames back to the tool as they are. Whoever can reach the
relay's tool side commands the vehicles: it listens on loopback by default and answers only the first tool
that speaks to it.

    xwing mavlink-sign --gcs 127.0.0.1:14550 --tool 127.0.0.1:14540 [--key-file FILE]

Then the tool connects to the tool side: MAVSDK ``udpin://127.0.0.1:14540`` (it listens; the relay sends there)
works, as does ``udpout`` to a relay port given with ``--listen``. MAVLink 1 frames cannot be signed: dropped and
counted. Pure framing in :func:`resign`; the sockets in :func:`run`.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import socket
import sys
import time
from pathlib import Path

from flight.cli_common import EXIT_OK, UsageError, home
from flight.mavlink_wire import SIGNED, STX, Signing, seal

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

STX_V1 = 0xFE


def _crc_extra(msgid: int) -> int | None:
    cls = mavlink.mavlink_map.get(msgid)
    return None if cls is None else cls.crc_extra


def resign(data: bytes, signing: Signing, wall: float, counts: dict) -> bytes:
    """Every complete MAVLink 2 frame of the datagram ``data``, signed with ``signing`` (a signed one is signed
    again: the relay's key and timestamp); MAVLink 1 frames, unknown messages and garbage dropped and counted."""
    out = []
    i, n = 0, len(data)
    while i < n:
        if data[i] == STX_V1 and i + 1 < n:
            counts["v1_dropped"] = counts.get("v1_dropped", 0) + 1
            i += 8 + data[i + 1]
            continue
        if data[i] != STX or n - i < 12:
            counts["garbage"] = counts.get("garbage", 0) + 1
            j = data.find(bytes((STX,)), i + 1)
            i = n if j < 0 else j
            continue
        plen, incompat = data[i + 1], data[i + 2]
        total = 12 + plen + (13 if incompat & SIGNED else 0)
        if n - i < total:
            counts["garbage"] = counts.get("garbage", 0) + 1
            break
        msgid = int.from_bytes(data[i + 7:i + 10], "little")
        extra = _crc_extra(msgid)
        if extra is None:
            counts["unknown"] = counts.get("unknown", 0) + 1
        else:
            body = bytes((STX, plen, incompat | SIGNED)) + data[i + 3:i + 10 + plen]
            out.append(seal(body, extra, signing, wall))
            counts["signed"] = counts.get("signed", 0) + 1
        i += total
    return b"".join(out)


def _addr(text: str, flag: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536 or not host:
        raise UsageError(f"{flag}: give HOST:PORT (got '{text[:60]}')")
    return host, int(port)


def run(args: argparse.Namespace) -> int:
    from flight.busauth import BusKeyError, load_key

    gcs = _addr(args.gcs, "--gcs")
    tool = _addr(args.tool, "--tool") if args.tool else None
    listen = _addr(args.listen, "--listen") if args.listen else ("127.0.0.1", 0)
    key_file = Path(args.key_file) if args.key_file else home(args.home) / "gcs-mavlink.key"
    try:
        signing = Signing(load_key(key_file), link_id=args.link_id)
    except BusKeyError as err:
        raise UsageError(str(err)) from None
    to_gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    to_gcs.bind(("127.0.0.1" if gcs[0] in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
    side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        side.bind(listen)
    except OSError as err:
        raise UsageError(f"--listen {listen[0]}:{listen[1]}: {err.strerror}") from None
    peer = tool
    counts: dict[str, int] = {}
    running = True

    def stop(*_):
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"xwing mavlink-sign: tool side {side.getsockname()[0]}:{side.getsockname()[1]}"
          f"{f' -> {tool[0]}:{tool[1]}' if tool else ''}, gcs {gcs[0]}:{gcs[1]}, signing with {key_file}",
          flush=True)
    # The endpoint answers a peer once it heard one (QGroundControl's way); a tool that listens waits for the
    # vehicle's heartbeat first. So the relay sends a ground station's heartbeat of its own each second.
    beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    packer = mavlink.MAVLink(None, srcSystem=args.system_id, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
    next_beat = 0.0
    next_report = time.monotonic() + 10.0
    while running:
        if time.monotonic() >= next_beat:
            next_beat = time.monotonic() + 1.0
            to_gcs.sendto(resign(beat.pack(packer), signing, time.time(), {}), gcs)
        try:
            ready, _, _ = select.select([side, to_gcs], [], [], 0.5)
        except InterruptedError:
            continue
        for s in ready:
            try:
                data, addr = s.recvfrom(65535)
            except OSError:
                continue
            if s is side:
                if peer is None:
                    peer = addr  # the first tool that speaks: the relay answers it only
                if addr != peer:
                    counts["other_tool_dropped"] = counts.get("other_tool_dropped", 0) + 1
                    continue
                out = resign(data, signing, time.time(), counts)
                if out:
                    to_gcs.sendto(out, gcs)
            elif peer is not None:
                side.sendto(data, peer)
        if args.verbose and time.monotonic() > next_report:
            next_report = time.monotonic() + 10.0
            print(f"xwing mavlink-sign: {counts}", flush=True)
    print(f"xwing mavlink-sign: stopped; {counts}", flush=True)
    return EXIT_OK


def build_parser(command: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="xwing mavlink-sign", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Relay a MAVLink tool that cannot sign (MAVSDK) to the gcs's MAVLink endpoint, signing its "
                    "packets with the endpoint's key: the tool can then command vehicles (docs/gcs.md).",
        epilog="example (xwing up --mavlink udpin:127.0.0.1:14550; MAVSDK listens on udpin://127.0.0.1:14540):\n"
               "  xwing mavlink-sign --gcs 127.0.0.1:14550 --tool 127.0.0.1:14540")
    p.add_argument("--gcs", required=True, metavar="HOST:PORT", help="the gcs's endpoint (its udpin address)")
    p.add_argument("--tool", metavar="HOST:PORT",
                   help="where the tool listens (MAVSDK's udpin); without it, the first tool that sends to --listen")
    p.add_argument("--listen", metavar="HOST:PORT", help="the relay's tool side (default 127.0.0.1, a free port)")
    p.add_argument("--key-file", help="the endpoint's key (default HOME/gcs-mavlink.key)")
    p.add_argument("--home", help="gcs home (default $XWING_HOME or ~/.xwing)")
    p.add_argument("--link-id", type=int, default=7, choices=range(256), metavar="0..255",
                   help="MAVLink signing link id of the relay's stream (default 7)")
    p.add_argument("--system-id", type=int, default=254, choices=range(1, 256), metavar="1..255",
                   help="MAVLink system id of the relay's own heartbeat (default 254)")
    p.add_argument("-v", "--verbose", action="store_true", help="print the counts every 10 s")
    p.set_defaults(func=run)
    return p


if __name__ == "__main__":
    sys.exit(run(build_parser("mavlink-sign").parse_args()))
