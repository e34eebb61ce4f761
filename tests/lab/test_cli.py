"""The xwing command line as a user runs it: real processes, exit codes, JSON."""

import json
import subprocess
import sys

import pytest


def run(*args):
    return subprocess.run([sys.executable, "-m", "xwing", *args], capture_output=True, text=True, timeout=120)


def test_trim_json_hover_and_cruise():
    r = run("trim", "--airframe", "xwing-naca0015", "--speed", "0:12:12", "--compare", "quad", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["airframe"] == "xwing-naca0015" and out["compare"] == "quad"
    hover, cruise = out["points"]
    assert sum(hover["best"]["motor_thrust"]) == pytest.approx(out["weight"] / 0.99619, rel=0.005)
    assert hover["best"]["energy_per_metre"] is None  # infinite at zero speed, null in JSON
    assert hover["saving_percent"] < 0  # the wings cost power in hover
    assert cruise["saving_percent"] > 0
    assert cruise["best"]["energy_per_metre"] == pytest.approx(cruise["best"]["electrical_power"] / 12.0)


@pytest.mark.slow
def test_trim_sensitivity_brackets_the_default_with_every_effect():
    """docs/efficiency.md's bands: each effect at its low and high end moves the power to either side of the
    default (or leaves it: the +-45 deg X has no pair interference), all of them together further."""
    r = run("trim", "--airframe", "xwing-naca0015", "--speed", "12", "--compare", "quad", "--sensitivity", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert [e["name"] for e in out["effects"]] == ["air density", "axial body drag", "pair interference",
                                                    "motor and ESC losses"]
    (pt,) = out["points"]
    p = pt["power"]
    assert pt["lift_share"] > 0.9  # the wing-borne branch
    for name, band in pt["effects"].items():
        assert band["low"] <= p + 0.5 and band["high"] >= p - 0.5, (name, band, p)
    assert pt["effects"]["pair interference"]["low"] == pytest.approx(p, abs=1e-6)
    assert pt["effects"]["axial body drag"]["high"] > p + 5.0  # 0.030 against 0.025 m^2 at 12 m/s
    assert pt["all"]["low"] < min(b["low"] for b in pt["effects"].values()) + 0.5
    assert pt["all"]["high"] > max(b["high"] for b in pt["effects"].values()) - 0.5
    savings = [v for v in pt["saving_percent"].values() if v is not None]
    assert min(savings) <= pt["saving_percent"]["default"] <= max(savings)
    assert pt["saving_percent"]["default"] == pytest.approx(100 * (1 - p / pt["compare_power"]), abs=1e-9)


@pytest.mark.slow
def test_trim_table_sweep_shows_every_speed():
    r = run("trim", "--airframe", "xwing-ag25", "--speed", "0:16:4", "--compare", "quad")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip() and ln.split()[0][0].isdigit()]
    assert [float(ln.split()[0]) for ln in lines] == [0.0, 4.0, 8.0, 12.0, 16.0]
    assert "saving %" in r.stdout


@pytest.mark.slow
def test_an_experiment_the_supervisor_ends_says_so():
    """The AG25 departs in a 12 m/s cruise; the autopilot's crash detector cuts the motors before the measured
    part: the report says when and why and shows no numbers for the window it never reached."""
    r = run("experiment", "cruise", "--speed", "12", "--distance", "40", "--airframe", "xwing-ag25")
    assert r.returncode == 0, r.stderr
    early = next(ln for ln in r.stdout.splitlines() if ln.startswith("ENDED EARLY"))
    assert "now disarmed" in early and "crash: thrust axis" in early and "motors cut" in early, early
    assert float(early.split("t = ")[1].split(" s")[0]) < 11.25  # before the constant-speed part begins
    assert "RMS position error      nan cm" in r.stdout


def test_trim_all_marks_the_minimum_power_equilibrium():
    r = run("trim", "--speed", "12", "--all")
    assert r.returncode == 0
    assert r.stdout.count("*") == 2  # the marked row and the legend


def test_aero_polar_table_full_range():
    r = run("aero", "--airfoil", "naca0015", "--alpha", "-180:180:5", "--re", "2e5", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert len(out["alpha_deg"]) == 73
    i10 = out["alpha_deg"].index(10.0)
    assert out["cl"][i10] == pytest.approx(0.97, abs=0.005)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("trim", "--speed", "50"), "--speed: 50 is outside the limit [0, 40]"),
        (("trim", "--speed", "nan"), "non-finite"),
        (("trim", "--speed", "0:10:0"), "step must be > 0"),
        (("trim", "--airframe", "nope"), "unknown airframe 'nope'"),
        (("trim", "--speed", "5", "--heading-sweep", "0:90:500", "--speed", "5:6:1"), "single --speed"),
        (("trim", "--speed", "12", "--air-density", "2"), "--air-density: 2 is outside the limit [0.5, 1.5]"),
        (("trim", "--speed", "12", "--sensitivity", "--all"), "--sensitivity: trims at the default"),
        (("experiment", "hover", "--air-density", "nan"), "--air-density: nan is outside the limit"),
        (("aero", "--airfoil", "naca2412"), "unknown 'naca2412'"),
        (("aero", "--alpha", "-200:0:1"), "-200 is outside the limit [-180, 180]"),
        (("aero", "--re", "1e9"), "outside the limit [1e3, 1e7]"),
        (("aero", "--bogus",), "unrecognized arguments"),
    ],
)
def test_bad_input_exits_2_with_the_field_and_limit(args, needle):
    r = run(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert r.stdout == ""


def test_bad_airframe_file_exits_2(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[geometry]\nchord = -1\n')
    r = run("trim", "--airframe", str(f))
    assert r.returncode == 2
    assert "field 'geometry.chord'" in r.stderr and "greater than or equal to 0.005" in r.stderr


def test_an_airframe_file_with_the_old_efficiency_field_is_told_what_replaced_it(tmp_path):
    f = tmp_path / "old.toml"
    f.write_text('name = "old"\n[rotor]\nmotor_esc_efficiency = 0.78\n')
    r = run("trim", "--airframe", str(f))
    assert r.returncode == 2
    assert "field 'rotor.motor_esc_efficiency' is no longer used" in r.stderr
    assert "rotor.motor_no_load_current" in r.stderr


def test_help_lists_the_commands():
    r = run("--help")
    assert r.returncode == 0 and "trim" in r.stdout and "aero" in r.stdout
