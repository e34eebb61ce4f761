"""Entry of ``xwing up`` (the ground server with simulated vehicles) and ``xwing gcs`` (the ground server alone,
real vehicles on the Zenoh network): their options become ``gcs.up.GcsSettings``.

    xwing up --vehicles 3 --airframe xwing-ag25 --no-browser
    xwing gcs --host 0.0.0.0 --allowed-host gcs.lab --zenoh-mode client --zenoh-connect tcp/10.0.0.2:7447
"""

from __future__ import annotations

import argparse

from flight.airframe import DEFAULT_AIRFRAME, available_airframes
from flight.cli_common import UsageError, airframe_arg, floats
from flight.control.params import VARIANTS
from flight.process import PRIORITIES, PRIORITY_NICE, add_zenoh_arguments

COMMANDS = ("up", "gcs")


def build_parser(command: str) -> argparse.ArgumentParser:
    """The parser of ``xwing up`` or ``xwing gcs`` (the same options; ``gcs`` starts no vehicle by default)."""
    if command == "up":
        p = argparse.ArgumentParser(
            prog="xwing up", formatter_class=argparse.RawDescriptionHelpFormatter,
            description="Starts the gcs and, per vehicle, an `xwing sim` and an `xwing flight` process; supervises "
                        "them and stops them on Ctrl-C. Prints the console URL with the operator token.",
            epilog="examples:\n  xwing up\n  xwing up --vehicles 3 --airframe xwing-ag25 --no-browser")
        vehicles_default = 1
    elif command == "gcs":
        p = argparse.ArgumentParser(
            prog="xwing gcs",
            description="The gcs without simulated vehicles: flight processes anywhere on the Zenoh network appear "
                        "as they publish their status.")
        vehicles_default = 0
    else:
        raise KeyError(command)
    names = ", ".join(available_airframes())
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="HTTP port of the console and API (default 8000)")
    p.add_argument("--vehicles", type=int, default=vehicles_default,
                   help=f"simulated vehicles to start (default {vehicles_default})")
    p.add_argument("--airframe", default=DEFAULT_AIRFRAME, help=f"airframe of the simulated vehicles ({names})")
    p.add_argument("--controller", default="indi", choices=VARIANTS)
    p.add_argument("--geofence", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="box geofence of the simulated vehicles [m] (default -10,-10,-1,10,10,8; 'none': off)")
    p.add_argument("--air-density", type=float, metavar="KG_M3",
                   help="air density of the simulated vehicles' hall [kg/m^3] (default 1.17; ISA sea level is "
                        "1.225; the controller does not know it)")
    add_zenoh_arguments(p, "where vehicles reach the gcs in peer mode (default tcp/127.0.0.1:7447)")
    p.add_argument("--home", help="tokens, runs and logs (default $XWING_HOME or ~/.xwing)")
    p.add_argument("--no-3d", action="store_true", help="no viser 3D view")
    p.add_argument("--view-port", type=int, metavar="PORT",
                   help="the 3D view's own port (default --port + 1): a separate origin, so the browser draws the "
                        "view in a process of its own and the console's page never waits for it; 0: through --port")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument("--origin", action="append", metavar="URL", help="another allowed browser origin")
    p.add_argument("--allowed-host", action="append", metavar="NAME",
                   help="another Host name the gcs answers to, e.g. the name or LAN address browsers use with "
                        "--host 0.0.0.0 (repeatable; always: 127.0.0.1, localhost, [::1], the bind address and the "
                        "hosts of --origin)")
    p.add_argument("--plan-budget", type=float, metavar="SECONDS",
                   help="planning time budget: a plan taking longer is refused (default 10)")
    p.add_argument("--bus-key-file", metavar="FILE",
                   help="the bus key that seals commands (default HOME/bus.key, created 0600 at first start; copy "
                        "it to each real vehicle: docs/security.md)")
    p.add_argument("--mavlink", action="append", metavar="URL",
                   help="a MAVLink endpoint for QGroundControl, MAVSDK or MAVProxy: udpin:HOST:PORT (listen, e.g. "
                        "udpin:127.0.0.1:14550) or udpout:HOST:PORT (repeatable; default none; docs/gcs.md)")
    p.add_argument("--mavlink-key-file", metavar="FILE",
                   help="the key a MAVLink tool signs with to command vehicles (default HOME/gcs-mavlink.key, "
                        "created 0600 at first start); unsigned links are read-only")
    p.add_argument("--hall-origin", metavar="LAT,LON,ALT",
                   help="the hall's origin for MAVLink's global positions [deg, deg, m AMSL] (default "
                        "47.397742,8.545594,488)")
    p.add_argument("--foxglove", action="store_true",
                   help="a live Foxglove WebSocket server: open ws://127.0.0.1:PORT/foxglove?token=VIEWER_TOKEN in "
                        "Foxglove (pose, transforms, thrust, trajectory, state, telemetry; docs/logs.md)")
    p.add_argument("--insecure-bus", action="store_true",
                   help="no bus key: vehicles obey anyone on the Zenoh network (bench use only)")
    p.add_argument("--vehicle-priority", choices=PRIORITIES, default="high",
                   help=f"CPU priority of the simulated vehicles' processes: high (nice {PRIORITY_NICE} where the "
                        "system allows it, the default: a browser or a build on this machine waits for them) or "
                        "normal (docs/sitl.md)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from gcs.auth import TokenFileError
    from gcs.up import GcsSettings, GroundStation

    kw: dict = {"host": args.host, "port": args.port, "vehicles": args.vehicles, "airframe": args.airframe,
                "controller": args.controller, "zenoh_mode": args.zenoh_mode or "peer", "scene": not args.no_3d,
                "zenoh_config": args.zenoh_config, "zenoh_multicast": args.zenoh_multicast,
                "origins": args.origin or [], "allowed_hosts": args.allowed_host or [],
                "insecure_bus": args.insecure_bus, "foxglove": args.foxglove,
                "vehicle_priority": args.vehicle_priority}
    if args.view_port is not None:
        kw["view_port"] = args.view_port
    if args.bus_key_file:
        kw["bus_key_file"] = args.bus_key_file
    if args.mavlink:
        kw["mavlink"] = args.mavlink
    if args.mavlink_key_file:
        kw["mavlink_key_file"] = args.mavlink_key_file
    if args.hall_origin:
        kw["hall_origin"] = tuple(floats(args.hall_origin, "--hall-origin", 3))
    if args.plan_budget is not None:
        kw["plan_budget"] = args.plan_budget
    if args.air_density is not None:
        kw["air_density"] = args.air_density
    if args.vehicles:
        airframe_arg(args.airframe)
    if args.geofence:
        kw["geofence"] = None if args.geofence == "none" else tuple(floats(args.geofence, "--geofence", 6))
    if args.zenoh_listen:
        kw["zenoh_listen"] = args.zenoh_listen
    if args.zenoh_connect:
        kw["zenoh_connect"] = args.zenoh_connect
    if args.home:
        kw["home"] = args.home
    try:
        settings = GcsSettings(**kw)
    except ValidationError as err:
        e = err.errors()[0]
        msg = str(e["msg"]).removeprefix("Value error, ")
        option = "-".join(str(x).replace("_", "-") for x in e["loc"])  # the field as the option is spelt
        raise UsageError(f"--{option}: {msg}" if e["loc"] else msg) from None
    try:
        station = GroundStation(settings)
    except TokenFileError as err:
        raise UsageError(str(err)) from None
    try:
        station.start()
    except (ValueError, OSError) as err:
        station.close()
        raise UsageError(str(err)) from None
    except BaseException:
        station.close()
        raise
    return station.serve(open_browser=not args.no_browser)
