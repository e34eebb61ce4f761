"""Crash detection in lockstep: the supervisor's CrashDetector in the onboard autopilot cuts the motors of a
vehicle held upside down within 0.5 s and never trips in the documented experiments (tests/flight/test_supervisor.py has
its thresholds against a fake clock; tests/system/test_sitl.py has it in the running system)."""

import pytest

from flight.traj import builtins
from sim.lab.experiment import ExperimentSpec, fly, run
from sim.lab.studies import TRACK


def test_a_vehicle_held_upside_down_is_detected_within_half_a_second():
    r = run(ExperimentSpec(name="hover", duration=4.0, gust=0.0, flip_at=1.0))
    assert "crash" in r.extra, r.extra
    assert 0.25 <= r.extra["crash_t"] - 1.0 <= 0.5, r.extra  # 0.25 s of persistence, then the next tick


@pytest.mark.parametrize("spec", [
    dict(name="circle", accel_g=3.0, radius=2.5, laps=3, motor_loss=(2, 1.0, 3.0)),
    dict(name="hover", duration=6.0, gust=0.0, motor_loss=(1, 1.0, 1.0), airframe="quad"),
], ids=["3g-circle-motor-2-lost", "quad-hover-motor-1-lost"])
def test_a_motor_fault_is_detected_and_the_motors_cut(spec):
    """The supervisor is in the loop: it cuts the motors on the crash, so the vehicle may fall without finishing
    its flip. Detected within 0.75 s of the fault (measured 0.55-0.56 s: the tilt error grows past 45 deg, then 0.25 s
    of persistence), and never later than 0.5 s after a flip (true tilt > 90 deg)."""
    r = run(ExperimentSpec(**spec))
    lost = spec["motor_loss"][2]
    flipped, found = r.extra.get("flipped_t"), r.extra.get("crash_t")
    print(f"{spec['name']}: motor {spec['motor_loss'][0]} lost at {lost:g} s, flipped (true tilt > 90 deg) at "
          f"{flipped}, crash detected at {found}: {r.extra.get('crash')}")
    assert found is not None and 0.0 < found - lost <= 0.75, r.extra
    assert flipped is None or found - flipped <= 0.5, r.extra
    assert r.extra["left_tracking"]["mode"] == "disarmed", r.extra  # the motors cut, latched


@pytest.mark.parametrize("seed", [0, *(pytest.param(s, marks=pytest.mark.slow) for s in range(1, 10))])
@pytest.mark.parametrize("spec", [
    dict(name="circle", accel_g=3.0, radius=2.5, laps=3),
    dict(name="gust", gust=5.0),
    dict(name="circle", accel_g=3.0, radius=2.5, laps=1, wind=(3.0, 0.0, 0.0), turbulence=0.5),
], ids=["3g-circle", "gust-step", "3g-circle-wind"])
def test_no_false_positive_in_the_documented_experiments(spec, seed):
    r = run(ExperimentSpec(seed=seed, **spec))
    assert "crash" not in r.extra, r.extra
    assert r.rms_position_error < 0.10  # and it flew the experiment as documented


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("speed", [8.0, 10.0])
def test_no_false_positive_on_the_hall_racetrack(speed, seed):
    """The efficiency study's racetrack in the thesis's hall at 8 and 10 m/s (its fastest tracked speed). At
    10 m/s one seed of ten departs (a real tumble, issue 16's transition band): there the detector must trip,
    on a vehicle that truly flipped; everywhere else it must stay silent."""
    tr = builtins.racetrack(speed=speed, **TRACK)
    m = tr.metadata
    t_ramp = 2.0 * m["ramp_laps"] * m["perimeter"] / m["speed"]
    r = fly(ExperimentSpec(name="racetrack", seed=seed), tr, (t_ramp, tr.duration - t_ramp), "the lap")
    if r.max_position_error < 0.3:  # tracked
        assert "crash" not in r.extra and "flipped_t" not in r.extra, r.extra
    else:  # departed: a true crash, caught within 0.5 s of the flip
        print(f"{speed:g} m/s seed {seed}: departed {r.max_position_error:.2f} m; flipped at "
              f"{r.extra.get('flipped_t')}, detected at {r.extra.get('crash_t')}")
        assert "crash" in r.extra and r.extra["crash_t"] - r.extra["flipped_t"] <= 0.5, r.extra
