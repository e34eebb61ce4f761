"""The lab's commands: ``xwing trim``, ``xwing aero``, ``xwing experiment`` and ``xwing experiments`` (nothing
here flies a vehicle: the plant, its trim and polars, and the controller against the plant in lockstep)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from flight.airframe import AIR_DENSITY_LIMITS, DEFAULT_AIRFRAME, RHO_AIR, RHO_SEA_LEVEL, available_airframes
from flight.cli_common import EXIT_NO_RESULT, EXIT_OK, UsageError, airframe_arg, floats, parse_range, table
from flight.control.params import VARIANTS

COMMANDS = ("trim", "aero", "experiment", "experiments")


def density_arg(value: float) -> float:
    """``--air-density``, checked against the plant's limits."""
    lo, hi = AIR_DENSITY_LIMITS
    if not (math.isfinite(value) and lo <= value <= hi):
        raise UsageError(f"--air-density: {value:g} is outside the limit [{lo:g}, {hi:g}] kg/m^3")
    return value


def heading_arg(value: float) -> float:
    """``--heading`` [deg]."""
    if not (math.isfinite(value) and abs(value) <= 360.0):
        raise UsageError(f"--heading: {value:g} is outside the limit [-360, 360]")
    return value


# ---- xwing trim ---------------------------------------------------------------------------------
def cmd_trim(args: argparse.Namespace) -> int:
    from sim.trim import Trimmer

    speeds = parse_range(args.speed, "--speed", 0.0, 40.0)
    af = airframe_arg(args.airframe)
    rho = density_arg(args.air_density)
    if args.sensitivity:
        if args.heading_sweep or args.all or rho != RHO_AIR:
            raise UsageError("--sensitivity: trims at the default air density, one heading, the best equilibrium"
                             " (without --heading-sweep, --all or --air-density)")
        return _trim_sensitivity(af, speeds, args)
    trimmer = Trimmer(af, rho)
    cmp = Trimmer(airframe_arg(args.compare), rho) if args.compare else None
    if args.heading_sweep:
        headings = parse_range(args.heading_sweep, "--heading-sweep", -360.0, 360.0)
        if len(speeds) != 1:
            raise UsageError("--heading-sweep needs a single --speed")
        jobs = [(speeds[0], h) for h in headings]
    else:
        jobs = [(v, heading_arg(args.heading)) for v in speeds]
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
        print(table(headers, rows))
        if any(r[3] is None for r in results):
            print("none: no feasible steady level flight at that speed and heading")
        if args.all:
            print("* minimum-power equilibrium")
    if len(jobs) == 1 and results[0][3] is None:
        print(f"no feasible steady level flight at {jobs[0][0]:g} m/s", file=sys.stderr)
        return EXIT_NO_RESULT
    return EXIT_OK



def _trim_sensitivity(af, speeds: list[float], args: argparse.Namespace) -> int:
    from sim.sensitivity import EFFECTS, Sensitivity

    heading = heading_arg(args.heading)
    sens = Sensitivity(af, airframe_arg(args.compare) if args.compare else None)
    progress = not args.json and sys.stderr.isatty()
    points = []
    for n, v in enumerate(speeds, start=1):
        if progress:
            print(f"\rtrim {n}/{len(speeds)} ({len(sens.variants)} variants each)", end="", file=sys.stderr,
                  flush=True)
        points.append(sens.point(v, heading))
    if progress:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)

    def watts(pt) -> float | None:
        return pt.electrical_power if pt is not None else None

    if args.json:
        out = []
        for bp in points:
            entry = {"speed": bp.speed, "power": watts(bp.default),
                     "lift_share": bp.default.lift_share if bp.default else None,
                     "effects": {name: {"low": watts(lo), "high": watts(hi)} for name, (lo, hi) in bp.effects.items()},
                     "all": {"low": watts(bp.together[0]), "high": watts(bp.together[1])},
                     "corners": {k: watts(v) for k, v in bp.corners.items()}}
            if bp.compare is not None:
                entry["compare_power"] = watts(bp.compare["default"])
                entry["saving_percent"] = {k: bp.saving(k) for k in bp.keys()}
            out.append(entry)
        print(json.dumps({"airframe": af.name, "compare": args.compare, "heading_deg": args.heading,
                          "effects": [{"name": e.name, "low": e.low.label, "high": e.high.label, "why": e.why}
                                      for e in EFFECTS], "points": out}, indent=2))
        return EXIT_OK

    def span(lo, hi) -> str:
        a, b = watts(lo), watts(hi)
        return "-" if a is None or b is None else f"{min(a, b):.0f}..{max(a, b):.0f}"

    print(f"{af.name}: power [W] of the minimum-power trim; each effect's column: the two trims with it at its low"
          " and its high end (the rest at the defaults), the smaller first; 'all': the cheapest and the dearest of"
          f" the {2 ** len(EFFECTS)} corners (every effect at one end)")
    headers = ["V m/s", "lift %", "P W"] + [e.name for e in EFFECTS] + ["all"]
    if args.compare:
        headers += [f"{args.compare} W", "saving %", "saving band %"]
    rows = []
    for bp in points:
        d = bp.default
        row = [f"{bp.speed:.1f}", f"{100 * d.lift_share:.0f}" if d else "none",
               f"{d.electrical_power:.0f}" if d else "-"]
        row += [span(*bp.effects[e.name]) for e in EFFECTS] + [span(*bp.together)]
        if args.compare:
            savings = [x for x in (bp.saving(k) for k in bp.keys()) if x is not None]
            ref = watts(bp.compare["default"])
            row += [f"{ref:.0f}" if ref is not None else "-",
                    f"{bp.saving():.0f}" if bp.saving() is not None else "-",
                    f"{min(savings):.0f}..{max(savings):.0f}" if savings else "-"]
        rows.append(row)
    print(table(headers, rows))
    for e in EFFECTS:
        print(f"{e.name}: {e.low.label} .. {e.high.label}: {e.why}")
    if args.compare:
        print("saving band: the smallest and largest saving over every variant, the compared airframe flying under"
              " the same one")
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
    print(table(["alpha deg", "CL", "CD", "CM", "L/D"], rows))
    return EXIT_OK



