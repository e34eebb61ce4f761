"""Entry of ``xwing router``: a Zenoh router for places without zenohd (docs/deployment.md).

    xwing router --listen tcp/0.0.0.0:7447
    xwing router --config docker/zenohd.json5
"""

from __future__ import annotations

import argparse

from flight.cli_common import EXIT_OK, UsageError


def build_parser(command: str = "router") -> argparse.ArgumentParser:
    ro = argparse.ArgumentParser(
        prog=f"xwing {command}", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="A Zenoh router session: gcs and vehicles run in client mode and connect to it "
                    "(--zenoh-mode client --zenoh-connect ENDPOINT). Access control and TLS come from a Zenoh "
                    "config file (docker/zenohd.json5, docs/deployment.md).",
        epilog="examples:\n  xwing router --listen tcp/0.0.0.0:7447\n  xwing router --config docker/zenohd.json5")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="repeatable (default tcp/127.0.0.1:7447 unless the config file has endpoints)")
    ro.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")
    ro.add_argument("--config", metavar="FILE",
                    help="a Zenoh JSON5 config (ACL, TLS); --listen overrides its endpoints")
    ro.add_argument("--multicast", action="store_true", help="multicast scouting on (default off)")
    ro.add_argument("--duration", type=float, help="stop after this many seconds")
    ro.set_defaults(func=run)
    return ro


def run(args: argparse.Namespace) -> int:
    import signal
    import threading

    from flight.bus import Bus

    listen = args.listen or ([] if args.config else ["tcp/127.0.0.1:7447"])
    try:
        bus = Bus("router", listen, args.connect or (), True if args.multicast else None, args.config)
    except ValueError as err:
        raise UsageError(str(err)) from None
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    where = ", ".join(listen) if listen else f"the endpoints of {args.config}"
    print(f"xwing router: Zenoh router {bus.session.info.zid()} listening on {where}; Ctrl-C stops", flush=True)
    try:
        done.wait(args.duration)
    finally:
        bus.close()
    return EXIT_OK
