"""Trajectories: built-ins, yaw laws, sampling, wire format and schema, waypoint files, feasibility, CLI."""

import json
import math
import subprocess
import sys

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight.airframe import GRAVITY, get_airframe
from flight.traj import builtins, feasibility, planner, waypoints
from flight.traj.minsnap import PlanError
from flight.traj.trajectory import Trajectory, TrajectoryFormatError, trajectory_schema

NACA = get_airframe("xwing-naca0015")


def _dense(traj, n=20000):
    t = np.linspace(0.0, traj.duration, n)
    return t, traj.sample(t, 3)


def test_3g_circle_peaks_at_3g_on_the_stated_radius():
    traj = builtins.circle(accel_g=3.0, radius=2.5, laps=3)
    t, s = _dense(traj, 40000)
    a = np.linalg.norm(s["a"], axis=1)
    assert a.max() / GRAVITY == pytest.approx(3.0, rel=0.01)
    cruise = (t > 0.3 * traj.duration) & (t < 0.7 * traj.duration)
    r = np.hypot(s["p"][cruise, 0], s["p"][cruise, 1])
    assert np.max(np.abs(r - 2.5)) < 0.01 * 2.5
    speed = np.linalg.norm(s["v"][cruise], axis=1)
    assert np.max(np.abs(speed - math.sqrt(3 * GRAVITY * 2.5))) < 0.01 * speed.mean()
    # Starts and ends at rest on the circle, at the stated height.
    assert np.linalg.norm(s["v"][0]) < 1e-9 and np.linalg.norm(s["v"][-1]) < 1e-9
    assert np.allclose(s["p"][:, 2], 1.5)


@pytest.mark.parametrize("name", ["figure8", "lemniscate", "racetrack"])
def test_closed_curves_cruise_at_their_speed(name):
    traj = builtins.build(name, speed=3.0, laps=2)
    t, s = _dense(traj)
    speed = np.linalg.norm(s["v"], axis=1)
    cruise = (t > 0.4 * traj.duration) & (t < 0.6 * traj.duration)
    assert np.max(np.abs(speed[cruise] - 3.0)) < 0.02 * 3.0
    assert speed.max() < 3.0 * 1.02


def test_racetrack_fits_its_length_and_width():
    traj = builtins.racetrack(length=50.0, width=15.0, speed=10.0)
    _, s = _dense(traj)
    assert s["p"][:, 0].max() == pytest.approx(25.0, abs=0.05) and s["p"][:, 0].min() == pytest.approx(-25.0, abs=0.05)
    assert s["p"][:, 1].max() == pytest.approx(7.5, abs=0.05)
    assert traj.metadata["straight"] > 20.0  # long straights for efficiency runs


def test_takeoff_land_hover():
    up = builtins.takeoff(height=1.2, speed=0.5)
    s = up.sample([0.0, up.duration / 2, up.duration], 1)
    assert s["p"][-1, 2] == pytest.approx(1.2) and s["v"][1, 2] == pytest.approx(0.5, rel=1e-6)
    down = builtins.land(position=(1, 2, 1.5), ground=0.2, speed=0.4)
    assert down.sample([down.duration], 0)["p"][0].tolist() == pytest.approx([1, 2, 0.2])
    h = builtins.hover((1.0, 2.0, 3.0), duration=4.0, yaw_deg=90)
    r = h.reference(2.0)
    assert r.position == (1.0, 2.0, 3.0) and r.yaw == pytest.approx(math.pi / 2) and r.velocity == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("position", "velocity"), [((0, 0, 1.2), (1.2, 0, 0)), ((0, 0, 1.0), (3, 0, -1)),
                                                    ((0, 0, 0.4), (0.5, 0, -2)), ((0, 0, 0.25), (0, 0, -1))])
