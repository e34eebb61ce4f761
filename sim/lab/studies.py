"""The thesis's chapter 8 experiments as reproducible reports: ``xwing experiments [NAME|all] --out DIR``.

Each study runs in lockstep simulation, deterministic for a seed, and writes ``DIR/NAME.json`` (the numbers)
and ``DIR/NAME.html`` (table and plots, self-contained: plotly inlined, opens offline).

- ``thrust-map`` (thesis 8.1): a simulated bench sweep of one rotor on a load cell, and the fits of the
  thesis (thrust vs RPM quadratic, RPM vs command linear) against the airframe's true map.
- ``agility`` (8.2): 3 g circles, RMS position and altitude error and control effort, ``indi`` vs ``ndi``.
- ``aero-id``: the wings' lift slope identified from logged flight data alone (sim/lab/aero_id.py) against the
  simulator's polar, with and without sensor noise, three seeds.
- ``efficiency`` (8.4): power and J/m against speed on a racetrack in the thesis's 60 m x 45 m hall for
  ``xwing-naca0015``, ``xwing-ag25`` and ``quad``; saving from passive lift; commanded thrust against what a
  wingless quad needs.
- ``baseline`` (8.5): {indi, ndi} x {wings (xwing-naca0015), no wings (quad)} on the same trajectories.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flight.airframe import DEFAULT_AIRFRAME, Airframe, get_airframe
from sim.battery import Battery
from sim.rotor import Rotors

STUDIES = ("thrust-map", "agility", "aero-id", "efficiency", "baseline")


class StudyError(ValueError):
    pass


# ---- thrust map (8.1) ------------------------------------------------------------------------------
@dataclass(frozen=True)
class BenchConfig:
    commands: tuple[float, ...] = tuple(round(0.1 + 0.05 * i, 2) for i in range(19))
    """Command steps, normalised [0, 1] (0.1 .. 1.0)."""
    step_seconds: float = 2.0
    """Each command is held this long [s]."""
    average_seconds: float = 1.5
    """Averaged over the last part of each step, after the speed settled [s]."""
    force_noise: float = 0.08
    """Load-cell noise, standard deviation per 1 kHz sample [N] (vibration included)."""
    rpm_noise: float = 0.005
    """ESC RPM telemetry noise, relative standard deviation [-]."""
    powered: int = 1
    """Motors running at the same command: 1 (one on the bench) or 4 (all four, more battery sag)."""
    dt: float = 1e-3


def fit_quadratic(x: np.ndarray, y: np.ndarray) -> tuple[tuple[float, float, float], float]:
    coef = np.polyfit(x, y, 2)
    return (float(coef[0]), float(coef[1]), float(coef[2])), r_squared(y, np.polyval(coef, x))


def fit_linear(x: np.ndarray, y: np.ndarray) -> tuple[tuple[float, float], float]:
    coef = np.polyfit(x, y, 1)
    return (float(coef[0]), float(coef[1])), r_squared(y, np.polyval(coef, x))


def r_squared(y: np.ndarray, y_fit: np.ndarray) -> float:
    ss_res = float(np.sum((y - y_fit) ** 2))
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else 0.0


def bench_sweep(af: Airframe, cfg: BenchConfig, seed: int = 0) -> dict[str, np.ndarray]:
    """Per command step: mean command, RPM [kRPM], thrust [N], battery voltage [V] of the simulated bench."""
    if cfg.powered not in (1, 4):
        raise StudyError(f"powered: 1 or 4 motors (got {cfg.powered})")
    rng = np.random.default_rng(seed)
    rot = Rotors(af)
    bp = af.params.battery
    bat = Battery(bp.cells, bp.capacity_mah, bp.internal_resistance)
    n_step = int(round(cfg.step_seconds / cfg.dt))
    n_avg = int(round(cfg.average_seconds / cfg.dt))
    rows = {"command": [], "krpm": [], "thrust": [], "voltage": []}
    volt = bat.voltage
    for u in cfg.commands:
        cmds = [u if i < cfg.powered else 0.0 for i in range(4)]
        f_noise = rng.normal(0.0, cfg.force_noise, n_avg)
        r_noise = rng.normal(0.0, cfg.rpm_noise, n_avg)
        k_sum = t_sum = v_sum = 0.0
        for j in range(n_step):
            *_, p_el = rot.step(cmds, True, volt, cfg.dt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            volt = bat.step(p_el + bp.avionics_power, cfg.dt)
            i = j - (n_step - n_avg)
            if i >= 0:
                k_sum += rot.krpm[0] * (1.0 + r_noise[i])
                t_sum += rot.thrust[0] + f_noise[i]
                v_sum += volt
        rows["command"].append(u)
        rows["krpm"].append(k_sum / n_avg)
        rows["thrust"].append(t_sum / n_avg)
        rows["voltage"].append(v_sum / n_avg)
    return {k: np.array(v) for k, v in rows.items()}


def read_bench_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Real bench data: columns ``command``, ``rpm`` (RPM, or ``krpm``), ``thrust`` [N]; ``voltage`` optional."""
    p = Path(path)
    try:
        with p.open() as fh:
            rows = list(csv.DictReader(fh))
    except OSError as err:
        raise StudyError(f"{p}: {err.strerror}") from None
    if not rows:
        raise StudyError(f"{p}: no data rows")
    cols = set(rows[0])
    need = {"command", "thrust"}
    if not need <= cols or not ({"rpm", "krpm"} & cols):
        raise StudyError(f"{p}: needs columns command, rpm (or krpm), thrust (has {sorted(cols)})")
    out: dict[str, list[float]] = {"command": [], "krpm": [], "thrust": [], "voltage": []}
    for n, r in enumerate(rows, start=2):
        try:
            u, th = float(r["command"]), float(r["thrust"])
            k = float(r["krpm"]) if "krpm" in r and r["krpm"] else float(r["rpm"]) / 1000.0
            v = float(r["voltage"]) if r.get("voltage") else float("nan")
        except ValueError:
            raise StudyError(f"{p}: line {n}: not a number") from None
        if not all(math.isfinite(x) for x in (u, th, k)):
            raise StudyError(f"{p}: line {n}: non-finite value")
        out["command"].append(u)
        out["krpm"].append(k)
        out["thrust"].append(th)
        out["voltage"].append(v)
    if len(out["command"]) < 4:
        raise StudyError(f"{p}: at least 4 rows are needed for the fits (got {len(out['command'])})")
    return {k: np.array(v) for k, v in out.items()}


