"""What every xwing process does the same way: its Zenoh session, its signing key, its signals and loop."""

from __future__ import annotations

import gc
import os
import signal
import threading
import time


def bus_auth_from_args(args, sender: str):
    """The bus authenticator: the key of --bus-key-file, else $XWING_BUS_KEY_FILE, else ~/.xwing/bus.key (a
    BusKeyError, exit code 2, when there is none); None with --insecure-bus (said on stderr)."""
    import sys

    from flight.busauth import KEY_ENV, BusAuth, default_key_path, load_key

    if getattr(args, "insecure_bus", False):
        print(f"xwing {sender}: --insecure-bus: commands from ANY process that reaches this Zenoh network are "
              "obeyed", file=sys.stderr, flush=True)
        return None
    path = getattr(args, "bus_key_file", None) or os.environ.get(KEY_ENV) or default_key_path()
    return BusAuth(load_key(path), sender)


def bus_from_args(args, sender: str):
    """The Zenoh session the command line asks for, sealing and checking with the bus key (``sender``: this
    process's name in its authenticators, e.g. ``flight.x1``)."""
    from flight.bus import Bus

    auth = bus_auth_from_args(args, sender)
    return Bus(mode=args.zenoh_mode, listen=args.zenoh_listen or (), connect=args.zenoh_connect or (),
               multicast=True if getattr(args, "zenoh_multicast", False) else None,
               config_file=getattr(args, "zenoh_config", None), auth=auth)


def signing_key_from_args(args) -> bytes | None:
    """--signing-key-file, else $XWING_MAVLINK_KEY (64 hex digits), else no signing."""
    from flight.mavlink_bridge import load_signing_key

    return load_signing_key(getattr(args, "signing_key_file", None))


PARENT_ENV = "XWING_PARENT_PID"
"""Set by the launcher: the process ends soon after that parent is gone (``xwing up`` killed)."""
ORPHAN_GRACE = 0.7
"""Seconds an orphan flies on before it stops: the gcs heartbeat failsafe (0.5 s) puts it in hold first."""


def watch_parent(proc, poll: float = 0.1) -> None:
    """When $XWING_PARENT_PID names our parent and it dies, stop ``proc`` after ORPHAN_GRACE (a thread)."""
    want = os.environ.get(PARENT_ENV)
    if not want or not want.isdigit():
        return

    def watch():
        while proc.running:
            if os.getppid() != int(want):
                print(f"xwing: parent {want} is gone: stopping in {ORPHAN_GRACE:g} s", flush=True)
                time.sleep(ORPHAN_GRACE)
                proc.running = False
                time.sleep(0.4)  # a clean stop first; a Zenoh session that will not close must not keep us
                os._exit(0)
            time.sleep(poll)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def refuse_duplicate(bus, vehicle: str, listen: float = 0.6) -> None:
    """Raise if another flight process already publishes ``vehicle``'s status (two processes, one id)."""
    from flight import schemas as S

    heard = []
    sub = bus.subscribe(S.key(vehicle, "status"), lambda _k, p: heard.append(p), verify=True)  # a spoof blocks nothing
    time.sleep(listen)
    bus.unsubscribe(sub)  # (kept, it would hear this process's own status for ever)
    if heard:
        raise ValueError(f"vehicle '{vehicle}' is already live on this Zenoh network (its status is published by "
                         "another process): stop it first, or choose another --vehicle")


def run_until_signalled(proc, bus, banner: str, duration: float | None) -> int:
    """Run ``proc.run(duration)``; SIGTERM/SIGINT end the loop cleanly; the bus is closed at the end."""

    def stop(*_):
        proc.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    watch_parent(proc)
    # Everything imported and built so far lives as long as the process: out of the collector's sight, a full
    # collection no longer walks it (one took 130 ms inside a control tick, beyond the FC's 100 ms timeout).
    gc.collect()
    gc.freeze()
    print(banner, flush=True)
    try:
        proc.run(duration)
    finally:
        bus.close()
    return 0