def test_land_from_motion_brakes_and_descends_without_a_step_or_the_floor(position, velocity):
    # A land commanded while moving (even descending fast near the floor): the reference starts with the
    # vehicle's velocity, never steps, never goes below the ground, and ends at rest on it.
    ground = 0.1575
    land = builtins.land(position=position, ground=ground, velocity=velocity)
    t = np.arange(0.0, land.duration + 1e-9, 0.001)
    refs = [land.reference(x) for x in t]
    p = np.array([r.position for r in refs])
    assert refs[0].velocity == pytest.approx(velocity, abs=1e-9)
    assert np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) < 0.005  # 1 ms apart: under 5 m/s everywhere
    assert p[:, 2].min() >= ground - 1e-3
    assert p[-1].tolist() == pytest.approx([p[-1][0], p[-1][1], ground], abs=1e-6)
    assert np.linalg.norm(refs[-1].velocity) < 1e-6


def test_follow_yaw_is_the_coordinated_turn():
    traj = builtins.circle(accel_g=1.0, radius=2.0, laps=1)
    t = np.linspace(0.5, traj.duration - 0.5, 500)
    s = traj.sample(t, 2)
    v = s["v"]
    moving = np.hypot(v[:, 0], v[:, 1]) > 0.3
    assert np.allclose(np.cos(s["yaw"][moving]), np.cos(np.arctan2(v[moving, 1], v[moving, 0])), atol=1e-9)
    # Yaw rate = a_lateral / V (thesis eq 6.1 with level flight): omega = V / r in the cruise.
    cruise = (t > 0.4 * traj.duration) & (t < 0.6 * traj.duration)
    assert np.allclose(s["yaw_rate"][cruise], math.sqrt(GRAVITY * 2.0) / 2.0, rtol=0.01)
    # At the start the plan holds the departure heading (+y for this counter-clockwise circle), also for
    # times before the start (a vehicle waiting at the start point) and after the end (the last heading).
    assert traj.reference(0.0).yaw == pytest.approx(math.pi / 2, abs=0.05)
    assert traj.reference(-1.0).yaw == traj.reference(0.0).yaw
    assert traj.reference(traj.duration + 5.0).yaw == traj.reference(traj.duration).yaw


def test_yaw_through_waypoint_headings_turns_the_short_way():
    wps = waypoints.validate({"yaw": "waypoints", "waypoints": [
        {"position": [0, 0, 1], "time": 0.0, "yaw_deg": 170},
        {"position": [1, 0, 1], "time": 2.0, "yaw_deg": -170},
        {"position": [2, 0, 1], "time": 4.0, "yaw_deg": -170},
    ]})
    traj = planner.plan(wps, planner.PlanOptions(yaw="waypoints"))
    s = traj.sample(np.linspace(0, 4, 400), 1)
    # 170 -> 190 deg the short way (never swinging back through 0), through each heading at its time.
    assert np.degrees(s["yaw"]).min() > 165.0 and np.degrees(s["yaw"]).max() < 197.0
    assert math.degrees(traj.reference(2.0).yaw) == pytest.approx(190.0, abs=1e-6)
    assert abs(s["yaw_rate"][0]) < 1e-9 and abs(s["yaw_rate"][-1]) < 1e-9


def test_scalar_reference_matches_vectorised_sampling():
    traj = builtins.figure8(size=2.0, speed=2.5, laps=1)
    for t in np.linspace(0, traj.duration, 37):
        r = traj.reference(float(t))
        s = traj.sample([t], 4)
        assert np.allclose(r.position, s["p"][0], atol=1e-12) and np.allclose(r.jerk, s["j"][0], atol=1e-9)
        assert np.allclose(r.snap, s["s"][0], atol=1e-7)
        assert math.cos(r.yaw - s["yaw"][0]) == pytest.approx(1.0, abs=1e-12)


