"""Closed loop in lockstep against the plant, noise and delays on: the issue's must-show numbers."""

import json
import math
import subprocess
import sys

import pytest

from sim.lab.experiment import ExperimentError, ExperimentSpec, run


@pytest.fixture(scope="module")
def circle_3g():
    spec = dict(name="circle", accel_g=3.0, radius=2.5, laps=3)
    return {c: run(ExperimentSpec(controller=c, **spec)) for c in ("indi", "ndi")}


def test_3g_circle_indi_within_5_cm_and_70_percent_better_than_ndi(circle_3g, record_property):
    indi, ndi = circle_3g["indi"], circle_3g["ndi"]
    record_property("indi_rms_m", indi.rms_position_error)
    record_property("ndi_rms_m", ndi.rms_position_error)
    record_property("indi_max_accel_g", indi.max_accel_g)
    assert indi.max_accel_g == pytest.approx(3.0, abs=0.15)  # the vehicle really pulled 3 g
    assert indi.rms_position_error <= 0.05
    assert indi.rms_position_error <= 0.30 * ndi.rms_position_error
    assert indi.window_note.startswith("the constant-speed laps")


@pytest.mark.parametrize("seed", [0, *(pytest.param(s, marks=pytest.mark.slow) for s in (1, 2, 3))])
def test_circle_with_3_m_s_mean_wind_and_turbulence_indi_within_10_cm(seed, record_property):
    # 3 m/s along +x and 0.5 m/s turbulence per axis (0.5 s correlation time); measured over seeds 0-19:
    # 3.7-4.4 cm RMS (docs/controller.md). The vehicle still pulls its 3 g, the motors at the edge half the time.
    r = run(ExperimentSpec(name="circle", controller="indi", accel_g=3.0, radius=2.5, laps=3, wind=(3.0, 0.0, 0.0),
                           turbulence=0.5, seed=seed))
    record_property("rms_m", r.rms_position_error)
    assert r.rms_position_error <= 0.10
    assert r.max_accel_g == pytest.approx(3.0, abs=0.3)
    assert r.window_note.startswith("the constant-speed laps")


def test_circle_with_3_m_s_mean_wind_alone_indi_within_10_cm(record_property):
    r = run(ExperimentSpec(name="circle", controller="indi", accel_g=3.0, radius=2.5, laps=3, wind=(3.0, 0.0, 0.0)))
    record_property("rms_m", r.rms_position_error)
    assert r.rms_position_error <= 0.10


def test_hover_side_gust_step_of_5_m_s(record_property):
    r = run(ExperimentSpec(name="gust", controller="indi", gust=5.0, duration=4.0))
    record_property("max_deviation_m", r.extra["max_deviation"])
    record_property("recovered_after_s", r.extra["recovered_after"])
    assert r.extra["max_deviation"] <= 0.25
    assert r.extra["recovered_after"] is not None and r.extra["recovered_after"] <= 2.0
    assert r.final_position_error <= 0.05


def test_hover_is_still_with_noise():
    r = run(ExperimentSpec(name="hover", controller="indi", gust=0.0, duration=4.0))
    assert r.rms_position_error < 0.01
    assert r.saturation_share == 0.0
    assert r.mean_power == pytest.approx(535.0, rel=0.05)  # the trim's hover power, 533 W


def test_bad_experiment_requests():
    with pytest.raises(ExperimentError, match="unknown 'pid'"):
        run(ExperimentSpec(controller="pid"))
    with pytest.raises(ExperimentError, match=r"--turbulence must be in \[0, 5\]"):
        run(ExperimentSpec(turbulence=-1.0))


