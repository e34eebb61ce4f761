"""The ``xwing`` command line: finds the subcommand's entry module and hands it the rest of the arguments.

Nothing of any process is imported before the subcommand is known: ``xwing flight`` on the vehicle's computer
loads the flight process's modules only (its install has no fastapi, viser or plotly), and ``xwing --help`` is
quick on a slow machine. Each entry module has ``build_parser(command)``; its parser's ``func`` runs the command.

Exit codes: 0 success, 1 the question has no answer (e.g. no steady flight at that speed), 2 bad input.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from flight.cli_common import EXIT_BAD_INPUT, EXIT_NO_RESULT, UsageError, glue_negative_values

COMMANDS: dict[str, tuple[str, str, str]] = {
    # name: (entry module, the extra it needs, one line of help)
    "up": ("gcs.main", "gcs", "the ground server with simulated vehicles: the console at http://127.0.0.1:8000"),
    "gcs": ("gcs.main", "gcs", "only the ground server (real vehicles on the Zenoh network)"),
    "flight": ("flight.main", "flight", "the onboard flight process"),
    "sim": ("sim.main", "sim", "real-time simulator playing the flight controller over MAVLink"),
    "router": ("gcs.router", "flight", "a Zenoh router for places without zenohd"),
    "mavlink-sign": ("gcs.mavlink_sign", "gcs", "sign a MAVLink tool's packets for the gcs's endpoint (MAVSDK cannot)"),
    "plan": ("gcs.tools", "gcs", "plan a minimum-snap trajectory and check it against an airframe"),
    "logs": ("gcs.tools", "gcs", "list the recorded flights (MCAP)"),
    "analyze": ("gcs.tools", "gcs", "a flight's numbers from its log; a self-contained HTML report"),
    "trim": ("sim.lab.cli", "sim", "steady level flight: attitude, thrust, power, J/m"),
    "aero": ("sim.lab.cli", "sim", "airfoil polar over the full angle range"),
    "experiment": ("sim.lab.cli", "sim", "fly the controller against the simulator in lockstep and report metrics"),
    "experiments": ("sim.lab.cli", "sim", "the thesis's chapter 8 experiments as reports (HTML + JSON)"),
    "schema": ("flight.schema_tool", "flight", "the JSON Schema of the bus's messages and each topic's encoding"),
}
PACKAGES = ("flight", "sim", "gcs", "xwing")

USAGE = "usage: xwing [-h] COMMAND [options]   (xwing COMMAND --help for its options)"


def overview() -> str:
    width = max(map(len, COMMANDS))
    lines = [USAGE, "", "X-wing quadrotor: simulator, flight stack, ground station", "", "commands:"]
    lines += [f"  {name.ljust(width)}  {text}" for name, (_, _, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(overview())
        return 0 if args else EXIT_BAD_INPUT
    command, rest = args[0], args[1:]
    if command not in COMMANDS:
        print(f"{USAGE}\nxwing: error: unknown command '{command[:40]}' (choose from {', '.join(COMMANDS)})",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    entry, extra, _ = COMMANDS[command]
    try:
        parser = importlib.import_module(entry).build_parser(command)
        ns = parser.parse_args(glue_negative_values(rest))
        return ns.func(ns)
    except UsageError as err:
        print(f"xwing {command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ConnectionError as err:  # a router or link not there: not bad input, but no traceback either
        print(f"xwing {command}: error: {err}", file=sys.stderr)
        return EXIT_NO_RESULT
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] in PACKAGES:
            raise
        # An install with fewer extras (the vehicle's computer has only the flight one).
        print(f"xwing {command}: error: needs the {extra} extra ({err.name} is not installed): "
              f"pip install 'xwing[{extra}]'", file=sys.stderr)
        return EXIT_BAD_INPUT

if __name__ == "__main__":
    sys.exit(main())
