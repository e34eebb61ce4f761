"""What every xwing process does the same way: its Zenoh session, its signing key, its signals and loop."""

from __future__ import annotations

import signal


def bus_from_args(args):
    """The Zenoh session the command line asks for."""
    from flight.bus import Bus

    return Bus(mode=args.zenoh_mode, listen=args.zenoh_listen or (), connect=args.zenoh_connect or (),
               multicast=True if getattr(args, "zenoh_multicast", False) else None,
               config_file=getattr(args, "zenoh_config", None))


def signing_key_from_args(args) -> bytes | None:
    """--signing-key-file, else $XWING_MAVLINK_KEY (64 hex digits), else no signing."""
    from flight.mavlink_bridge import load_signing_key

    return load_signing_key(getattr(args, "signing_key_file", None))


def run_until_signalled(proc, bus, banner: str, duration: float | None) -> int:
    """Run ``proc.run(duration)``; SIGTERM/SIGINT end the loop cleanly; the bus is closed at the end."""

    def stop(*_):
        proc.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(banner, flush=True)
    try:
        proc.run(duration)
    finally:
        bus.close()
    return 0