# ---- xwing experiment ---------------------------------------------------------------------------
def cmd_experiment(args: argparse.Namespace) -> int:
    from flight.control.params import ControllerParamsError
    from sim.lab.experiment import ExperimentError, ExperimentSpec, run

    wind = tuple(floats(args.wind, "--wind", 3)) if args.wind else (0.0, 0.0, 0.0)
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
               "yaw": args.yaw, "air_density": density_arg(args.air_density)}
    for key in ("accel_g", "radius", "laps", "speed", "distance", "size", "gust", "duration"):
        v = getattr(args, key)
        if v is not None:
            spec_kw[key] = v
    try:
        airframe_arg(args.airframe)
        res = run(ExperimentSpec(**spec_kw))
    except (ExperimentError, ControllerParamsError, ValueError) as err:
        raise UsageError(str(err)) from None
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
        return EXIT_OK
    r = res
    print(f"{r.name} on {r.airframe}, controller {r.controller}, seed {r.seed}, noise {'on' if r.noise else 'off'}")
    print(f"measured over {r.window_note}: t = {r.window[0]:.2f}..{r.window[1]:.2f} s of the reference")
    left = r.extra.get("left_tracking")
    if left is not None:
        why = f": {left['events'][-1]}" if left["events"] else ""
        print(f"ENDED EARLY at t = {left['t']:.2f} s of the reference, now {left['mode']}{why}")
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
    if r.extra.get("whole_max_error") is not None:
        line = r.extra.get("whole_max_height_deviation")
        rows.insert(3, ("whole run: max error", f"{100 * r.extra['whole_max_error']:.1f} cm, altitude "
                                                f"{100 * r.extra['whole_max_altitude_error']:.1f} cm"
                        + ("" if line is None else f", {100 * line:.1f} cm from the line's height")))
    tr = r.extra.get("transition")
    if tr:
        rows.insert(4, ("transitions", f"{tr['up_distance']:.1f} m up, {tr['down_distance']:.1f} m down"))
    if r.name == "gust":
        rec = r.extra.get("recovered_after")
        rows.insert(2, ("max deviation after the gust", f"{100 * r.extra['max_deviation']:.1f} cm"))
        rows.insert(3, ("back within 5 cm after", "never" if rec is None else f"{rec:.2f} s"))
    w = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"  {a.ljust(w)}  {b}")
    return EXIT_OK



# ---- xwing experiments --------------------------------------------------------------------------
def cmd_experiments(args: argparse.Namespace) -> int:
    from sim.lab.studies import STUDIES, StudyError, run_study, write_index

    airframe_arg(args.airframe)
    names = list(STUDIES) if args.name == "all" else [args.name]
    speeds = None
    if args.speeds:
        speeds = tuple(floats(args.speeds, "--speeds", None))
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


# ---- parsers ------------------------------------------------------------------------------------
RAW = argparse.RawDescriptionHelpFormatter


def _airframes() -> str:
    return ", ".join(available_airframes())