def fit_thrust_map(data: dict[str, np.ndarray], v_ref: float | None = None) -> dict:
    (a, b, c), r2_t = fit_quadratic(data["krpm"], data["thrust"])
    (s, o), r2_k = fit_linear(data["command"], data["krpm"])
    out = {"thrust_vs_krpm": {"a": a, "b": b, "c": c, "r2": r2_t},
           "krpm_vs_command": {"slope": s, "offset": o, "r2": r2_k}}
    v = data.get("voltage")
    if v_ref and v is not None and np.all(np.isfinite(v)):
        (sn, on), r2_n = fit_linear(data["command"], data["krpm"] * v_ref / v)
        out["krpm_vs_command_at_v_ref"] = {"slope": sn, "offset": on, "r2": r2_n, "v_ref": v_ref}
    return out


def thrust_map_study(airframe: str = DEFAULT_AIRFRAME, seed: int = 0, bench_csv: str | None = None) -> dict:
    af = get_airframe(airframe)
    tm = af.thrust_map
    truth = {"a": tm.a, "b": tm.b, "c": tm.c, "slope": tm.rpm_slope, "offset": tm.rpm_offset, "v_ref": tm.v_ref}
    runs = {}
    for powered in (1, 4):
        data = bench_sweep(af, BenchConfig(powered=powered), seed)
        fit = fit_thrust_map(data, tm.v_ref)
        k = data["krpm"]
        t_true = np.array([tm.thrust(x) for x in k])
        q = fit["thrust_vs_krpm"]
        t_fit = (q["a"] * k + q["b"]) * k + q["c"]
        fit["max_thrust_curve_error"] = float(np.max(np.abs(t_fit - t_true)))
        fit["max_thrust_curve_error_share"] = float(np.max(np.abs(t_fit - t_true)) / np.max(t_true))
        runs[f"{powered}_powered"] = {"fit": fit, "data": {k_: v.round(5).tolist() for k_, v in data.items()}}
    out = {"study": "thrust-map", "airframe": af.name, "seed": seed, "truth": truth, "runs": runs,
           "bench": {"step_seconds": BenchConfig.step_seconds, "average_seconds": BenchConfig.average_seconds,
                     "force_noise_N": BenchConfig.force_noise, "rpm_noise": BenchConfig.rpm_noise}}
    if bench_csv:
        data = read_bench_csv(bench_csv)
        out["user_bench"] = {"file": str(bench_csv), "fit": fit_thrust_map(data, tm.v_ref),
                             "data": {k_: v.tolist() for k_, v in data.items()}}
    return out


