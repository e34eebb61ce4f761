"""The ground's offline commands: ``xwing plan`` (a trajectory and its feasibility, no server), ``xwing logs``
and ``xwing analyze`` (the recorded flights)."""

from __future__ import annotations

import argparse
import json

from flight.airframe import DEFAULT_AIRFRAME, available_airframes
from flight.cli_common import EXIT_NO_RESULT, EXIT_OK, UsageError, airframe_arg, floats, home, table

COMMANDS = ("plan", "logs", "analyze")

BUILTIN_OPTIONS = {
    "accel_g": "--accel-g", "radius": "--radius", "laps": "--laps", "ramp": "--ramp", "speed": "--speed",
    "size": "--size", "length": "--length", "width": "--width", "height": "--height", "altitude": "--altitude",
    "duration": "--duration",
}


# ---- xwing plan ---------------------------------------------------------------------------------
def _plan_fence(args: argparse.Namespace):
    """The --geofence box or --geofence-polygon prism, or None."""
    from flight.traj import feasibility

    if args.geofence and args.geofence_polygon:
        raise UsageError("--geofence and --geofence-polygon: give one")
    if args.geofence:
        x0, y0, z0, x1, y1, z1 = floats(args.geofence, "--geofence", 6)
        return feasibility.Geofence.box(x0, y0, z0, x1, y1, z1)
    if args.geofence_polygon:
        v = floats(args.geofence_polygon, "--geofence-polygon")
        if len(v) % 2 or len(v) < 6:
            raise UsageError("--geofence-polygon: give at least three x,y corners")
        zlo, zhi = floats(args.fence_z, "--fence-z", 2)
        return feasibility.Geofence(z_min=zlo, z_max=zhi, polygon=tuple(zip(v[0::2], v[1::2], strict=True)))
    return None


def _plan_trajectory(args: argparse.Namespace, fence):
    """The built-in or the waypoint file's minimum-snap trajectory."""
    from flight.traj import builtins, planner, waypoints

    if args.builtin:
        if args.waypoints:
            raise UsageError("give a WAYPOINTS file or --builtin, not both")
        params = {k: getattr(args, k) for k in BUILTIN_OPTIONS if getattr(args, k) is not None}
        if args.builtin not in ("hover", "takeoff", "land"):
            params["yaw"] = args.yaw or "follow"
        if args.builtin == "line":
            params.pop("speed", None)
            if args.vmax is not None:
                params["v_max"] = args.vmax
            if args.amax is not None:
                params["a_max"] = args.amax
        return builtins.build(args.builtin, **params)
    if not args.waypoints:
        raise UsageError("give a WAYPOINTS file (.yaml, .json, .csv) or --builtin NAME")
    wps = waypoints.load(args.waypoints)
    from gcs.mission import first_outside

    outside = first_outside(fence, wps)
    if outside:
        raise UsageError(outside)
    opts = planner.PlanOptions(v_max=args.vmax or wps.v_max or 2.0, a_max=args.amax or wps.a_max or 4.0,
                               yaw=args.yaw or wps.yaw or "follow", yaw_deg=args.yaw_deg)
    return planner.plan(wps, opts)


def _print_report(traj, af, limits, report, output: str | None) -> None:
    r = report
    print(f"{traj.metadata.get('name')}: {traj.position.segments} segments, duration {r.duration:.2f} s, "
          f"yaw {traj.yaw_mode}, airframe {af.name}")
    print(f"peaks: speed {r.peak_speed:.2f} m/s, acceleration {r.peak_accel_g:.2f} g, "
          f"thrust per motor {100 * r.peak_thrust_share:.0f} % of max (with {100 * limits.thrust_margin:.0f} % "
          f"margin), tilt {r.peak_tilt_deg:.1f} deg, body rate {r.peak_body_rate:.2f} rad/s, "
          f"lowest {r.min_altitude:.2f} m" + (f", fence margin {r.min_fence_margin:.2f} m"
                                              if r.min_fence_margin is not None else ""))
    if r.feasible:
        print("feasible")
    else:
        print(f"INFEASIBLE: {len(r.violations)} violation(s)")
        for v in r.violations:
            print(f"  - {v.message()}")
    if output:
        print(f"wrote {output}")


