"""Transitions to and from the wing-borne branch, planned through the controller's wing model
(flight/traj/transition.py), the planned tilt on the trajectory's wire, and the allocator's airmode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight.airframe import GRAVITY, get_airframe
from flight.control.allocation import allocate
from flight.control.wingmodel import WingModel
from flight.traj import builtins
from flight.traj.trajectory import Trajectory
from flight.traj.transition import (
    TILT_HZ,
    TransitionError,
    hermite_segments,
    pitch_over_speed,
    plan,
    wing_borne_speed,
    wing_borne_tilt,
)


@pytest.fixture(scope="module", params=[("xwing-naca0015", 14.0), ("xwing-ag25", 12.0)])
def planned(request):
    name, speed = request.param
    af = get_airframe(name)
    model = WingModel(af)
    return name, speed, af.mass, model, plan(model, af.mass, speed), plan(model, af.mass, speed, decelerate=True)


def test_a_planned_transition_is_level_flight_the_model_can_fly_at_every_sample(planned):
    """Wherever the collective is above the planner's least, the model's force across the thrust axis balances
    the planned acceleration at the planned tilt (what the guidance will be asked); the collective never goes
    below that least (1.5 N); the height comes back."""
    name, speed, mass, model, up, down = planned
    for prof in (up, down):
        assert prof.thrust.min() >= 1.5 - 1e-9
        az = np.gradient(prof.vz, prof.t)
        free = prof.thrust > 1.5 + 0.05
        worst = 0.0
        for i in np.flatnonzero(free)[::7]:
            g = model.across(float(prof.tilt[i]), float(max(prof.v[i], 0.0)), mass, GRAVITY, float(prof.a[i]),
                             float(az[i]))
            worst = max(worst, abs(g) / (mass * GRAVITY))
        assert worst < 0.02, (name, worst)  # measured below 0.5 % of the weight (finite differences)
        assert abs(prof.z[-1]) < 0.01 and np.abs(prof.z).max() < 0.20  # measured 1-13 cm at most
    # From rest to the cruise and its wing-borne tilt, and back to rest.
    assert up.v[0] == 0.0 and up.v[-1] == pytest.approx(speed, abs=0.02)
    assert up.tilt[-1] == pytest.approx(wing_borne_tilt(model, mass, speed), abs=math.radians(0.5))
    assert down.v[-1] < 0.02 and abs(down.tilt[-1]) < math.radians(1.0)
    # The pitch-over is no faster than the tilt filter makes it (about 104 deg/s per Hz of its natural
    # frequency: measured 208 deg/s at 2 Hz, 317 at 3 Hz).
    for prof in (up, down):
        rate = np.abs(np.gradient(prof.tilt, prof.t))
        assert np.degrees(rate.max()) < 125.0 * TILT_HZ


def test_the_pitch_over_waits_until_the_wing_borne_root_is_clear_of_the_middle_one():
    for name, lo, hi in (("xwing-naca0015", 11.0, 13.5), ("xwing-ag25", 8.0, 10.5)):
        af = get_airframe(name)
        model = WingModel(af)
        v_fold, v_over = wing_borne_speed(model, af.mass), pitch_over_speed(model, af.mass)
        assert lo < v_fold < v_over < hi, (name, v_fold, v_over)  # NACA 11.2 / 12.8, AG25 8.15 / 9.75 m/s
        roots = model.level_tilts(v_over, af.mass)
        assert len(roots) < 3 or roots[-1] - roots[-2] >= math.radians(15.0) - 1e-6


def test_a_cruise_without_a_wing_borne_branch_is_refused_with_the_speed_named():
    af = get_airframe("xwing-naca0015")
    with pytest.raises(TransitionError, match="cruise_speed 10.0 m/s"):
        plan(WingModel(af), af.mass, 10.0)


def test_the_wing_cruise_carries_its_tilt_on_the_wire_and_ordinary_trajectories_none():
    af = get_airframe("xwing-ag25")
    tr = builtins.cruise(speed=12.0, distance=20.0, altitude=2.0, accel=3.5, wing_model=(WingModel(af), af.mass))
    assert tr.tilt is not None and "transition" in tr.metadata
    back = Trajectory.from_json(tr.to_json())
    for t in np.linspace(0.0, tr.duration, 37):
        a, b = tr.reference(float(t)), back.reference(float(t))
        assert a.tilt == pytest.approx(b.tilt, abs=1e-12) and a.position == pytest.approx(b.position, abs=1e-9)
    w0, w1 = tr.metadata["cruise_window"]
    mid = tr.reference(0.5 * (w0 + w1))
    assert math.degrees(mid.tilt) == pytest.approx(math.degrees(wing_borne_tilt(WingModel(af), af.mass, 12.0)),
                                                   abs=0.01)
    assert mid.velocity[0] == pytest.approx(12.0, abs=1e-6)
    plain = builtins.cruise(speed=12.0, distance=20.0)  # no wing model: the min-snap ramps, no tilt
    assert plain.tilt is None and math.isnan(plain.reference(1.0).tilt)
    assert "tilt" not in plain.to_dict()


def test_septic_hermite_segments_match_position_to_jerk_at_every_knot():
    """Each segment's own polynomial meets the knot's value and first three derivatives at both of its ends."""
    t = np.array([0.0, 0.3, 0.7, 1.2])
    rng = np.random.default_rng(3)
    p, v, a, j = (rng.normal(size=(4, 3)) for _ in range(4))
    pw = hermite_segments(t, p, v, a, j)
    for i, T in enumerate(np.diff(t)):
        c = pw.coeffs[i]  # (8 powers of tau, 3 axes)
        for end, k in ((0.0, i), (1.0, i + 1)):
            for d, want in enumerate((p, v, a, j)):
                got = sum(math.factorial(m) / math.factorial(m - d) * end ** (m - d) * c[m]
                          for m in range(d, 8)) / T ** d
                assert got == pytest.approx(want[k], abs=1e-9)


def test_airmode_keeps_roll_and_pitch_at_the_lower_bound(naca):
    """Where the wings carry the vehicle the collective sits at the floor; without airmode roll and pitch give
    way to it (the quad's choice), with airmode the collective rises to make room."""
    ginv = np.linalg.inv(np.array(naca.allocation_matrix())).tolist()
    mu = (1.0, 0.0, 0.15, 0.0)  # a collective below the floor and a pitch moment
    quad = allocate(mu, ginv, 0.3, 22.0)
    air = allocate(mu, ginv, 0.3, 22.0, airmode=True)
    assert quad.rp_scale == pytest.approx(0.0, abs=1e-9)
    assert air.rp_scale == pytest.approx(1.0) and min(air.thrust) == pytest.approx(0.3)
    G = np.array(naca.allocation_matrix())
    assert (G @ np.array(air.thrust))[2] == pytest.approx(0.15, rel=1e-9)


@pytest.mark.parametrize(("tilt_hz", "accel"), [(2.0, 4.5), (3.0, 3.5), (4.0, 3.5)])
def test_the_way_up_never_returns_a_runaway_ramp(tilt_hz, accel):
    """These three once returned a ramp whose duration grew 1.05^200-fold (10^12 m): the filter's one-step
    jerk, scaled by the quintic's length squared, kept its peak above the cap. Now a plan is sane or refused."""
    af = get_airframe("xwing-ag25")
    model = WingModel(af)
    try:
        up = plan(model, af.mass, 14.0, accel=accel, tilt_hz=tilt_hz)
    except TransitionError:
        return
    assert up.distance < 100.0 and np.abs(up.a).max() <= 1.5 * accel, (up.distance, np.abs(up.a).max())
    assert up.v[-1] == pytest.approx(14.0, abs=0.02)  # measured 54-59 m, peak 3.6-4.6 m/s^2


def test_the_way_back_pitches_back_early_only_where_the_pitch_back_is_small():
    """The AG25 leaves its wing-borne branch where the quad-like branch can take the full deceleration within
    35 deg (its wings then brake broadside): shorter than braking on the wings and within the climb allowance.
    The NACA X-wing's pitch-back from 14 m/s would be 38 deg: it brakes on its wings as before."""
    from flight.traj import transition as T

    ag = get_airframe("xwing-ag25")
    m = WingModel(ag)
    early = plan(m, ag.mass, 14.0, decelerate=True, brake_switch="auto")
    late = plan(m, ag.mass, 14.0, decelerate=True, brake_switch="wing")
    assert early.distance < late.distance - 10.0, (early.distance, late.distance)  # measured 73 and 93 m
    assert np.abs(early.z).max() <= T.HEIGHT_EXCURSION + 1e-9
    naca = get_airframe("xwing-naca0015")
    n = WingModel(naca)
    auto = plan(n, naca.mass, 14.0, decelerate=True, brake_switch="auto")
    wing = plan(n, naca.mass, 14.0, decelerate=True, brake_switch="wing")
    assert auto.distance == pytest.approx(wing.distance, abs=1e-9)
    with pytest.raises(TransitionError, match="pitch-back"):
        plan(n, naca.mass, 14.0, decelerate=True, brake_switch="quad")