def thrust_map_html(res: dict) -> str:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=1, cols=3, subplot_titles=("thrust vs speed", "speed vs command", "thrust vs command"))
    tr = res["truth"]
    for name, run in res["runs"].items():
        d, f = run["data"], run["fit"]
        k = np.array(d["krpm"])
        q = f["thrust_vs_krpm"]
        fig.add_trace(go.Scatter(x=k, y=d["thrust"], mode="markers", name=f"bench, {name}"), 1, 1)
        fig.add_trace(go.Scatter(x=k, y=(q["a"] * k + q["b"]) * k + q["c"], name=f"fit, {name}"), 1, 1)
        fig.add_trace(go.Scatter(x=d["command"], y=d["krpm"], mode="markers", name=f"speed, {name}"), 1, 2)
        fig.add_trace(go.Scatter(x=d["command"], y=d["thrust"], mode="lines+markers", name=f"thrust, {name}"), 1, 3)
    kk = np.linspace(4, 24, 50)
    fig.add_trace(go.Scatter(x=kk, y=(tr["a"] * kk + tr["b"]) * kk + tr["c"], name="true map",
                             line={"dash": "dot"}), 1, 1)
    fig.update_xaxes(title_text="kRPM", row=1, col=1)
    fig.update_xaxes(title_text="command", row=1, col=2)
    fig.update_xaxes(title_text="command", row=1, col=3)
    fig.update_layout(height=450)
    rows = []
    for name, run in res["runs"].items():
        q, s = run["fit"]["thrust_vs_krpm"], run["fit"]["krpm_vs_command"]
        rows.append(f"<tr><td>{name}</td><td>{q['a']:.4f}</td><td>{q['b']:.4f}</td><td>{q['c']:.3f}</td>"
                    f"<td>{q['r2']:.4f}</td><td>{s['slope']:.3f}</td><td>{s['offset']:.3f}</td><td>{s['r2']:.4f}</td>"
                    f"<td>{100 * run['fit']['max_thrust_curve_error_share']:.2f} %</td></tr>")
    rows.append(f"<tr><td>true map</td><td>{tr['a']:.4f}</td><td>{tr['b']:.4f}</td><td>{tr['c']:.3f}</td><td></td>"
                f"<td>{tr['slope']:.3f}</td><td>{tr['offset']:.3f}</td><td>at {tr['v_ref']:.0f} V</td><td></td></tr>")
    table = ("<table><tr><th></th><th>a</th><th>b</th><th>c</th><th>R<sup>2</sup></th><th>slope</th><th>offset</th>"
             "<th>R<sup>2</sup></th><th>max curve error</th></tr>" + "".join(rows) + "</table>")
    note = ("<p>T = a k<sup>2</sup> + b k + c (k in kRPM, T in N) and k = slope &middot; command + offset, as in "
            "thesis 8.1 (figures 8.1, 8.2: a = 0.0515, b = -0.0902, c = -0.996, R<sup>2</sup> 0.997; slope 19.26, "
            "offset 3.65, R<sup>2</sup> 0.991). The speed map depends on the battery voltage: with four motors "
            "powered the pack sags more and the same command gives a lower speed.</p>")
    return _page("thrust map (thesis 8.1)", note + table, [fig])