def cmd_plan(args: argparse.Namespace) -> int:
    from flight.traj import feasibility, waypoints
    from flight.traj.minsnap import PlanError
    from flight.traj.trajectory import trajectory_schema

    if args.schema:
        print(json.dumps(trajectory_schema(), indent=2))
        return EXIT_OK
    af = airframe_arg(args.airframe)
    try:
        fence = _plan_fence(args)
        lim_kw = {"tilt_max_deg": args.tilt_max, "body_rate_max": args.rate_max, "z_min": args.zmin,
                  "duration_max": args.duration_max, "thrust_margin": args.thrust_margin, "geofence": fence}
        if args.vmax is not None:
            lim_kw["v_max"] = args.vmax
        if args.amax is not None:
            lim_kw["a_max"] = args.amax
        limits = feasibility.Limits(**lim_kw)
        traj = _plan_trajectory(args, fence)
    except (PlanError, waypoints.WaypointError) as err:
        raise UsageError(str(err)) from None
    report = feasibility.check(traj, af, limits)
    traj.metadata["airframe"] = af.name
    traj.metadata["feasible"] = report.feasible
    if args.output:
        try:
            with open(args.output, "w") as fh:
                fh.write(traj.to_json(indent=1))
        except OSError as err:
            raise UsageError(f"-o: cannot write '{args.output}': {err.strerror}") from None
    if args.json:
        print(json.dumps({"name": traj.metadata.get("name"), "segments": traj.position.segments,
                          "yaw": traj.yaw_mode, "airframe": af.name, "report": report.as_dict(),
                          "output": args.output}, indent=2))
    else:
        _print_report(traj, af, limits, report, args.output)
    return EXIT_OK if report.feasible else EXIT_NO_RESULT


# ---- xwing logs, xwing analyze ------------------------------------------------------------------
def cmd_logs(args: argparse.Namespace) -> int:
    from gcs.analyze import list_logs

    logs = list_logs(home(args.home) / "logs")
    if args.json:
        print(json.dumps(logs, indent=2))
        return EXIT_OK
    if not logs:
        print(f"no flights in {home(args.home) / 'logs'}")
        return EXIT_OK
    rows = [[e["name"], e.get("vehicle", "?"), str(e.get("airframe")), f"{e.get('duration', 0):.1f}",
             f"{e['size'] / 1e6:.2f}", "yes" if e.get("complete") else "cut"] for e in logs]
    print(table(["log", "vehicle", "airframe", "duration s", "MB", "complete"], rows))
    return EXIT_OK


def cmd_logs_export(args: argparse.Namespace) -> int:
    """``xwing logs export LOG --foxglove``: a copy of the log with Foxglove's schemas added (gcs/foxglove.py)."""
    import sys
    from pathlib import Path

    from gcs.foxglove import export

    if not args.foxglove:
        raise UsageError("export: give --foxglove (the format to add; the only one so far)")
    src = Path(args.log)
    if not src.is_file():
        raise UsageError(f"LOG: '{args.log}' is not a file")
    dst = Path(args.output) if args.output else src.with_name(src.name.removesuffix(".mcap") + ".foxglove.mcap")
    if dst.resolve() == src.resolve():
        raise UsageError("-o: the output must not be the log itself (the original is kept)")
    try:
        counts = export(src, dst, progress=lambda n: print(f"\rread {n} messages", end="", file=sys.stderr, flush=True))
    except ValueError as err:
        dst.unlink(missing_ok=True)
        raise UsageError(str(err)) from None
    except OSError as err:
        dst.unlink(missing_ok=True)
        raise UsageError(f"cannot write '{dst}': {err.strerror}") from None
    print("", file=sys.stderr)
    if args.json:
        print(json.dumps({"output": str(dst), "messages": counts}, indent=2))
    else:
        print(table(["topic", "messages"], [[k, str(v)] for k, v in sorted(counts.items())]))
        print(f"wrote {dst}")
    return EXIT_OK


def cmd_analyze(args: argparse.Namespace) -> int:
    from gcs.analyze import LogError, analyze, read_log, report_html

    try:
        log = read_log(args.log)
        res = analyze(log)
    except LogError as err:
        raise UsageError(str(err)) from None
    if args.html:
        try:
            with open(args.html, "w") as fh:
                fh.write(report_html(log, res))
        except OSError as err:
            raise UsageError(f"--html: cannot write '{args.html}': {err.strerror}") from None
    if args.json:
        print(json.dumps(res, indent=2))
        return EXIT_OK
    tr = res["tracking"]
    print(f"{res['file']}: vehicle {res['vehicle']}, {res['airframe']}, {res['controller']}, "
          f"{res['duration']:.1f} s, {res['distance']:.1f} m" + ("" if res["complete"] else " (cut by a crash)"))
    if tr["rms_position_error"] is not None:
        print(f"tracking: RMS {100 * tr['rms_position_error']:.2f} cm, max {100 * tr['max_position_error']:.2f} cm, "
              f"altitude RMS {100 * tr['rms_altitude_error']:.2f} cm over {len(tr['segments'])} segment(s)")
    b = res.get("battery")
    if b:
        jm = f", {b['energy_per_metre']:.0f} J/m" if b["energy_per_metre"] else ""
        print(f"battery: {b['start_voltage']:.2f} -> {b['min_voltage']:.2f} V, mean {b['mean_power']:.0f} W, "
              f"energy {b['energy'] / 1000:.2f} kJ{jm}")
        print(f"motors: saturated {', '.join(f'{100 * x:.1f} %' for x in res['motors']['saturation_share'])}; "
              f"INDI residual RMS {res['indi_residual_rms']:.3f} N m")
    if args.html:
        print(f"report: {args.html}")
    return EXIT_OK


