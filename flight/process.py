"""What every xwing process does the same way: its Zenoh session, its signing key, its signals and loop."""

from __future__ import annotations

import argparse
import gc
import os
import signal
import threading
import time
from typing import Literal, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, Field

from flight.airframe import DEFAULT_AIRFRAME

Priority = Literal["high", "normal"]
"""A vehicle process's CPU priority (``raise_priority``); PRIORITIES its names, for command lines."""
PRIORITIES = get_args(Priority)
PRIORITY_NICE = -10
"""The nice value of a vehicle process at priority high: the CPU scheduler weighs it about 9x a default one, so
a browser rendering 3D in software, a compile or a busy loop on the same cores waits for it (it still gets
its share: this is a weight, not a real-time class, and a runaway loop cannot lock the machine)."""


class LinkSettings(BaseModel):
    """What a vehicle process (``xwing sim``, ``xwing flight``) is told: which vehicle, its airframe and FC
    link, its Zenoh session and keys. The entry modules fill it from the command line
    (``add_link_arguments`` / ``settings_from_args``); tests and scripts may build it directly."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vehicle: str = Field("x1", pattern=r"^[A-Za-z0-9_-]{1,32}$")
    airframe: str = DEFAULT_AIRFRAME
    fc: str = "udp:127.0.0.1:14550"
    zenoh_mode: Literal["peer", "client"] | None = None
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    zenoh_multicast: bool = False
    signing_key_file: str | None = None
    bus_key_file: str | None = None
    insecure_bus: bool = False
    priority: Priority = "high"
    """The CPU scheduler's priority: high (nice PRIORITY_NICE) keeps the vehicle's real-time loops ahead of a
    browser or a build on the same machine; ``raise_priority``."""
    duration: float | None = Field(None, gt=0.0, allow_inf_nan=False)


def add_zenoh_arguments(parser: argparse.ArgumentParser, listen_help: str) -> None:
    """The Zenoh session's options, the same for every process (docs/deployment.md)."""
    z = parser.add_argument_group("zenoh", "the Zenoh session (docs/deployment.md)")
    z.add_argument("--zenoh-mode", choices=["peer", "client"],
                   help="peer (default: one machine, endpoints given) or client (against a router)")
    z.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help=listen_help)
    z.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="e.g. a router tcp/192.168.1.10:7447 (repeatable)")
    z.add_argument("--zenoh-config", metavar="FILE",
                   help="a Zenoh JSON5 config (TLS, authentication); the options above override it")
    z.add_argument("--zenoh-multicast", action="store_true", help="multicast scouting on (default off)")