# ---- agility (8.2) ----------------------------------------------------------------------------------
def agility_study(airframe: str = DEFAULT_AIRFRAME, seed: int = 0, laps: float = 3.0) -> dict:
    from sim.lab.experiment import ExperimentSpec, run

    rows = []
    for ctrl in ("indi", "ndi"):
        r = run(ExperimentSpec(name="circle", airframe=airframe, controller=ctrl, accel_g=3.0, radius=2.5,
                               laps=laps, seed=seed))
        rows.append({"controller": ctrl, "rms_position_error": r.rms_position_error,
                     "max_position_error": r.max_position_error, "rms_altitude_error": r.rms_altitude_error,
                     "max_accel_g": r.max_accel_g, "saturation_share": r.saturation_share,
                     "mean_power": r.mean_power, "energy": r.energy, "window": list(r.window)})
    cut = 1.0 - rows[0]["rms_position_error"] / rows[1]["rms_position_error"]
    return {"study": "agility", "airframe": airframe, "seed": seed, "circle": {"accel_g": 3.0, "radius": 2.5,
                                                                               "laps": laps},
            "rows": rows, "indi_error_cut": cut}


def agility_html(res: dict) -> str:
    import plotly.graph_objects as go

    rows = "".join(f"<tr><td>{r['controller']}</td><td>{100 * r['rms_position_error']:.2f}</td>"
                   f"<td>{100 * r['max_position_error']:.2f}</td><td>{100 * r['rms_altitude_error']:.2f}</td>"
                   f"<td>{r['max_accel_g']:.2f}</td><td>{100 * r['saturation_share']:.0f} %</td>"
                   f"<td>{r['mean_power']:.0f}</td></tr>" for r in res["rows"])
    table = ("<table><tr><th>controller</th><th>RMS cm</th><th>max cm</th><th>RMS altitude cm</th><th>max g</th>"
             f"<th>saturated</th><th>mean power W</th></tr>{rows}</table><p>INDI cuts the RMS position error by "
             f"{100 * res['indi_error_cut']:.0f} % (Sun et al.: more than 78 % from INDI and a drag model).</p>")
    fig = go.Figure([go.Bar(x=[r["controller"] for r in res["rows"]],
                            y=[100 * r["rms_position_error"] for r in res["rows"]], name="RMS position error")])
    fig.update_layout(height=350, yaxis_title="RMS position error [cm]")
    return _page("agility: 3 g circles (thesis 8.2)", table, [fig])


# ---- baseline (8.5) --------------------------------------------------------------------------------
BASELINE_RUNS = (
    ("3 g circle r 2.5 m", {"name": "circle", "accel_g": 3.0, "radius": 2.5, "laps": 2.0}),
    ("1 g circle r 2 m", {"name": "circle", "accel_g": 1.0, "radius": 2.0, "laps": 2.0}),
    ("figure 8, 3 m/s", {"name": "figure8", "size": 2.5, "speed": 3.0, "laps": 1.0}),
    ("5 m/s gust step in hover", {"name": "gust", "gust": 5.0}),
)


def baseline_study(seed: int = 0) -> dict:
    from sim.lab.experiment import ExperimentSpec, run

    rows = []
    for label, spec in BASELINE_RUNS:
        for airframe, wings in (("xwing-naca0015", "wings"), ("quad", "no wings")):
            for ctrl in ("indi", "ndi"):
                r = run(ExperimentSpec(airframe=airframe, controller=ctrl, seed=seed, **spec))
                value = r.extra["max_deviation"] if spec["name"] == "gust" else r.rms_position_error
                rows.append({"trajectory": label, "airframe": airframe, "wings": wings, "controller": ctrl,
                             "metric": "max deviation" if spec["name"] == "gust" else "RMS position error",
                             "error": value, "rms_altitude_error": r.rms_altitude_error,
                             "mean_power": r.mean_power, "saturation_share": r.saturation_share})
    return {"study": "baseline", "seed": seed, "rows": rows}