# ---- parsers ------------------------------------------------------------------------------------
def build_parser(command: str) -> argparse.ArgumentParser:
    """The parser of one of ``COMMANDS``."""
    raw = argparse.RawDescriptionHelpFormatter
    if command == "plan":
        names = ", ".join(available_airframes())
        pl = argparse.ArgumentParser(
            prog="xwing plan", formatter_class=raw,
            description="Plan a minimum-snap trajectory through waypoints (YAML, JSON, CSV) or a built-in, and check "
                        "its feasibility for an airframe. Exit code 0 feasible, 1 infeasible, 2 bad input.",
            epilog="examples:\n  xwing plan mission.yaml --airframe xwing-naca0015 --vmax 3 --amax 5 -o traj.json\n"
                   "  xwing plan --builtin circle --accel-g 3 --radius 2.5 --laps 3\n"
                   "  xwing plan --builtin racetrack --length 40 --width 15 --speed 10 "
                   "--geofence=-30,-22,0,30,22,8\n"
                   "  xwing plan --schema > trajectory.schema.json")
        pl.add_argument("waypoints", nargs="?", help="waypoint file: .yaml/.yml, .json or .csv")
        pl.add_argument("--builtin", choices=["hover", "takeoff", "land", "line", "circle", "figure8", "lemniscate",
                                              "racetrack"], help="a built-in trajectory instead of a file")
        pl.add_argument("--airframe", default=DEFAULT_AIRFRAME, help=f"name or TOML path ({names})")
        pl.add_argument("--vmax", type=float, help="speed limit for time allocation and the check [m/s]")
        pl.add_argument("--amax", type=float, help="acceleration limit for time allocation and the check [m/s^2]")
        pl.add_argument("--yaw", choices=["follow", "fixed", "waypoints"], help="yaw law (default follow)")
        pl.add_argument("--yaw-deg", type=float, default=0.0, help="heading for --yaw fixed [deg]")
        for key, flag in BUILTIN_OPTIONS.items():
            pl.add_argument(flag, dest=key, type=float, help=f"built-in parameter {key}")
        pl.add_argument("--geofence", metavar="X0,Y0,Z0,X1,Y1,Z1", help="box geofence [m]")
        pl.add_argument("--geofence-polygon", metavar="X,Y;X,Y;...", help="polygon prism geofence corners [m]")
        pl.add_argument("--fence-z", default="0,3", metavar="ZMIN,ZMAX", help="height range of a polygon fence [m]")
        pl.add_argument("--tilt-max", type=float, default=80.0, help="thrust-axis tilt limit [deg] (default 80)")
        pl.add_argument("--rate-max", type=float, default=8.0, help="body-rate limit [rad/s] (default 8)")
        pl.add_argument("--zmin", type=float, default=0.0, help="lowest allowed height [m] (default 0)")
        pl.add_argument("--duration-max", type=float, default=300.0, help="longest flight [s] (default 300)")
        pl.add_argument("--thrust-margin", type=float, default=0.2,
                        help="thrust kept for aerodynamics (default 0.2)")
        pl.add_argument("-o", "--output", help="write the trajectory JSON here")
        pl.add_argument("--json", action="store_true", help="print the report as JSON")
        pl.add_argument("--schema", action="store_true", help="print the trajectory JSON Schema and exit")
        pl.set_defaults(func=cmd_plan)
        return pl
    if command == "logs":
        lg = argparse.ArgumentParser(
            prog="xwing logs", formatter_class=raw,
            description="Flights recorded by the gcs, arm to disarm, in HOME/logs; `export` converts one.",
            epilog="examples:\n  xwing logs\n"
                   "  xwing logs export ~/.xwing/logs/x1-20261215-101500.mcap --foxglove  (writes ...foxglove.mcap)")
        lg.add_argument("--home", help="gcs home (default $XWING_HOME or ~/.xwing)")
        lg.add_argument("--json", action="store_true")
        lg.set_defaults(func=cmd_logs)
        sub = lg.add_subparsers(dest="action", metavar="{export}")
        ex = sub.add_parser("export", help="a copy of a log with Foxglove's schemas added (pose, transforms, thrust, "
                                           "trajectory), chunked and indexed")
        ex.add_argument("log", help="an MCAP flight log (older ones too)")
        ex.add_argument("--foxglove", action="store_true", help="add Foxglove's well-known schemas (docs/logs.md)")
        ex.add_argument("-o", "--output", help="where to write (default LOG with .foxglove.mcap)")
        ex.add_argument("--json", action="store_true", help="print the counts as JSON")
        ex.set_defaults(func=cmd_logs_export)
        return lg
    if command == "analyze":
        an = argparse.ArgumentParser(
            prog="xwing analyze", formatter_class=raw,
            description="A flight's numbers from its log; a self-contained HTML report.",
            epilog="examples:\n  xwing analyze ~/.xwing/logs/x1-20261215-101500.mcap\n"
                   "  xwing analyze flight.mcap --html report.html --json")
        an.add_argument("log", help="an MCAP flight log")
        an.add_argument("--html", metavar="FILE", help="write the report here")
        an.add_argument("--json", action="store_true")
        an.set_defaults(func=cmd_analyze)
        return an
    raise KeyError(command)
