"""Crash detection in lockstep: the onboard CrashDetector, fed what the flight process feeds it, trips on a
vehicle held upside down within 0.5 s and never in the documented experiments (tests/test_supervisor.py has
its thresholds against a fake clock; tests/test_sitl.py has it in the running system)."""

import pytest

from gcs.experiments import ExperimentSpec, run


def test_a_vehicle_held_upside_down_is_detected_within_half_a_second():
    r = run(ExperimentSpec(name="hover", duration=4.0, gust=0.0, flip_at=1.0))
    assert "crash" in r.extra, r.extra
    assert 0.3 <= r.extra["crash_t"] - 1.0 <= 0.5, r.extra  # 0.3 s of persistence, then the next tick


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("spec", [
    dict(name="circle", accel_g=3.0, radius=2.5, laps=3),
    dict(name="gust", gust=5.0),
    dict(name="circle", accel_g=3.0, radius=2.5, laps=1, wind=(3.0, 0.0, 0.0), turbulence=0.5),
], ids=["3g-circle", "gust-step", "3g-circle-wind"])
def test_no_false_positive_in_the_documented_experiments(spec, seed):
    r = run(ExperimentSpec(seed=seed, **spec))
    assert "crash" not in r.extra, r.extra
    assert r.rms_position_error < 0.10  # and it flew the experiment as documented
