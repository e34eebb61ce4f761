"""The ``xwing`` command line.

Exit codes: 0 success, 1 the question has no answer (e.g. no steady flight at that speed), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence

EXIT_OK, EXIT_NO_RESULT, EXIT_BAD_INPUT = 0, 1, 2
MAX_RANGE_POINTS = 4000


class UsageError(ValueError):
    """Bad command-line input: reported on stderr, exit code 2."""


def parse_range(text: str, name: str, lo: float, hi: float) -> list[float]:
    """'V' or 'START:STOP:STEP' (STOP included) -> values, each checked against [lo, hi]."""
    parts = text.split(":")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"{name}: '{text}' is not a number or START:STOP:STEP") from None
    if not all(math.isfinite(x) for x in nums):
        raise UsageError(f"{name}: '{text}' contains a non-finite number")
    if len(nums) == 1:
        values = nums
    elif len(nums) == 3:
        start, stop, step = nums
        if step <= 0:
            raise UsageError(f"{name}: step must be > 0 (got {step:g})")
        if stop < start:
            raise UsageError(f"{name}: stop {stop:g} is below start {start:g}")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_RANGE_POINTS:
            raise UsageError(f"{name}: {n} points, more than the limit {MAX_RANGE_POINTS}")
        values = [start + i * step for i in range(n)]
    else:
        raise UsageError(f"{name}: '{text}' must be V or START:STOP:STEP")
    for v in values:
        if not (lo <= v <= hi):
            raise UsageError(f"{name}: {v:g} is outside the limit [{lo:g}, {hi:g}]")
    return values


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    out = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    out.append("  ".join("-" * w for w in widths))
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def _airframe(name: str):
    from flight.airframe import AirframeError, get_airframe

    try:
        return get_airframe(name)
    except AirframeError as err:
        raise UsageError(str(err)) from None


# ---- xwing trim ---------------------------------------------------------------------------------
def cmd_trim(args: argparse.Namespace) -> int:
    from sim.trim import Trimmer

    speeds = parse_range(args.speed, "--speed", 0.0, 40.0)
    af = _airframe(args.airframe)
    trimmer = Trimmer(af)
    cmp = Trimmer(_airframe(args.compare)) if args.compare else None
    if args.heading_sweep:
        headings = parse_range(args.heading_sweep, "--heading-sweep", -360.0, 360.0)
        if len(speeds) != 1:
            raise UsageError("--heading-sweep needs a single --speed")
        jobs = [(speeds[0], h) for h in headings]
    else:
        if not (math.isfinite(args.heading) and abs(args.heading) <= 360.0):
            raise UsageError(f"--heading: {args.heading:g} is outside the limit [-360, 360]")
        jobs = [(v, args.heading) for v in speeds]
    results = []
    progress = len(jobs) > 8 and not args.json and sys.stderr.isatty()
    for n, (v, h) in enumerate(jobs, start=1):
        pts = trimmer.equilibria(v, h)
        feasible = [p for p in pts if p.feasible]
        best = min(feasible, key=lambda p: p.electrical_power) if feasible else None
        ref = cmp.best(v, 0.0) if cmp else None
        results.append((v, h, pts, best, ref))
        if progress:
            print(f"\rtrim {n}/{len(jobs)}", end="", file=sys.stderr, flush=True)
    if progress:
        print("\r" + " " * 20 + "\r", end="", file=sys.stderr)

    if args.json:
        out = []
        for v, h, pts, best, ref in results:
            entry = {"speed": v, "heading_deg": h, "best": best.as_dict() if best else None}
            if args.all:
                entry["equilibria"] = [p.as_dict() for p in pts]
            if cmp:
                entry["compare"] = ref.as_dict() if ref else None
                entry["saving_percent"] = (
                    100.0 * (1.0 - best.electrical_power / ref.electrical_power) if best and ref else None
                )
            out.append(entry)
        print(json.dumps({"airframe": af.name, "mass": af.mass, "weight": af.weight,
                          "compare": cmp.af.name if cmp else None, "points": out}, indent=2))
    else:
        print(f"{af.name}: mass {af.mass:.3f} kg, weight {af.weight:.2f} N, "
              f"max thrust {4 * af.max_thrust:.1f} N at {af.params.rotor.v_ref:g} V")
        headers = ["V m/s", "head deg", "tilt deg", "roll deg", "alpha deg (1..4)", "lift N", "lift %",
                   "thrust N (1..4)", "P W", "J/m"]
        if cmp:
            headers += [f"{cmp.af.name} W", "saving %"]
        rows = []
        for v, h, pts, best, ref in results:
            shown = pts if args.all else ([best] if best else [])
            if not shown:
                rows.append([f"{v:.1f}", f"{h:.0f}", "none"] + ["-"] * (len(headers) - 3))
                continue
            for p in shown:
                mark = "*" if (args.all and p is best) else ""
                row = [f"{v:.1f}", f"{h:.0f}", f"{p.tilt_deg:.1f}{mark}", f"{p.roll_deg:.1f}",
                       " ".join(f"{a:.1f}" for a in p.wing_alpha_deg) or "-", f"{p.wing_lift:.1f}",
                       f"{100 * p.lift_share:.0f}", " ".join(f"{t:.2f}" for t in p.motor_thrust),
                       f"{p.electrical_power:.0f}" + ("" if p.feasible else " (infeasible)"),
                       "inf" if not math.isfinite(p.energy_per_metre) else f"{p.energy_per_metre:.1f}"]
                if cmp:
                    row += [f"{ref.electrical_power:.0f}" if ref else "-",
                            f"{100 * (1 - p.electrical_power / ref.electrical_power):.0f}" if ref else "-"]
                rows.append(row)
        print(_table(headers, rows))
        if any(r[3] is None for r in results):
            print("none: no feasible steady level flight at that speed and heading")
        if args.all:
            print("* minimum-power equilibrium")
    if len(jobs) == 1 and results[0][3] is None:
        print(f"no feasible steady level flight at {jobs[0][0]:g} m/s", file=sys.stderr)
        return EXIT_NO_RESULT
    return EXIT_OK


# ---- xwing aero ---------------------------------------------------------------------------------
def cmd_aero(args: argparse.Namespace) -> int:
    from sim.polars import PolarError, available_sections, section_polar

    if args.airfoil not in available_sections():
        raise UsageError(f"--airfoil: unknown '{args.airfoil}'; known: {', '.join(available_sections())}")
    alphas = parse_range(args.alpha, "--alpha", -180.0, 180.0)
    if not (math.isfinite(args.re) and 1e3 <= args.re <= 1e7):
        raise UsageError(f"--re: {args.re:g} is outside the limit [1e3, 1e7]")
    try:
        polar = section_polar(args.airfoil, args.re, args.aspect_ratio, args.oswald)
    except PolarError as err:
        raise UsageError(str(err)) from None
    cl, cd, cm = polar.at(alphas)
    if args.json:
        print(json.dumps({"airfoil": args.airfoil, "re": args.re, "aspect_ratio": args.aspect_ratio,
                          "alpha_deg": alphas, "cl": cl.tolist(), "cd": cd.tolist(), "cm": cm.tolist()},
                         indent=2))
        return EXIT_OK
    span = "section (2D)" if args.aspect_ratio is None else f"wing, AR {args.aspect_ratio:g}"
    print(f"{args.airfoil} at Re {args.re:.3g}, {span}")
    rows = [[f"{a:.2f}", f"{l:.4f}", f"{d:.4f}", f"{m:.4f}", f"{l / d:.1f}"]
            for a, l, d, m in zip(alphas, cl, cd, cm, strict=True)]
    print(_table(["alpha deg", "CL", "CD", "CM", "L/D"], rows))
    return EXIT_OK


# ---- xwing plan ---------------------------------------------------------------------------------
def _floats(text: str, name: str, n: int | None = None) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{name}: '{text}' must be comma-separated numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{name}: '{text}' contains a non-finite number")
    if n is not None and len(vals) != n:
        raise UsageError(f"{name}: expected {n} numbers (got {len(vals)})")
    return vals


BUILTIN_OPTIONS = {
    "accel_g": "--accel-g", "radius": "--radius", "laps": "--laps", "ramp": "--ramp", "speed": "--speed",
    "size": "--size", "length": "--length", "width": "--width", "height": "--height", "altitude": "--altitude",
    "duration": "--duration",
}


def cmd_plan(args: argparse.Namespace) -> int:
    from flight.traj import builtins, feasibility, planner, waypoints
    from flight.traj.minsnap import PlanError
    from flight.traj.trajectory import trajectory_schema

    if args.schema:
        print(json.dumps(trajectory_schema(), indent=2))
        return EXIT_OK
    af = _airframe(args.airframe)
    fence = None
    try:
        if args.geofence and args.geofence_polygon:
            raise UsageError("--geofence and --geofence-polygon: give one")
        if args.geofence:
            x0, y0, z0, x1, y1, z1 = _floats(args.geofence, "--geofence", 6)
            fence = feasibility.Geofence.box(x0, y0, z0, x1, y1, z1)
        elif args.geofence_polygon:
            v = _floats(args.geofence_polygon, "--geofence-polygon")
            if len(v) % 2 or len(v) < 6:
                raise UsageError("--geofence-polygon: give at least three x,y corners")
            zlo, zhi = _floats(args.fence_z, "--fence-z", 2)
            fence = feasibility.Geofence(z_min=zlo, z_max=zhi, polygon=tuple(zip(v[0::2], v[1::2], strict=True)))
        lim_kw = {"tilt_max_deg": args.tilt_max, "body_rate_max": args.rate_max, "z_min": args.zmin,
                  "duration_max": args.duration_max, "thrust_margin": args.thrust_margin, "geofence": fence}
        if args.vmax is not None:
            lim_kw["v_max"] = args.vmax
        if args.amax is not None:
            lim_kw["a_max"] = args.amax
        limits = feasibility.Limits(**lim_kw)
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
            traj = builtins.build(args.builtin, **params)
        elif args.waypoints:
            wps = waypoints.load(args.waypoints)
            from gcs.mission import first_outside

            outside = first_outside(fence, wps)
            if outside:
                raise UsageError(outside)
            opts = planner.PlanOptions(
                v_max=args.vmax or wps.v_max or 2.0, a_max=args.amax or wps.a_max or 4.0,
                yaw=args.yaw or wps.yaw or "follow", yaw_deg=args.yaw_deg,
            )
            traj = planner.plan(wps, opts)
        else:
            raise UsageError("give a WAYPOINTS file (.yaml, .json, .csv) or --builtin NAME")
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
        if args.output:
            print(f"wrote {args.output}")
    return EXIT_OK if report.feasible else EXIT_NO_RESULT


# ---- xwing experiment ---------------------------------------------------------------------------
def cmd_experiment(args: argparse.Namespace) -> int:
    from flight.control.params import ControllerParamsError
    from gcs.experiments import ExperimentError, ExperimentSpec, run

    wind = tuple(_floats(args.wind, "--wind", 3)) if args.wind else (0.0, 0.0, 0.0)
    params = {}
    for item in args.param or []:
        if "=" not in item:
            raise UsageError(f"--param: '{item}' must be NAME=VALUE")
        k, v = item.split("=", 1)
        try:
            params[k] = json.loads(v)
        except json.JSONDecodeError:
            params[k] = v
    spec_kw = {"name": args.name, "airframe": args.airframe, "controller": args.controller, "seed": args.seed,
               "noise": args.noise == "on", "wind": wind, "turbulence": args.turbulence, "params": params,
               "yaw": args.yaw}
    for key in ("accel_g", "radius", "laps", "speed", "distance", "size", "gust", "duration"):
        v = getattr(args, key)
        if v is not None:
            spec_kw[key] = v
    try:
        _airframe(args.airframe)
        res = run(ExperimentSpec(**spec_kw))
    except (ExperimentError, ControllerParamsError, ValueError) as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
        return EXIT_OK
    r = res
    print(f"{r.name} on {r.airframe}, controller {r.controller}, seed {r.seed}, noise {'on' if r.noise else 'off'}")
    print(f"measured over {r.window_note}: t = {r.window[0]:.2f}..{r.window[1]:.2f} s of the reference")
    rows = [
        ("RMS position error", f"{100 * r.rms_position_error:.2f} cm"),
        ("max position error", f"{100 * r.max_position_error:.2f} cm"),
        ("RMS altitude error", f"{100 * r.rms_altitude_error:.2f} cm"),
        ("max acceleration", f"{r.max_accel_g:.2f} g"),
        ("motor saturation share", f"{100 * r.saturation_share:.0f} %"),
        ("mean electrical power", f"{r.mean_power:.0f} W"),
        ("energy", f"{r.energy:.0f} J"),
        ("energy per metre", "-" if r.energy_per_metre is None else f"{r.energy_per_metre:.1f} J/m"),
        ("wing lift share", f"{100 * r.wing_lift_share:.0f} %"),
        ("INDI residual RMS", f"{r.indi_residual_rms:.3f} N m"),
        ("sim / wall seconds", f"{r.sim_seconds:.1f} / {r.wall_seconds:.2f} ({r.realtime_factor:.1f}x real time)"),
    ]
    if r.name == "gust":
        rec = r.extra.get("recovered_after")
        rows.insert(2, ("max deviation after the gust", f"{100 * r.extra['max_deviation']:.1f} cm"))
        rows.insert(3, ("back within 5 cm after", "never" if rec is None else f"{rec:.2f} s"))
    w = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"  {a.ljust(w)}  {b}")
    return EXIT_OK


# ---- entry --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from flight.airframe import available_airframes

    names = ", ".join(available_airframes())
    p = argparse.ArgumentParser(prog="xwing", description="X-wing quadrotor: simulator, flight stack, ground station")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    t = sub.add_parser("trim", help="steady level flight: attitude, thrust, power, J/m",
                       description="Trim the simulated airframe in steady level flight at an airspeed.",
                       epilog="examples:\n  xwing trim --airframe xwing-naca0015 --speed 12\n"
                              "  xwing trim --airframe xwing-naca0015 --speed 0:16:1 --compare quad\n"
                              "  xwing trim --airframe xwing-ag25 --speed 12 --heading-sweep 0:90:15",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--airframe", default="xwing-naca0015", help=f"name or TOML path ({names})")
    t.add_argument("--speed", default="12", help="airspeed V or START:STOP:STEP [m/s], 0..40 (default 12)")
    t.add_argument("--heading", type=float, default=0.0,
                   help="flight direction in the body frame [deg]: 0 between the front arms (default)")
    t.add_argument("--heading-sweep", metavar="START:STOP:STEP", help="trim against heading at one speed")
    t.add_argument("--compare", metavar="AIRFRAME", help="add another airframe's power and the saving (e.g. quad)")
    t.add_argument("--all", action="store_true", help="show every equilibrium, not only the minimum-power one")
    t.add_argument("--json", action="store_true", help="machine-readable output")
    t.set_defaults(func=cmd_trim)

    a = sub.add_parser("aero", help="airfoil polar over the full angle range",
                       description="Print a section (or finite-wing) polar from the simulator's tables.",
                       epilog="example:\n  xwing aero --airfoil naca0015 --alpha -180:180:5 --re 2e5",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    a.add_argument("--airfoil", default="naca0015", help="naca0015, ag25 or rod")
    a.add_argument("--alpha", default="-20:20:1", help="angle A or START:STOP:STEP [deg], -180..180")
    a.add_argument("--re", type=float, default=2e5, help="Reynolds number (default 2e5)")
    a.add_argument("--aspect-ratio", type=float, default=None, help="apply the finite-wing correction")
    a.add_argument("--oswald", type=float, default=0.85, help="span efficiency with --aspect-ratio")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.set_defaults(func=cmd_aero)

    pl = sub.add_parser(
        "plan", help="plan a minimum-snap trajectory and check it against an airframe",
        description="Plan a minimum-snap trajectory through waypoints (YAML, JSON, CSV) or a built-in, "
                    "and check its feasibility for an airframe. Exit code 0 feasible, 1 infeasible, 2 bad input.",
        epilog="examples:\n  xwing plan mission.yaml --airframe xwing-naca0015 --vmax 3 --amax 5 -o traj.json\n"
               "  xwing plan --builtin circle --accel-g 3 --radius 2.5 --laps 3\n"
               "  xwing plan --builtin racetrack --length 40 --width 15 --speed 10 --geofence=-30,-22,0,30,22,8\n"
               "  xwing plan --schema > trajectory.schema.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("waypoints", nargs="?", help="waypoint file: .yaml/.yml, .json or .csv")
    pl.add_argument("--builtin", choices=["hover", "takeoff", "land", "line", "circle", "figure8", "lemniscate",
                                          "racetrack"], help="a built-in trajectory instead of a file")
    pl.add_argument("--airframe", default="xwing-naca0015", help=f"name or TOML path ({names})")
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
    pl.add_argument("--thrust-margin", type=float, default=0.2, help="thrust kept for aerodynamics (default 0.2)")
    pl.add_argument("-o", "--output", help="write the trajectory JSON here")
    pl.add_argument("--json", action="store_true", help="print the report as JSON")
    pl.add_argument("--schema", action="store_true", help="print the trajectory JSON Schema and exit")
    pl.set_defaults(func=cmd_plan)

    ex = sub.add_parser(
        "experiment", help="fly the controller against the simulator in lockstep and report metrics",
        description="Lockstep experiment: plant at 1 kHz, estimator and controller at 500 Hz, noise and delays on.",
        epilog="examples:\n  xwing experiment circle --accel-g 3 --radius 2.5 --laps 3 --controller indi\n"
               "  xwing experiment circle --controller ndi --json\n"
               "  xwing experiment gust --gust 5\n"
               "  xwing experiment cruise --speed 12 --distance 50 --airframe xwing-ag25",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("name", choices=["hover", "step", "circle", "figure8", "lemniscate", "cruise", "gust"])
    ex.add_argument("--airframe", default="xwing-naca0015", help=f"name or TOML path ({names})")
    ex.add_argument("--controller", default="indi", choices=["indi", "ndi", "indi-noaero", "ndi-aero"])
    ex.add_argument("--wind", metavar="WX,WY,WZ", help="mean wind, world ENU [m/s]")
    ex.add_argument("--turbulence", type=float, default=0.0, help="turbulence intensity per axis [m/s]")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--noise", choices=["on", "off"], default="on", help="sensor noise, bias and vibration")
    ex.add_argument("--accel-g", dest="accel_g", type=float, help="circle: centripetal acceleration [g]")
    ex.add_argument("--radius", type=float, help="circle radius [m]")
    ex.add_argument("--laps", type=float, help="laps at full speed")
    ex.add_argument("--speed", type=float, help="cruise, figure8, lemniscate speed [m/s]")
    ex.add_argument("--distance", type=float, help="cruise distance at constant speed [m]")
    ex.add_argument("--size", type=float, help="figure8, lemniscate half-width [m]")
    ex.add_argument("--gust", type=float, help="gust: side gust step [m/s]; hover: a 1-cos side gust")
    ex.add_argument("--duration", type=float, help="hover, step, gust length [s]")
    ex.add_argument("--yaw", choices=["follow", "fixed"], default="follow", help="yaw law of curved paths")
    ex.add_argument("--param", action="append", metavar="NAME=VALUE", help="controller parameter override")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=cmd_experiment)

    def zenoh_args(sp, listen_help: str):
        z = sp.add_argument_group("zenoh", "the Zenoh session (docs/deployment.md)")
        z.add_argument("--zenoh-mode", choices=["peer", "client"],
                       help="peer (default: one machine, endpoints given) or client (against a router)")
        z.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help=listen_help)
        z.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                       help="e.g. a router tcp/192.168.1.10:7447 (repeatable)")
        z.add_argument("--zenoh-config", metavar="FILE",
                       help="a Zenoh JSON5 config (TLS, authentication); the options above override it")
        z.add_argument("--zenoh-multicast", action="store_true", help="multicast scouting on (default off)")

    def link_args(sp):
        sp.add_argument("--vehicle", default="x1", help="vehicle id: the key prefix xwing/ID/ (default x1)")
        sp.add_argument("--airframe", default="xwing-naca0015", help=f"name or TOML path ({names})")
        sp.add_argument("--fc", default="udp:127.0.0.1:14550",
                        help="flight controller link udp:HOST:PORT (flight also serial:DEVICE:BAUD)")
        zenoh_args(sp, "e.g. tcp/127.0.0.1:7447")
        sp.add_argument("--signing-key-file", help="MAVLink 2 signing key (32 bytes or 64 hex digits)")
        sp.add_argument("--bus-key-file", metavar="FILE",
                        help="the gcs's bus key: only messages sealed with it are obeyed (default "
                             "$XWING_BUS_KEY_FILE or ~/.xwing/bus.key; see docs/security.md)")
        sp.add_argument("--insecure-bus", action="store_true",
                        help="no bus key: obey commands from anyone on the Zenoh network (bench use only)")
        sp.add_argument("--duration", type=float, help="stop after this many seconds")

    si = sub.add_parser("sim", help="real-time simulator playing the flight controller over MAVLink",
                        description="The plant at 1 kHz in real time, an FC emulator on --fc (UDP), mocap and "
                                    "truth on Zenoh, sim control as a Zenoh queryable.")
    link_args(si)
    si.add_argument("--seed", type=int, default=0)
    si.add_argument("--noise", choices=["on", "off"], default="on")
    si.add_argument("--battery-soc", type=float, default=1.0, help="initial state of charge 0..1")
    si.add_argument("--sync-wait", type=float, default=0.010,
                    help="armed, with no new motor command for a period: wait up to this long [s] for it, "
                         "pausing the plant (a starved host slows the simulation instead of the controller "
                         "falling behind it); 0 for a strictly wall-clock plant")
    si.set_defaults(func=cmd_sim)

    fl = sub.add_parser("flight", help="the onboard flight process",
                        description="Estimator, supervisor and controller driven by the FC's IMU stream; "
                                    "commands and telemetry on Zenoh under xwing/ID/.")
    link_args(fl)
    fl.add_argument("--controller", default="indi", choices=["indi", "ndi", "indi-noaero", "ndi-aero"])
    fl.add_argument("--geofence", metavar="X0,Y0,Z0,X1,Y1,Z1", help="box geofence [m]: breach -> hold, then land")
    fl.add_argument("--log-dir", default=str(_home_default() / "onboard"),
                    help="the onboard inner-loop log, one file per flight ('none': off; default ~/.xwing/onboard)")
    fl.set_defaults(func=cmd_flight)

    def gcs_args(sp, vehicles_default: int):
        sp.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1)")
        sp.add_argument("--port", type=int, default=8000, help="HTTP port of the console and API (default 8000)")
        sp.add_argument("--vehicles", type=int, default=vehicles_default,
                        help=f"simulated vehicles to start (default {vehicles_default})")
        sp.add_argument("--airframe", default="xwing-naca0015", help=f"airframe of the simulated vehicles ({names})")
        sp.add_argument("--controller", default="indi", choices=["indi", "ndi", "indi-noaero", "ndi-aero"])
        sp.add_argument("--geofence", metavar="X0,Y0,Z0,X1,Y1,Z1",
                        help="box geofence of the simulated vehicles [m] (default -10,-10,-1,10,10,8; 'none': off)")
        zenoh_args(sp, "where vehicles reach the gcs in peer mode (default tcp/127.0.0.1:7447)")
        sp.add_argument("--home", help="tokens, runs and logs (default $XWING_HOME or ~/.xwing)")
        sp.add_argument("--no-3d", action="store_true", help="no viser 3D view")
        sp.add_argument("--no-browser", action="store_true", help="do not open a browser")
        sp.add_argument("--origin", action="append", metavar="URL", help="another allowed browser origin")
        sp.add_argument("--allowed-host", action="append", metavar="NAME",
                        help="another Host name the gcs answers to, e.g. the name or LAN address browsers use with "
                             "--host 0.0.0.0 (repeatable; always: 127.0.0.1, localhost, [::1], the bind address and "
                             "the hosts of --origin)")
        sp.add_argument("--plan-budget", type=float, metavar="SECONDS",
                        help="planning time budget: a plan taking longer is refused (default 10)")
        sp.add_argument("--bus-key-file", metavar="FILE",
                        help="the bus key that seals commands (default HOME/bus.key, created 0600 at first start; "
                             "copy it to each real vehicle: docs/security.md)")
        sp.add_argument("--insecure-bus", action="store_true",
                        help="no bus key: vehicles obey anyone on the Zenoh network (bench use only)")

    up = sub.add_parser("up", help="the ground server with simulated vehicles: the console at http://127.0.0.1:8000",
                        description="Starts the gcs and, per vehicle, an `xwing sim` and an `xwing flight` process; "
                                    "supervises them and stops them on Ctrl-C. Prints the console URL with the "
                                    "operator token.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  xwing up\n  xwing up --vehicles 3 --airframe xwing-ag25 --no-browser")
    gcs_args(up, 1)
    up.set_defaults(func=cmd_up)
    gc = sub.add_parser("gcs", help="only the ground server (real vehicles on the Zenoh network)",
                        description="The gcs without simulated vehicles: flight processes anywhere on the Zenoh "
                                    "network appear as they publish their status.")
    gcs_args(gc, 0)
    gc.set_defaults(func=cmd_up)

    ro = sub.add_parser("router", help="a Zenoh router for places without zenohd",
                        description="A Zenoh router session: gcs and vehicles run in client mode and connect to it "
                                    "(--zenoh-mode client --zenoh-connect ENDPOINT). Access control and TLS come "
                                    "from a Zenoh config file (docker/zenohd.json5, docs/deployment.md).",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  xwing router --listen tcp/0.0.0.0:7447\n"
                               "  xwing router --config docker/zenohd.json5")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="repeatable (default tcp/127.0.0.1:7447 unless the config file has endpoints)")
    ro.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to join (repeatable)")
    ro.add_argument("--config", metavar="FILE",
                    help="a Zenoh JSON5 config (ACL, TLS); --listen overrides its endpoints")
    ro.add_argument("--multicast", action="store_true", help="multicast scouting on (default off)")
    ro.add_argument("--duration", type=float, help="stop after this many seconds")
    ro.set_defaults(func=cmd_router)

    lg = sub.add_parser("logs", help="list the recorded flights (MCAP)",
                        description="Flights recorded by the gcs, arm to disarm, in HOME/logs.")
    lg.add_argument("--home", help="gcs home (default $XWING_HOME or ~/.xwing)")
    lg.add_argument("--json", action="store_true")
    lg.set_defaults(func=cmd_logs)
    an = sub.add_parser("analyze", help="a flight's numbers from its log; a self-contained HTML report",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  xwing analyze ~/.xwing/logs/x1-20261215-101500.mcap\n"
                               "  xwing analyze flight.mcap --html report.html --json")
    an.add_argument("log", help="an MCAP flight log")
    an.add_argument("--html", metavar="FILE", help="write the report here")
    an.add_argument("--json", action="store_true")
    an.set_defaults(func=cmd_analyze)

    es = sub.add_parser("experiments", help="the thesis's chapter 8 experiments as reports (HTML + JSON)",
                        description="Lockstep studies, deterministic for a seed: thrust-map (8.1), agility (8.2), "
                                    "aero-id, efficiency (8.4), baseline (8.5). Each writes DIR/NAME.html "
                                    "(self-contained) and DIR/NAME.json; 'all' also an index page.",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="examples:\n  xwing experiments all --out reports/\n"
                               "  xwing experiments thrust-map --out reports/ --bench-csv my-bench.csv")
    es.add_argument("name", nargs="?", default="all",
                    help="thrust-map, agility, aero-id, efficiency, baseline or all (default all)")
    es.add_argument("--speeds", metavar="V,V,...", help="efficiency: cruise speeds [m/s] (default 2,4,6,8,10)")
    es.add_argument("--out", required=True, metavar="DIR", help="where the reports go")
    es.add_argument("--seed", type=int, default=0)
    es.add_argument("--airframe", default="xwing-naca0015")
    es.add_argument("--bench-csv", metavar="FILE", help="real bench data to fit too: command, rpm|krpm, thrust "
                                                         "[, voltage]")
    es.add_argument("--json", action="store_true", help="print the numbers")
    es.set_defaults(func=cmd_experiments)
    return p


def cmd_experiments(args: argparse.Namespace) -> int:
    from gcs.studies import STUDIES, StudyError, run_study, write_index

    _airframe(args.airframe)
    names = list(STUDIES) if args.name == "all" else [args.name]
    speeds = None
    if args.speeds:
        speeds = tuple(_floats(args.speeds, "--speeds", None))
        if not all(0.5 <= v <= 20.0 for v in speeds):
            raise UsageError(f"--speeds: each within 0.5..20 m/s (got {args.speeds})")
    if any(n not in STUDIES for n in names):
        raise UsageError(f"unknown experiment '{args.name}' ({', '.join(STUDIES)}, all)")
    results = {}
    for n in names:
        print(f"xwing experiments: {n} ...", file=sys.stderr, flush=True)
        try:
            results[n] = run_study(n, args.out, args.seed, args.airframe, args.bench_csv, speeds)
        except StudyError as err:
            raise UsageError(str(err)) from None
        except OSError as err:
            raise UsageError(f"--out: {err}") from None
        print(f"xwing experiments: {n}: {args.out}/{n}.html", file=sys.stderr)
    if args.name == "all":
        print(f"xwing experiments: index {write_index(args.out, results)}", file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=1))
    return EXIT_OK


def _home_default():
    import os
    from pathlib import Path

    return Path(os.environ.get("XWING_HOME", Path.home() / ".xwing"))


def _home(arg: str | None):
    from pathlib import Path

    return Path(arg) if arg else _home_default()


def cmd_logs(args: argparse.Namespace) -> int:
    from gcs.analyze import list_logs

    logs = list_logs(_home(args.home) / "logs")
    if args.json:
        print(json.dumps(logs, indent=2))
        return EXIT_OK
    if not logs:
        print(f"no flights in {_home(args.home) / 'logs'}")
        return EXIT_OK
    rows = [[e["name"], e.get("vehicle", "?"), str(e.get("airframe")), f"{e.get('duration', 0):.1f}",
             f"{e['size'] / 1e6:.2f}", "yes" if e.get("complete") else "cut"] for e in logs]
    print(_table(["log", "vehicle", "airframe", "duration s", "MB", "complete"], rows))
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


def cmd_up(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from gcs.auth import TokenFileError
    from gcs.up import GcsSettings, GroundStation

    kw: dict = {"host": args.host, "port": args.port, "vehicles": args.vehicles, "airframe": args.airframe,
                "controller": args.controller, "zenoh_mode": args.zenoh_mode or "peer", "scene": not args.no_3d,
                "zenoh_config": args.zenoh_config, "zenoh_multicast": args.zenoh_multicast,
                "origins": args.origin or [], "allowed_hosts": args.allowed_host or [],
                "insecure_bus": args.insecure_bus}
    if args.bus_key_file:
        kw["bus_key_file"] = args.bus_key_file
    if args.plan_budget is not None:
        kw["plan_budget"] = args.plan_budget
    if args.vehicles:
        _airframe(args.airframe)
    if args.geofence:
        kw["geofence"] = None if args.geofence == "none" else tuple(_floats(args.geofence, "--geofence", 6))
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
        raise UsageError(f"--{'-'.join(str(x) for x in e['loc'])}: {msg}" if e["loc"] else msg) from None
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


def cmd_router(args: argparse.Namespace) -> int:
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


def cmd_sim(args: argparse.Namespace) -> int:
    from sim.runner import main as sim_main

    try:
        return sim_main(args)
    except ValueError as err:
        raise UsageError(str(err)) from None


def cmd_flight(args: argparse.Namespace) -> int:
    from flight.runtime import main as flight_main

    try:
        return flight_main(args)
    except ValueError as err:
        raise UsageError(str(err)) from None


RANGE_OPTIONS = ("--alpha", "--speed", "--heading", "--heading-sweep", "--geofence", "--geofence-polygon",
                 "--fence-z", "--yaw-deg", "--zmin", "--wind")


def _glue_negative_values(argv: list[str]) -> list[str]:
    """Let '--alpha -180:180:5' through: argparse would take '-180:180:5' for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in RANGE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and len(argv[i + 1]) > 1 \
                and (argv[i + 1][1].isdigit() or argv[i + 1][1] == "."):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_glue_negative_values(list(sys.argv[1:] if argv is None else argv)))
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as err:
        print(f"xwing {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ConnectionError as err:  # a router or link not there: not bad input, but no traceback either
        print(f"xwing {args.command}: error: {err}", file=sys.stderr)
        return EXIT_NO_RESULT


if __name__ == "__main__":
    sys.exit(main())