def test_experiment_cli_json():
    r = subprocess.run([sys.executable, "-m", "xwing", "experiment", "hover", "--duration", "2", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("rms_position_error", "max_position_error", "rms_altitude_error", "max_accel_g", "saturation_share",
                "mean_power", "energy", "energy_per_metre", "wing_lift_share", "indi_residual_rms", "sim_seconds",
                "wall_seconds", "realtime_factor"):
        assert key in out
    assert math.isfinite(out["rms_position_error"]) and out["rms_position_error"] < 0.02
    bad = subprocess.run([sys.executable, "-m", "xwing", "experiment", "hover", "--wind", "1,2"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--wind: expected 3 numbers" in bad.stderr


def test_estimator_tracks_the_truth_in_flight():
    from flight.control.estimator import Estimator
    from flight.traj import builtins
    from sim.lab import experiment as experiments

    errs = []
    orig = Estimator.predict

    def spy(self, t, gyro, accel):
        orig(self, t, gyro, accel)
        if self.initialised and hasattr(spy, "plant"):
            p = spy.plant
            errs.append((math.dist(self.p, p.p), math.dist(self.v, p.v),
                         2 * math.acos(min(1.0, abs(sum(a * b for a, b in zip(self.q, p.q, strict=True)))))))

    from sim import plant as plant_mod

    orig_init = plant_mod.Plant.__init__

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        spy.plant = self

    Estimator.predict = spy
    plant_mod.Plant.__init__ = init
    try:
        experiments.run(ExperimentSpec(name="circle", controller="indi", accel_g=1.0, radius=2.0, laps=1))
    finally:
        Estimator.predict = orig
        plant_mod.Plant.__init__ = orig_init
    tail = errs[200:]
    rms = [math.sqrt(sum(e[i] ** 2 for e in tail) / len(tail)) for i in range(3)]
    assert rms[0] < 0.005  # position within 5 mm
    assert rms[1] < 0.05  # velocity within 5 cm/s
    assert rms[2] < math.radians(0.5)  # attitude within half a degree
    assert builtins is not None


@pytest.mark.slow
def test_fast_cruise_holds_with_the_cross_path_feedforward_slowed(record_property):
    # 12 m/s straight: with 6.3 as written (both slow filters at 0 Hz) the feedforward cancels the wings' side-force
    # damping one filter lag late and the vehicle departs sideways; slowed across the path it cruises.
    spec = dict(name="cruise", controller="indi", speed=12.0, distance=40.0)
    ours = run(ExperimentSpec(**spec))
    thesis = run(ExperimentSpec(**spec, params={"aero_lateral_hz": 0.0, "aero_longitudinal_hz": 0.0}))
    record_property("rms_m", ours.rms_position_error)
    record_property("rms_thesis_ff_m", thesis.rms_position_error)
    record_property("power_w", ours.mean_power)
    assert ours.rms_position_error < 0.02  # measured 0.8 cm
    assert ours.mean_power < 700.0  # measured 597 W; departed: ~1.5 kW
    # Departed: with the supervisor in the loop its crash detector cuts the motors before the constant-speed part
    # (measured: flipped at 9.0 s of the reference, caught at 9.1 s, thrust axis 127 deg off); flown on, 86 cm.
    assert "crash" in thesis.extra or thesis.rms_position_error > 0.20, thesis.extra
    # And in turns: the hall racetrack at 10 m/s (10 m turns, 1 g), where the full cross-path feedforward departed.
    from sim.lab.studies import efficiency_study

    lap = efficiency_study(speeds=(10.0,), airframes=("xwing-naca0015",))["rows"][0]
    record_property("racetrack_10_rms_m", lap["rms_position_error"])
    assert not lap["departed"] and lap["rms_position_error"] < 0.05  # measured 2.3 cm (57 cm, departed, before)


@pytest.mark.slow
def test_ag25_cruise_holds_with_the_longitudinal_feedforward_slowed(record_property):
    # The AG25 at 8 m/s: with 6.3 along the path and vertically (aero_longitudinal_hz 0), cancelling the
    # wings' drag and lift changes the angle of attack the thrust axis sets, a loop with a gain above one: the
    # pitch swings at ~4 Hz and the vehicle tumbles. Slowed to 1 Hz it cruises, the wings carrying 43 %.
    spec = dict(name="cruise", airframe="xwing-ag25", controller="indi", speed=8.0, distance=40.0)
    ours = run(ExperimentSpec(**spec))
    unslowed = run(ExperimentSpec(**spec, params={"aero_longitudinal_hz": 0.0}))
    record_property("rms_m", ours.rms_position_error)
    record_property("rms_unslowed_m", unslowed.rms_position_error)
    record_property("power_w", ours.mean_power)
    record_property("lift_share", ours.wing_lift_share)
    assert ours.rms_position_error < 0.02  # measured 0.5 cm
    assert ours.mean_power < 500.0 and ours.wing_lift_share > 0.3  # measured 404 W, 43 %; departed: 1344 W
    # Departed: flown on, 63 cm (max 1.5 m); with the supervisor in the loop it flips and the crash detector cuts
    # the motors (2026-12-17: flipped 8.5 s into the reference).
    assert "crash" in unslowed.extra or unslowed.rms_position_error > 0.20, unslowed.extra
    from sim.lab.studies import efficiency_study

    lap = efficiency_study(speeds=(8.0,), airframes=("xwing-ag25",))["rows"][0]
    record_property("racetrack_8_rms_m", lap["rms_position_error"])
    assert not lap["departed"] and lap["rms_position_error"] < 0.05  # measured 1.9 cm (departed before)