def add_link_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``LinkSettings``."""
    from flight.airframe import available_airframes

    parser.add_argument("--vehicle", default="x1", help="vehicle id: the key prefix xwing/ID/ (default x1)")
    parser.add_argument("--airframe", default=DEFAULT_AIRFRAME,
                        help=f"name or TOML path ({', '.join(available_airframes())})")
    parser.add_argument("--fc", default="udp:127.0.0.1:14550",
                        help="flight controller link udp:HOST:PORT (flight also serial:DEVICE:BAUD)")
    add_zenoh_arguments(parser, "e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--signing-key-file", help="MAVLink 2 signing key (32 bytes or 64 hex digits)")
    parser.add_argument("--bus-key-file", metavar="FILE",
                        help="the gcs's bus key: only messages sealed with it are obeyed (default "
                             "$XWING_BUS_KEY_FILE or ~/.xwing/bus.key; see docs/security.md)")
    parser.add_argument("--insecure-bus", action="store_true",
                        help="no bus key: obey commands from anyone on the Zenoh network (bench use only)")
    parser.add_argument("--priority", choices=PRIORITIES, default="high",
                        help=f"CPU priority: high (nice {PRIORITY_NICE}, where the system allows it; the default) "
                             "keeps this real-time loop ahead of other work on the machine, e.g. a browser")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")


AUTOGROUP = "/proc/self/autogroup"


def raise_priority(settings: LinkSettings, name: str) -> str:
    """Run this process at ``settings.priority``; returns what was done, in words (the process prints it).

    Call it before any thread starts (threads inherit it; Linux keeps a nice value per thread). Linux's
    autogroup schedules each session as one group first, so a session leader (what ``xwing up`` starts) sets its
    group's nice too; else a process run from a shell would raise the shell's whole session. Lowering a nice
    value needs CAP_SYS_NICE (root) or an RLIMIT_NICE that allows it; without, the process runs at its present
    priority and says so: never an error."""
    if settings.priority == "normal":
        return f"xwing {name}: priority normal"
    try:
        os.setpriority(os.PRIO_PROCESS, 0, PRIORITY_NICE)
    except OSError as err:
        return (f"xwing {name}: priority high refused ({err.strerror}: lowering the nice value needs root, "
                "CAP_SYS_NICE or an RLIMIT_NICE that allows it): running at normal priority")
    group = ""
    if os.path.exists(AUTOGROUP) and os.getsid(0) == os.getpid():
        try:
            with open(AUTOGROUP, "w") as f:
                f.write(str(PRIORITY_NICE))
            group = " (its session's scheduling group too)"
        except OSError as err:
            group = f" (its session's scheduling group refused: {err.strerror})"
    return f"xwing {name}: priority high: nice {PRIORITY_NICE}{group}"


S = TypeVar("S", bound=BaseModel)


def settings_from_args(cls: type[S], args: argparse.Namespace, **converted) -> S:
    """``cls`` from the parsed command line: every field of ``cls`` that the namespace holds (lists become
    tuples), then ``converted`` (fields the entry parsed itself); a UsageError naming the option otherwise."""
    from pydantic import ValidationError

    from flight.cli_common import UsageError

    kw = {}
    for name in cls.model_fields:
        if name in converted:
            kw[name] = converted[name]
        elif hasattr(args, name):
            value = getattr(args, name)
            kw[name] = tuple(value) if isinstance(value, list) else value
    kw = {k: v for k, v in kw.items() if v is not None or cls.model_fields[k].default is None}
    try:
        return cls(**kw)
    except ValidationError as err:
        e = err.errors()[0]
        msg = str(e["msg"]).removeprefix("Value error, ")
        flag = "--" + "-".join(str(x) for x in e["loc"][:1]).replace("_", "-") if e["loc"] else ""
        raise UsageError(f"{flag}: {msg}" if flag else msg) from None


def bus_auth(settings: LinkSettings, sender: str):
    """The bus authenticator: the key of --bus-key-file, else $XWING_BUS_KEY_FILE, else ~/.xwing/bus.key (a
    BusKeyError, exit code 2, when there is none); None with --insecure-bus (said on stderr)."""
    import sys

    from flight.busauth import KEY_ENV, BusAuth, default_key_path, load_key

    if settings.insecure_bus:
        print(f"xwing {sender}: --insecure-bus: commands from ANY process that reaches this Zenoh network are "
              "obeyed", file=sys.stderr, flush=True)
        return None
    path = settings.bus_key_file or os.environ.get(KEY_ENV) or default_key_path()
    return BusAuth(load_key(path), sender)


def open_bus(settings: LinkSettings, sender: str):
    """The Zenoh session the settings ask for, sealing and checking with the bus key (``sender``: this
    process's name in its authenticators, e.g. ``flight.x1``)."""
    from flight.bus import Bus

    auth = bus_auth(settings, sender)
    return Bus(mode=settings.zenoh_mode, listen=settings.zenoh_listen, connect=settings.zenoh_connect,
               multicast=True if settings.zenoh_multicast else None, config_file=settings.zenoh_config, auth=auth)


def signing_key(settings: LinkSettings) -> bytes | None:
    """--signing-key-file, else $XWING_MAVLINK_KEY (64 hex digits), else no signing."""
    from flight.mavlink_bridge import load_signing_key

    return load_signing_key(settings.signing_key_file)


PARENT_ENV = "XWING_PARENT_PID"
"""Set by the launcher: the process ends soon after that parent is gone (``xwing up`` killed)."""
EXIT_GRACE = 1.0
"""Seconds the interpreter's exit may take after the loop and the bus closed before the process ends anyway."""
ORPHAN_GRACE = 0.7
"""Seconds an orphan flies on before it stops: the gcs heartbeat failsafe (0.5 s) puts it in hold first."""


def watch_parent(proc, poll: float = 0.1) -> None:
    """When $XWING_PARENT_PID names our parent and it dies, stop ``proc`` after ORPHAN_GRACE (a thread)."""
    want = os.environ.get(PARENT_ENV)
    if not want or not want.isdigit():
        return

    def watch():
        # Watches to the end, a stop already under way too: a process whose loop has stopped can still hang in
        # its exit (a Zenoh thread that never ends), and an orphan must not live on.
        while True:
            if os.getppid() != int(want):
                print(f"xwing: parent {want} is gone: stopping in {ORPHAN_GRACE:g} s", flush=True)
                if proc.running:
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
        # The interpreter's exit waits for every non-daemon thread, Zenoh's callback threads among them, and one
        # of those has been seen never to end (2026-12-24: a flight process alive 20 s after its gcs was gone).
        exit_anyway = threading.Timer(EXIT_GRACE, lambda: os._exit(0))
        exit_anyway.daemon = True
        exit_anyway.start()
    return 0