def test_json_round_trip_and_schema():
    for traj in (builtins.circle(laps=1), builtins.hover(), builtins.takeoff()):
        text = traj.to_json()
        jsonschema.validate(json.loads(text), trajectory_schema())
        back = Trajectory.from_json(text)
        t = np.linspace(0, traj.duration, 200)
        a, b = traj.sample(t, 3), back.sample(t, 3)
        for key in ("p", "v", "a", "j", "yaw", "yaw_rate"):
            assert np.array_equal(a[key], b[key])


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d.update(version=2), "version"),
        (lambda d: d["durations"].__setitem__(0, -1.0), "durations.0"),
        (lambda d: d["position"]["coefficients"].pop(), "coefficients must be"),
        (lambda d: d["yaw"].update(mode="spin"), "yaw"),
        (lambda d: d.update(extra=1), "extra"),
    ],
)
def test_bad_trajectory_json_is_refused_naming_the_field(mutate, needle):
    d = builtins.circle(laps=1).to_dict()
    mutate(d)
    with pytest.raises(TrajectoryFormatError, match=needle):
        Trajectory.from_dict(d)
    with pytest.raises(TrajectoryFormatError, match="not valid JSON"):
        Trajectory.from_json("{nope")


def test_waypoint_files_yaml_json_csv_agree(tmp_path):
    wp = [[0, 0, 1], [2, 0, 1.5], [2, 3, 1.5], [0, 3, 1]]
    (tmp_path / "w.yaml").write_text("waypoints:\n" + "".join(f"  - position: {p}\n" for p in wp))
    (tmp_path / "w.json").write_text(json.dumps({"waypoints": [{"position": p} for p in wp]}))
    (tmp_path / "w.csv").write_text("x,y,z\n" + "".join(f"{p[0]},{p[1]},{p[2]}\n" for p in wp))
    trajs = [planner.plan(waypoints.load(tmp_path / f"w.{ext}")) for ext in ("yaml", "json", "csv")]
    t = np.linspace(0, trajs[0].duration, 100)
    for tr in trajs[1:]:
        assert tr.duration == pytest.approx(trajs[0].duration, rel=1e-9)
        assert np.allclose(tr.sample(t, 0)["p"], trajs[0].sample(t, 0)["p"], atol=1e-9)


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({"waypoints": [{"position": [0, 0, 1]}]}, "at least two waypoints"),
        ({"waypoints": [{"position": [0, 0, 1]}, {"position": [0, 0, 1]}]}, "waypoint 1 repeats waypoint 0"),
        ({"waypoints": [{"position": [0, 0, 1]}, {"position": [float("nan"), 0, 1]}]}, "waypoint 1 field 'position"),
        ({"waypoints": [{"position": [0, 0, 1], "time": 0}, {"position": [1, 0, 1], "time": 0}]},
         "waypoint 1: time 0.0 must be greater than"),
        ({"waypoints": [{"position": [0, 0, 1], "time": 0}, {"position": [1, 0, 1]}]}, "on every waypoint or on none"),
        ({"yaw": "spin", "waypoints": [{"position": [0, 0, 1]}, {"position": [1, 0, 1]}]}, "unknown yaw mode 'spin'"),
        ({"waypoints": [{"position": [0, 0]}, {"position": [1, 0, 1]}]}, "waypoint 0 field 'position"),
        ({"waypoints": [{"position": [0, 0, 1], "speed": 3}, {"position": [1, 0, 1]}]}, "waypoint 0 field 'speed'"),
    ],
)
def test_bad_waypoints_name_the_waypoint_or_field(doc, needle):
    with pytest.raises(waypoints.WaypointError, match=needle):
        waypoints.validate(doc, "mission.yaml")


