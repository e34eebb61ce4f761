"""Trim: equilibria that the plant itself holds, the family of attitudes, efficiency against the quad."""

import math

import pytest

from flight.rotation import matrix_to_quat
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.trim import TrimError, Trimmer


def _hold_in_plant(af, pt):
    """Put the plant in the trimmed state and step once: it must not accelerate."""
    tr = Trimmer(af)
    R = tr.attitude(math.radians(pt.pitch_deg), math.radians(pt.roll_deg), math.radians(pt.heading_deg))
    plant = Plant(af, PlantConfig(ground=False, sensors=SensorParams(noise=False)))
    plant.set_state(position=(0, 0, 20), velocity=(pt.speed, 0, 0), q_wxyz=matrix_to_quat(R.tolist()))
    tr.loads(pt.speed, math.radians(pt.heading_deg), math.radians(pt.pitch_deg), math.radians(pt.roll_deg),
             list(pt.motor_thrust))
    plant.rotors.krpm = list(tr.rotors.krpm)
    plant.rotors.v_induced = list(tr.rotors.v_induced)
    plant.battery.voltage = af.params.rotor.v_ref
    plant.avionics_power = 0.0
    plant.step(pt.motor_command)
    return plant


@pytest.mark.parametrize(("name", "speed"), [("xwing-naca0015", 0.0), ("xwing-naca0015", 12.0),
                                             ("xwing-ag25", 12.0), ("quad", 10.0)])
def test_trimmed_state_is_an_equilibrium_of_the_plant(name, speed, request):
    af = request.getfixturevalue({"xwing-naca0015": "naca", "xwing-ag25": "ag25", "quad": "quad"}[name])
    pt = Trimmer(af).best(speed)
    assert pt is not None and pt.feasible
    plant = _hold_in_plant(af, pt)
    assert math.hypot(*plant.a) < 0.005 * 9.81  # linear acceleration under 0.5 % g
    J = af.inertia
    alpha = [plant.w[i] / plant.dt for i in range(3)]  # started from rest: angular acceleration
    torque = max(abs(sum(J[i][k] * alpha[k] for k in range(3))) for i in range(3))
    assert torque < 0.005 * af.weight * 0.1  # moment under 0.5 % of weight x 10 cm


def test_hover_trim_thrust_equals_weight(naca, ag25, quad):
    for af in (naca, ag25, quad):
        pt = Trimmer(af).best(0.0)
        assert pt.tilt_deg == pytest.approx(0.0, abs=1e-6)
        vertical = sum(pt.motor_thrust) * math.cos(math.radians(af.params.geometry.motor_tilt_deg))
        assert vertical == pytest.approx(af.weight, rel=0.005)
        assert max(pt.motor_thrust) - min(pt.motor_thrust) < 1e-6


def test_family_of_equilibria_from_air_brake_to_wing_borne(naca):
    pts = Trimmer(naca).equilibria(12.0)
    assert len(pts) >= 2
    assert pts[-1].tilt_deg - pts[0].tilt_deg > 20.0
    # Low-tilt member: wings far past stall acting as brakes; high-tilt member: wings carry the weight.
    assert min(abs(a) for a in pts[0].wing_alpha_deg) > 25.0
    assert pts[-1].lift_share > 0.8
    assert pts[-1].electrical_power < 0.5 * pts[0].electrical_power
    best = Trimmer(naca).best(12.0)
    assert best == min(pts, key=lambda p: p.electrical_power)


def test_winged_airframes_beat_the_quad_only_in_fast_flight(naca, ag25, quad):
    tn, ta, tq = Trimmer(naca), Trimmer(ag25), Trimmer(quad)
    # Hover and slow flight: the wings' mass and broadside drag cost power.
    for v in (0.0, 4.0, 8.0):
        assert tn.best(v).electrical_power > tq.best(v).electrical_power
    # Fast flight: passive lift wins (the physics decides how much; docs/efficiency.md reports it).
    for v in (13.0, 15.0):
        assert tn.best(v).electrical_power < tq.best(v).electrical_power
        assert ta.best(v).electrical_power < tn.best(v).electrical_power
    assert tn.best(14.0).lift_share > 0.9


def test_heading_matters_for_the_ag25(ag25):
    tr = Trimmer(ag25)
    between = tr.best(12.0, 0.0)   # wings at +-20 deg dihedral seen from ahead
    sideways = tr.best(12.0, 90.0)  # flying along body y: wings at +-70 deg
    assert between.electrical_power < 0.5 * sideways.electrical_power


def test_four_fold_symmetry_of_the_naca_trim(naca):
    tr = Trimmer(naca)
    # The wings repeat every 90 deg; the props alternate CW/CCW, so the whole vehicle repeats every 180 deg
    # and a 90 deg turn changes only how the yaw trim is shared between the motors.
    a, b, c = tr.best(12.0, 10.0), tr.best(12.0, 100.0), tr.best(12.0, 190.0)
    assert c.electrical_power == pytest.approx(a.electrical_power, rel=1e-6)
    assert b.electrical_power == pytest.approx(a.electrical_power, rel=1e-3)
    assert b.tilt_deg == pytest.approx(a.tilt_deg, abs=0.05)
    assert b.wing_lift == pytest.approx(a.wing_lift, rel=1e-3)


def test_bad_trim_requests(naca):
    tr = Trimmer(naca)
    with pytest.raises(TrimError, match=r"speed must be in \[0, 40\] m/s"):
        tr.equilibria(float("nan"))
    with pytest.raises(TrimError, match=r"heading must be in \[-360, 360\]"):
        tr.equilibria(10.0, 400.0)