def baseline_html(res: dict) -> str:
    import plotly.graph_objects as go

    rows = "".join(f"<tr><td>{r['trajectory']}</td><td>{r['wings']}</td><td>{r['controller']}</td>"
                   f"<td>{r['metric']}</td><td>{100 * r['error']:.2f}</td><td>{100 * r['rms_altitude_error']:.2f}</td>"
                   f"<td>{r['mean_power']:.0f}</td><td>{100 * r['saturation_share']:.0f} %</td></tr>"
                   for r in res["rows"])
    table = ("<table><tr><th>trajectory</th><th>airframe</th><th>controller</th><th>metric</th><th>error cm</th>"
             "<th>RMS altitude cm</th><th>mean power W</th><th>saturated</th></tr>" + rows + "</table>")
    labels = sorted({r["trajectory"] for r in res["rows"]}, key=[x[0] for x in BASELINE_RUNS].index)
    fig = go.Figure()
    for wings in ("wings", "no wings"):
        for ctrl in ("indi", "ndi"):
            ys = [100 * next(r["error"] for r in res["rows"] if r["trajectory"] == lb and r["wings"] == wings
                             and r["controller"] == ctrl) for lb in labels]
            fig.add_trace(go.Bar(x=labels, y=ys, name=f"{ctrl}, {wings}"))
    fig.update_layout(barmode="group", height=420, yaxis_title="error [cm]", yaxis_type="log")
    return _page("baseline: INDI against NDI, with and without wings (thesis 8.5)", table, [fig])


# ---- efficiency (8.4) ------------------------------------------------------------------------------
EFFICIENCY_AIRFRAMES = ("xwing-naca0015", "xwing-ag25", "quad")
EFFICIENCY_SPEEDS = (2.0, 4.0, 6.0, 8.0, 10.0)
HALL = (60.0, 45.0)
"""The thesis's flight hall [m]; the racetrack is 55 m x 20 m inside it (23 m straights, 10 m turns)."""
TRACK = {"length": 55.0, "width": 20.0, "laps": 1.0, "altitude": 2.0}
DEPARTED = 1.0
"""A run whose position error exceeds this [m] left its trajectory: its power is not a cruise figure."""


def efficiency_study(seed: int = 0, speeds=EFFICIENCY_SPEEDS, airframes=EFFICIENCY_AIRFRAMES,
                     controller: str = "indi") -> dict:
    """Power and J/m against speed on a hall racetrack, closed loop, beside the trim sweep's steady level flight."""
    from flight.traj import builtins
    from sim.lab.experiment import ExperimentSpec, fly
    from sim.trim import trim

    rows = []
    for name in airframes:
        af = get_airframe(name)
        for v in speeds:
            tr = builtins.racetrack(speed=v, **TRACK)
            m = tr.metadata
            t_ramp = 2.0 * m["ramp_laps"] * m["perimeter"] / m["speed"]
            r = fly(ExperimentSpec(name="racetrack", airframe=name, controller=controller, seed=seed), tr,
                    (t_ramp, tr.duration - t_ramp), "the constant-speed lap")
            tp = trim(af, v)
            departed = r.max_position_error > DEPARTED
            rows.append({
                "airframe": name, "speed": v, "controller": controller, "departed": departed,
                "rms_position_error": r.rms_position_error, "max_position_error": r.max_position_error,
                "mean_power": r.mean_power, "energy_per_metre": r.energy_per_metre,
                "wing_lift_share": r.wing_lift_share, "saturation_share": r.saturation_share,
                "mean_collective": r.extra.get("mean_collective"),
                "mean_wingless_thrust": r.extra.get("mean_wingless_thrust"),
                "trim_power": tp.electrical_power if tp else None,
                "trim_energy_per_metre": tp.energy_per_metre if tp else None,
                "trim_lift_share": tp.lift_share if tp else None,
            })
    quad = {r["speed"]: r for r in rows if r["airframe"] == "quad"}
    for r in rows:
        q = quad.get(r["speed"])
        ok = q and not q["departed"] and not r["departed"] and r["mean_power"] > 0
        r["saving_vs_quad"] = 1.0 - r["mean_power"] / q["mean_power"] if ok else None
        r["thrust_vs_wingless"] = (r["mean_collective"] / r["mean_wingless_thrust"]
                                   if r["mean_collective"] and r["mean_wingless_thrust"] else None)
    return {"study": "efficiency", "seed": seed, "controller": controller, "hall": list(HALL), "track": TRACK,
            "rows": rows}