def test_bad_csv_and_unreadable_files(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("x,y,z\n0,0,1\n1,abc,1\n")
    with pytest.raises(waypoints.WaypointError, match="waypoint 1 column 'y': 'abc' is not a number"):
        waypoints.load(f)
    with pytest.raises(waypoints.WaypointError, match="cannot read"):
        waypoints.load(tmp_path / "missing.yaml")
    with pytest.raises(waypoints.WaypointError, match="unknown file type '.txt'"):
        waypoints.load(tmp_path / "w.txt")
    (tmp_path / "b.yaml").write_text("waypoints: [unclosed")
    with pytest.raises(waypoints.WaypointError, match="not valid YAML"):
        waypoints.load(tmp_path / "b.yaml")


def test_feasibility_hover_thrust_share_is_the_hand_number(naca):
    rep = feasibility.check(builtins.hover((0, 0, 1), 3.0), naca, feasibility.Limits(thrust_margin=0.2))
    f_max = naca.thrust_map.max_thrust(6 * 3.7)
    expect = naca.mass * GRAVITY * 1.2 / (4 * math.cos(math.radians(5))) / f_max
    assert rep.peak_thrust_share == pytest.approx(expect, rel=1e-9)
    assert rep.feasible and rep.peak_tilt_deg == pytest.approx(0.0, abs=1e-9)


def test_feasibility_reports_every_violation_with_limit_worst_and_time(naca):
    traj = builtins.circle(accel_g=3.0, radius=2.5, laps=1)
    fence = feasibility.Geofence.box(-2.0, -3.0, 0.0, 3.0, 3.0, 3.0)
    lim = feasibility.Limits(v_max=5.0, tilt_max_deg=60.0, geofence=fence, duration_max=5.0)
    rep = feasibility.check(traj, naca, lim)
    checks = {v.check.split(" ")[0]: v for v in rep.violations}
    assert {"speed", "tilt", "geofence", "duration", "thrust"} <= set(checks)
    v = checks["speed"]
    assert v.limit == 5.0 and v.worst == pytest.approx(math.sqrt(3 * GRAVITY * 2.5), rel=0.01)
    assert 0.0 < v.time < traj.duration
    tilt = checks["tilt"]
    assert tilt.worst == pytest.approx(math.degrees(math.atan(3.0)), abs=0.2)  # a 3 g level turn: 71.6 deg
    assert "limit 60" in tilt.message()


def test_feasibility_refuses_a_jump_in_position_velocity_or_acceleration(naca):
    """A reference with a jump asks for an instant change of thrust direction: the 1 m step is refused where it
    jumps, a planned line is not, and a trajectory file whose second segment starts 0.3 m/s faster is refused on
    the velocity."""
    step = feasibility.check(builtins.step(offset=(1.0, 0.0, 0.0), at=1.0), naca)
    (v,) = [v for v in step.violations if "jump" in v.check]
    assert v.check.startswith("position") and v.worst == pytest.approx(1.0) and v.time == pytest.approx(1.0)
    line = builtins.line(start=(0.0, 0.0, 1.0), end=(3.0, 1.0, 1.5))
    assert not [v for v in feasibility.check(line, naca).violations if "jump" in v.check]
    doc = builtins.circle(accel_g=1.0, radius=2.0, laps=1).to_dict()
    # The last segment starts 0.3 m/s faster along x (coefficients in normalised time: c1 / T is the velocity).
    doc["position"]["coefficients"][-1][1][0] += 0.3 * doc["durations"][-1]
    bad = feasibility.check(Trajectory.from_dict(doc), naca)
    (v,) = [v for v in bad.violations if "jump" in v.check]
    assert v.check.startswith("velocity") and v.worst == pytest.approx(0.3, rel=1e-6) and v.limit == 0.02


def test_polygon_geofence_margin():
    fence = feasibility.Geofence(z_min=0, z_max=5, polygon=((0, 0), (10, 0), (10, 10), (0, 10)))
    m = fence.margin(np.array([[5.0, 5.0, 2.5], [1.0, 5.0, 2.5], [-1.0, 5.0, 2.5], [5.0, 5.0, 4.8]]))
    assert m.tolist() == pytest.approx([2.5, 1.0, -1.0, 0.2])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(2, 12), st.integers(0, 10_000))