def _trim_parser() -> argparse.ArgumentParser:
    t = argparse.ArgumentParser(
        prog="xwing trim", formatter_class=RAW,
        description="Trim the simulated airframe in steady level flight at an airspeed.",
        epilog="examples:\n  xwing trim --airframe xwing-naca0015 --speed 12\n"
               "  xwing trim --airframe xwing-naca0015 --speed 0:16:1 --compare quad\n"
               "  xwing trim --airframe xwing-ag25 --speed 12 --heading-sweep 0:90:15\n"
               "  xwing trim --airframe xwing-ag25 --speed 0:16:2 --compare quad --sensitivity")
    t.add_argument("--airframe", default=DEFAULT_AIRFRAME, help=f"name or TOML path ({_airframes()})")
    t.add_argument("--speed", default="12", help="airspeed V or START:STOP:STEP [m/s], 0..40 (default 12)")
    t.add_argument("--heading", type=float, default=0.0,
                   help="flight direction in the body frame [deg]: 0 between the front arms (default)")
    t.add_argument("--heading-sweep", metavar="START:STOP:STEP", help="trim against heading at one speed")
    t.add_argument("--compare", metavar="AIRFRAME",
                   help="add another airframe's power and the saving (e.g. quad)")
    t.add_argument("--all", action="store_true", help="show every equilibrium, not only the minimum-power one")
    t.add_argument("--sensitivity", action="store_true",
                   help="each uncertain effect of the plant at its low and high value (docs/efficiency.md)")
    t.add_argument("--air-density", type=float, default=RHO_AIR,
                   help=f"air density [kg/m^3] (default {RHO_AIR:g}, a flight hall; ISA sea level {RHO_SEA_LEVEL:g})")
    t.add_argument("--json", action="store_true", help="machine-readable output")
    t.set_defaults(func=cmd_trim)
    return t


def _aero_parser() -> argparse.ArgumentParser:
    a = argparse.ArgumentParser(
        prog="xwing aero", formatter_class=RAW,
        description="Print a section (or finite-wing) polar from the simulator's tables.",
        epilog="example:\n  xwing aero --airfoil naca0015 --alpha -180:180:5 --re 2e5")
    a.add_argument("--airfoil", default="naca0015", help="naca0015, ag25 or rod")
    a.add_argument("--alpha", default="-20:20:1", help="angle A or START:STOP:STEP [deg], -180..180")
    a.add_argument("--re", type=float, default=2e5, help="Reynolds number (default 2e5)")
    a.add_argument("--aspect-ratio", type=float, default=None, help="apply the finite-wing correction")
    a.add_argument("--oswald", type=float, default=0.85, help="span efficiency with --aspect-ratio")
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.set_defaults(func=cmd_aero)
    return a


def _experiment_parser() -> argparse.ArgumentParser:
    ex = argparse.ArgumentParser(
        prog="xwing experiment", formatter_class=RAW,
        description="Lockstep experiment: plant at 1 kHz, estimator and controller at 500 Hz, noise and "
                    "delays on.",
        epilog="examples:\n  xwing experiment circle --accel-g 3 --radius 2.5 --laps 3 --controller indi\n"
               "  xwing experiment circle --controller ndi --json\n"
               "  xwing experiment gust --gust 5\n"
               "  xwing experiment cruise --speed 12 --distance 50 --airframe xwing-ag25")
    ex.add_argument("name", choices=["hover", "step", "circle", "figure8", "lemniscate", "cruise", "gust"])
    ex.add_argument("--airframe", default=DEFAULT_AIRFRAME, help=f"name or TOML path ({_airframes()})")
    ex.add_argument("--controller", default="indi", choices=VARIANTS)
    ex.add_argument("--wind", metavar="WX,WY,WZ", help="mean wind, world ENU [m/s]")
    ex.add_argument("--turbulence", type=float, default=0.0, help="turbulence intensity per axis [m/s]")
    ex.add_argument("--air-density", type=float, default=RHO_AIR,
                    help=f"air density [kg/m^3] (default {RHO_AIR:g}; the controller does not know it)")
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
    return ex


def _experiments_parser() -> argparse.ArgumentParser:
    es = argparse.ArgumentParser(
        prog="xwing experiments", formatter_class=RAW,
        description="Lockstep studies, deterministic for a seed: thrust-map (8.1), agility (8.2), aero-id, "
                    "efficiency (8.4), baseline (8.5). Each writes DIR/NAME.html (self-contained) and "
                    "DIR/NAME.json; 'all' also an index page.",
        epilog="examples:\n  xwing experiments all --out reports/\n"
               "  xwing experiments thrust-map --out reports/ --bench-csv my-bench.csv")
    es.add_argument("name", nargs="?", default="all",
                    help="thrust-map, agility, aero-id, efficiency, baseline or all (default all)")
    es.add_argument("--speeds", metavar="V,V,...", help="efficiency: cruise speeds [m/s] (default 2,4,6,8,10)")
    es.add_argument("--out", required=True, metavar="DIR", help="where the reports go")
    es.add_argument("--seed", type=int, default=0)
    es.add_argument("--airframe", default=DEFAULT_AIRFRAME)
    es.add_argument("--bench-csv", metavar="FILE",
                    help="real bench data to fit too: command, rpm|krpm, thrust [, voltage]")
    es.add_argument("--json", action="store_true", help="print the numbers")
    es.set_defaults(func=cmd_experiments)
    return es


PARSERS = {"trim": _trim_parser, "aero": _aero_parser, "experiment": _experiment_parser,
           "experiments": _experiments_parser}


def build_parser(command: str) -> argparse.ArgumentParser:
    """The parser of one of ``COMMANDS``."""
    return PARSERS[command]()