def efficiency_html(res: dict) -> str:
    import plotly.graph_objects as go

    def f(x, fmt, scale=1.0):
        return "-" if x is None else format(scale * x, fmt)

    rows = "".join(
        f"<tr><td>{r['airframe']}</td><td>{r['speed']:g}</td><td>{'departed' if r['departed'] else 'yes'}</td>"
        f"<td>{f(r['rms_position_error'], '.1f', 100)}</td><td>{f(r['mean_power'], '.0f')}</td>"
        f"<td>{f(r['energy_per_metre'], '.1f')}</td><td>{f(r['saving_vs_quad'], '.0f', 100)}</td>"
        f"<td>{f(r['wing_lift_share'], '.0f', 100)}</td><td>{f(r['mean_collective'], '.1f')}</td>"
        f"<td>{f(r['mean_wingless_thrust'], '.1f')}</td><td>{f(r['thrust_vs_wingless'], '.2f')}</td>"
        f"<td>{f(r['trim_power'], '.0f')}</td><td>{f(r['trim_lift_share'], '.0f', 100)}</td></tr>"
        for r in res["rows"])
    table = ("<table><tr><th>airframe</th><th>speed m/s</th><th>tracked</th><th>RMS cm</th><th>power W</th>"
             "<th>J/m</th><th>saving vs quad %</th><th>wing lift %</th><th>thrust N</th><th>wingless quad N</th>"
             "<th>ratio</th><th>trim W</th><th>trim lift %</th></tr>" + rows + "</table>")
    t = res["track"]
    note = (f"<p>Closed loop ({res['controller']}, noise on) on a {t['length']:g} m x {t['width']:g} m racetrack "
            f"inside the {res['hall'][0]:g} m x {res['hall'][1]:g} m hall, one lap at constant speed after a "
            "ramp; power is the battery's, turns included. 'thrust N' is the collective the controller commanded, "
            "'wingless quad N' what a quad of the same mass needs for the same reference (m |a_ref + g|, thesis "
            "8.4.3); a ratio below 1 is thrust the wings carried. 'trim' is `xwing trim`'s steady level flight at "
            f"that speed (straight, minimum power). A run whose error exceeded {DEPARTED:g} m departed from its "
            "trajectory (docs/efficiency.md explains where and why).</p>")
    figs = []
    for key, label in (("mean_power", "mean electrical power [W]"), ("energy_per_metre", "energy per metre [J/m]")):
        fig = go.Figure()
        for name in sorted({r["airframe"] for r in res["rows"]}):
            pts = [r for r in res["rows"] if r["airframe"] == name and not r["departed"]]
            fig.add_trace(go.Scatter(x=[r["speed"] for r in pts], y=[r[key] for r in pts], mode="lines+markers",
                                     name=name))
        fig.update_layout(height=380, xaxis_title="speed [m/s]", yaxis_title=label)
        figs.append(fig)
    return _page("efficiency: power against speed in the hall (thesis 8.4)", note + table, figs)


