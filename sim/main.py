"""Entry of ``xwing sim``: the real-time simulator playing the flight controller, from its typed settings.

    xwing sim --vehicle x1 --fc udp:127.0.0.1:14550 --seed 3 --battery-soc 0.8
"""

from __future__ import annotations

import argparse
from typing import Literal

from pydantic import Field

from flight.airframe import AIR_DENSITY_LIMITS, RHO_AIR, RHO_SEA_LEVEL
from flight.cli_common import EXIT_OK, UsageError
from flight.process import LinkSettings, add_link_arguments, settings_from_args


class SimSettings(LinkSettings):
    """The simulator: its link (``LinkSettings``, ``fc`` the UDP port its FC emulator listens on) and plant."""

    seed: int = 0
    noise: Literal["on", "off"] = "on"
    battery_soc: float = Field(1.0, ge=0.0, le=1.0, allow_inf_nan=False)
    air_density: float = Field(RHO_AIR, ge=AIR_DENSITY_LIMITS[0], le=AIR_DENSITY_LIMITS[1], allow_inf_nan=False)
    """Air density of the simulated hall [kg/m^3] (the thrust map holds at RHO_AIR; docs/model.md)."""
    sync_wait: float = Field(0.010, ge=0.0, le=0.1, allow_inf_nan=False)
    """Armed, with no new motor command for a period: wait up to this long [s] for it, pausing the plant."""


def build_parser(command: str = "sim") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"xwing {command}",
        description="The plant at 1 kHz in real time, an FC emulator on --fc (UDP), mocap and truth on Zenoh, "
                    "sim control as a Zenoh queryable.")
    add_link_arguments(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", choices=["on", "off"], default="on")
    p.add_argument("--battery-soc", type=float, default=1.0, help="initial state of charge 0..1")
    p.add_argument("--air-density", type=float, default=RHO_AIR,
                   help=f"air density of the simulated hall [kg/m^3] (default {RHO_AIR:g}; ISA sea level"
                        f" {RHO_SEA_LEVEL:g})")
    p.add_argument("--sync-wait", type=float, default=0.010,
                   help="armed, with no new motor command for a period: wait up to this long [s] for it, "
                        "pausing the plant (a starved host slows the simulation instead of the controller "
                        "falling behind it); 0 for a strictly wall-clock plant")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    try:
        return simulate(settings_from_args(SimSettings, args))
    except ValueError as err:  # a BusKeyError, a bad --fc URL, a vehicle id already live: bad input
        raise UsageError(str(err)) from None


def simulate(s: SimSettings) -> int:
    """Run the simulator until a signal (or ``s.duration``)."""
    from flight.process import open_bus, raise_priority, run_until_signalled, signing_key

    # First: the imports (the plant's numba cache) run at it, and every thread started later inherits it.
    print(raise_priority(s, "sim"), flush=True)
    from flight.airframe import get_airframe
    from flight.mavlink_bridge import UdpLink
    from sim.runner import SimProcess

    af = get_airframe(s.airframe)
    host, port = UdpLink.parse(s.fc)
    key = signing_key(s)
    bus = open_bus(s, f"sim.{s.vehicle}")
    proc = SimProcess(af, s.vehicle, (host, port), bus, seed=s.seed, noise=s.noise == "on", signing_key=key,
                      battery_soc=s.battery_soc, sync_wait=s.sync_wait, air_density=s.air_density)
    run_until_signalled(proc, bus, f"xwing sim: vehicle {s.vehicle} ({af.name}) FC on udp:{host}:{port}",
                        s.duration)
    return EXIT_OK