def test_property_planned_waypoints_are_feasible_or_reported(n, seed):
    rng = np.random.default_rng(seed)
    pts = np.cumsum(rng.normal(size=(n, 3)) * 2.0, axis=0) + [0, 0, 2.0]
    if np.min(np.linalg.norm(np.diff(pts, axis=0), axis=1)) < 1e-2:
        return
    wps = waypoints.validate({"waypoints": [{"position": p.tolist()} for p in pts]})
    traj = planner.plan(wps, planner.PlanOptions(v_max=float(rng.uniform(0.5, 8)), a_max=float(rng.uniform(1, 20))))
    t, s = _dense(traj, 2000)
    assert all(np.all(np.isfinite(s[k])) for k in ("p", "v", "a", "j", "yaw", "yaw_rate"))
    rep = feasibility.check(traj, NACA)
    assert rep.feasible == (len(rep.violations) == 0)
    for v in rep.violations:
        assert math.isfinite(v.worst) and 0.0 <= v.time <= traj.duration + 1e-9


def test_bad_builtin_parameters():
    with pytest.raises(PlanError, match=r"accel_g must be in \[0.05, 6\]"):
        builtins.circle(accel_g=9.0)
    with pytest.raises(PlanError, match="takes no parameter"):
        builtins.build("circle", speed=3.0)
    with pytest.raises(PlanError, match="too short for turns"):
        builtins.racetrack(length=5.0, width=10.0)


# ---- CLI ------------------------------------------------------------------------------------------
def run(*args):
    return subprocess.run([sys.executable, "-m", "xwing", "plan", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_plan_builtin_circle_3g_is_reported_infeasible_on_thrust():
    r = run("--builtin", "circle", "--accel-g", "3", "--radius", "2.5", "--laps", "3", "--json")
    assert r.returncode == 1, r.stderr
    rep = json.loads(r.stdout)["report"]
    assert rep["peak_accel_g"] == pytest.approx(3.0, rel=0.01)
    assert [v["check"] for v in rep["violations"]] == ["thrust per motor (share of max)"]
    r = run("--builtin", "circle", "--accel-g", "3", "--radius", "2.5", "--laps", "3", "--thrust-margin", "0")
    assert r.returncode == 0 and "feasible" in r.stdout


def test_cli_plan_file_writes_a_loadable_trajectory(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("v_max: 2\na_max: 3\nwaypoints:\n  - position: [0, 0, 1]\n  - position: [3, 0, 1]\n"
                 "  - position: [3, 3, 2]\n")
    out = tmp_path / "t.json"
    r = run(str(f), "--airframe", "quad", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "duration" in r.stdout and "feasible" in r.stdout
    traj = Trajectory.from_json(out.read_text())
    assert traj.metadata["airframe"] == "quad"
    assert traj.sample([traj.duration], 0)["p"][0].tolist() == pytest.approx([3, 3, 2], abs=1e-9)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--builtin", "circle", "--accel-g", "nan"), "accel_g must be in"),
        (("nope.yaml",), "cannot read"),
        ((), "give a WAYPOINTS file"),
        (("--builtin", "line", "--vmax", "-1"), "v_max"),
        (("--builtin", "circle", "--geofence", "1,2,3"), "expected 6 numbers"),
    ],
)
def test_cli_plan_bad_input_exits_2(args, needle):
    r = run(*args)
    assert r.returncode == 2 and needle in r.stderr and r.stdout == ""


def test_cli_waypoint_outside_geofence_exits_2(tmp_path):
    f = tmp_path / "m.csv"
    f.write_text("x,y,z\n0,0,1\n9,0,1\n")
    r = run(str(f), "--geofence=-3,-3,0,3,3,3")
    assert r.returncode == 2 and "waypoint 1 at [9.0, 0.0, 1.0] is outside the geofence" in r.stderr


def test_cli_schema():
    r = run("--schema")
    assert r.returncode == 0 and json.loads(r.stdout)["title"] == "TrajectoryFile"