# ---- aero-id ----------------------------------------------------------------------------------------
def aero_id_html(res: dict) -> str:
    import plotly.graph_objects as go

    rows = "".join(
        f"<tr><td>{r['seed']}</td><td>{'on' if r['noise'] else 'off'}</td><td>{r['cl_alpha']:.3f}</td>"
        f"<td>{r['truth']:.3f}</td><td>{100 * r['error']:+.1f} %</td><td>{r['truth_secant']:.3f}</td>"
        f"<td>{100 * r['joint_fit_error']:+.1f} %</td><td>{100 * r['h_force_20pct_shift']:+.1f} %</td>"
        f"<td>{r['samples']}</td><td>{r['alpha_range_deg']:.1f}</td><td>{r['r2']:.3f}</td>"
        f"<td>{100 * r['rms_position_error']:.1f}</td></tr>"
        for r in res["runs"])
    table = ("<table><tr><th>seed</th><th>noise</th><th>CL_alpha /rad</th><th>truth (+-3 deg) /rad</th>"
             "<th>error</th><th>secant slope /rad</th><th>error, c_H fitted too</th><th>slope shift, c_H +20 %</th>"
             "<th>samples</th><th>|alpha| max deg</th><th>R<sup>2</sup></th><th>RMS cm</th></tr>"
             + rows + "</table>")
    note = ("<p>The manoeuvre: a vertical yo-yo at about 3 m/s with a slower sideways sway, so the air meets the "
            "wings along the chord with a sweeping angle of attack. The regression uses only what the flight "
            "process logs (estimated velocity, attitude, body rates, rotor speeds and its aero acceleration "
            "estimate) and the wing geometry; the truth is the slope of the simulator's finite-span polar at the "
            f"flight's Reynolds number. Samples with a wing beyond {res['alpha_max_deg']:g} deg are left out; the "
            "secant slope is the least-squares slope of that polar over the same range (it steepens past 3 deg). "
            + ("The rotors' H-force coefficient comes from the airframe file "
               f"({res['h_force_coeff']:g} s/m, a rotor property): in this manoeuvre the lift and H-force regressors "
               "are about 0.98 correlated, and fitting both lets the sensor noise decide how the force splits "
               "(the column 'c_H fitted too')." if res["h_force"] == "airframe" else
               "The rotors' H-force coefficient is fitted with the lift slope.") + "</p>")
    fig = go.Figure([go.Bar(x=[f"seed {r['seed']}, noise {'on' if r['noise'] else 'off'}" for r in res["runs"]],
                            y=[r["cl_alpha"] for r in res["runs"]], name="identified"),
                     go.Scatter(x=[f"seed {r['seed']}, noise {'on' if r['noise'] else 'off'}" for r in res["runs"]],
                                y=[r["truth"] for r in res["runs"]], mode="markers", name="truth")])
    fig.update_layout(height=380, yaxis_title="lift slope [1/rad]")
    return _page("aero-id: the lift slope from flight data", note + table, [fig])


# ---- pages -------------------------------------------------------------------------------------------
def _page(title: str, body: str, figures) -> str:
    from plotly.io import to_html

    plots = "".join(to_html(f, include_plotlyjs=(i == 0), full_html=False) for i, f in enumerate(figures))
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>xwing: {title}</title><style>"
            "body{font-family:sans-serif;margin:20px;max-width:1200px}td,th{padding:2px 8px;text-align:right}"
            f"</style></head><body><h1>{title}</h1>{body}{plots}</body></html>")


def run_study(name: str, out_dir: Path, seed: int = 0, airframe: str = "xwing-naca0015",
              bench_csv: str | None = None, speeds=None) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if name == "thrust-map":
        res = thrust_map_study(airframe, seed, bench_csv)
        html = thrust_map_html(res)
    elif name == "agility":
        res = agility_study(airframe, seed)
        html = agility_html(res)
    elif name == "baseline":
        res = baseline_study(seed)
        html = baseline_html(res)
    elif name == "aero-id":
        from sim.lab.aero_id import aero_id_study

        res = aero_id_study(airframe)
        html = aero_id_html(res)
    elif name == "efficiency":
        res = efficiency_study(seed, speeds or EFFICIENCY_SPEEDS)
        html = efficiency_html(res)
    else:
        raise StudyError(f"unknown study '{name}' ({', '.join(STUDIES)}, all)")
    (out_dir / f"{name}.json").write_text(json.dumps(res, indent=1))
    (out_dir / f"{name}.html").write_text(html)
    return res


def write_index(out_dir: Path, results: dict[str, dict]) -> Path:
    items = "".join(f"<li><a href='{n}.html'>{n}</a> (<a href='{n}.json'>numbers</a>)</li>" for n in results)
    path = Path(out_dir) / "index.html"
    path.write_text("<!doctype html><html><head><meta charset='utf-8'><title>xwing experiments</title></head>"
                    f"<body><h1>xwing: the thesis's experiments</h1><ul>{items}</ul></body></html>")
    return path
