"""Entry of ``xwing flight``: the onboard flight process, from its typed settings.

    xwing flight --vehicle x1 --fc serial:/dev/ttyAMA0:921600 --zenoh-mode client --zenoh-connect tcp/GCS:7447

Imports only what the vehicle's computer installs (``pip install 'xwing[flight]'``: no fastapi, viser, plotly).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from flight.cli_common import EXIT_OK, UsageError, floats, home_default
from flight.control.params import VARIANTS
from flight.process import LinkSettings, add_link_arguments, settings_from_args

Variant = Literal[VARIANTS]  # type: ignore[valid-type]  (one source: flight/control/params.py)


class FlightSettings(LinkSettings):
    """The flight process: its link (``LinkSettings``) and what it flies with."""

    controller: Variant = "indi"
    geofence: tuple[float, float, float, float, float, float] | None = None
    """Box X0,Y0,Z0,X1,Y1,Z1 [m]: a breach holds, then lands; None: no fence."""
    log_dir: Path | None = Field(default_factory=lambda: home_default() / "onboard")
    """The onboard inner-loop log, one file per flight; None: off."""

    @field_validator("geofence")
    @classmethod
    def _box(cls, box):
        if box is not None and not all(lo < hi for lo, hi in zip(box[:3], box[3:], strict=True)):
            raise ValueError(f"each lower corner below its upper one (got {box})")
        return box


def build_parser(command: str = "flight") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"xwing {command}",
        description="The onboard flight process: estimator, supervisor and controller driven by the FC's IMU "
                    "stream; commands and telemetry on Zenoh under xwing/ID/.")
    add_link_arguments(p)
    p.add_argument("--controller", default="indi", choices=VARIANTS)
    p.add_argument("--geofence", metavar="X0,Y0,Z0,X1,Y1,Z1", help="box geofence [m]: breach -> hold, then land")
    p.add_argument("--log-dir", default=str(home_default() / "onboard"),
                   help="the onboard inner-loop log, one file per flight ('none': off; default ~/.xwing/onboard)")
    p.set_defaults(func=run)
    return p


def settings(args: argparse.Namespace) -> FlightSettings:
    fence = tuple(floats(args.geofence, "--geofence", 6)) if args.geofence else None
    log_dir = None if args.log_dir == "none" else Path(args.log_dir)
    return settings_from_args(FlightSettings, args, geofence=fence, log_dir=log_dir)


def run(args: argparse.Namespace) -> int:
    try:
        return fly(settings(args))
    except ValueError as err:  # a BusKeyError, a bad --fc URL, a vehicle id already live: bad input
        raise UsageError(str(err)) from None


def fly(s: FlightSettings) -> int:
    """Run the flight process until a signal (or ``s.duration``)."""
    from flight.process import open_bus, raise_priority, refuse_duplicate, run_until_signalled, signing_key

    # First: the imports (the controller's numba cache) run at it, and every thread started later inherits it.
    print(raise_priority(s, "flight"), flush=True)
    from flight.airframe import get_airframe
    from flight.mavlink_bridge import open_link
    from flight.runtime import FlightProcess

    af = get_airframe(s.airframe)
    link = open_link(s.fc)  # validates the URL before anything else starts
    link.close()
    fence = None
    if s.geofence:
        from flight.traj.feasibility import Geofence

        fence = Geofence.box(*s.geofence)
    key = signing_key(s)
    bus = open_bus(s, f"flight.{s.vehicle}")
    try:
        refuse_duplicate(bus, s.vehicle)
    except ValueError:
        bus.close()
        raise
    proc = FlightProcess(af, s.vehicle, s.fc, bus, controller=s.controller, signing_key=key, geofence=fence,
                         log_dir=None if s.log_dir is None else str(s.log_dir))
    run_until_signalled(proc, bus, f"xwing flight: vehicle {s.vehicle} ({af.name}, {s.controller}) FC {s.fc}",
                        s.duration)
    return EXIT_OK
