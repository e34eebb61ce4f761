"""Controller equations: allocation, yaw authority, attitude and heading rules, INDI, mode switches."""

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from flight.airframe import derive, load_airframe
from flight.control.allocation import allocate
from flight.control.controller import Controller
from flight.control.params import ControllerParamsError, controller_params
from flight.rotation import quat_from_euler
from flight.traj.trajectory import FlatReference
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams


@pytest.fixture(scope="module")
def G(naca):
    return np.array(naca.allocation_matrix())


def _ginv(naca):
    return np.linalg.inv(np.array(naca.allocation_matrix())).tolist()


@settings(max_examples=200, deadline=None)
@given(st.floats(10, 60), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-0.3, 0.3))
def test_allocation_is_exact_when_unsaturated(naca, fT, tx, ty, tz):
    ginv = _ginv(naca)
    assume(min(np.array(ginv) @ np.array([fT, tx, ty, tz])) > 0.0)  # a request the motors can meet
    r = allocate((fT, tx, ty, tz), ginv, 0.0, 1e6)
    mu = np.array(naca.allocation_matrix()) @ np.array(r.thrust)
    assert np.allclose(mu, [fT, tx, ty, tz], atol=1e-9)
    assert r.rp_scale == 1.0 and r.yaw_scale == 1.0 and not any(r.saturated)


@settings(max_examples=300, deadline=None)
@given(st.floats(0, 120), st.floats(-8, 8), st.floats(-8, 8), st.floats(-3, 3))
@example(fT=92.0, tx=0.0, ty=0.0, tz=0.0)  # 4 f_max: just beyond what four tilted motors give (CI found it)
def test_allocation_respects_bounds_and_priorities_when_saturated(naca, fT, tx, ty, tz):
    ginv = _ginv(naca)
    f_min, f_max = 0.3, 23.0
    r = allocate((fT, tx, ty, tz), ginv, f_min, f_max)
    u = np.array(r.thrust)
    assert np.all(u >= f_min - 1e-9) and np.all(u <= f_max + 1e-9)
    mu = np.array(naca.allocation_matrix()) @ u
    # Roll and pitch: delivered in full whenever their spread fits; otherwise scaled, never distorted.
    assert mu[1] == pytest.approx(r.rp_scale * tx, abs=1e-7) and mu[2] == pytest.approx(r.rp_scale * ty, abs=1e-7)
    if r.rp_scale < 1.0:
        assert r.yaw_scale <= 1.0
    # Yaw: only what is left; never more than asked, never the other sign.
    assert mu[3] == pytest.approx(r.yaw_scale * tz, abs=1e-7)
    assert 0.0 <= r.yaw_scale <= 1.0
    # Thrust before yaw: when the collective was cut, there was no room for the roll/pitch spread.
    if abs(r.thrust_delivered - fT) > 1e-6:
        spread = max(u) - min(u)
        # The collective each motor gives is its thrust times the z of its tilted axis (cos 5 deg), not f itself.
        per_motor = np.array(naca.allocation_matrix())[0]
        assert spread > 0 or fT < f_min * per_motor.sum() or fT > f_max * per_motor.sum()


def test_at_the_lower_bound_the_collective_comes_before_roll_and_pitch(naca):
    """Braking a climb, the collective asked for is near zero: roll/pitch get only the room above f_min, and the
    collective is not raised to make more (which pushed the vehicle on up: the 1 m/s climb below)."""
    ginv = _ginv(naca)
    G = np.array(naca.allocation_matrix())
    f_min, f_max = 0.3, 23.0
    r = allocate((4.0, 2.0, 0.0, 0.0), ginv, f_min, f_max)  # 1 N per motor, a 2 N m roll: needs +-1.3 N
    mu = G @ np.array(r.thrust)
    assert mu[0] == pytest.approx(4.0, abs=1e-6)  # the collective asked for, not more
    assert 0.0 < r.rp_scale < 1.0 and mu[1] == pytest.approx(r.rp_scale * 2.0, abs=1e-7)
    assert min(r.thrust) == pytest.approx(f_min, abs=1e-9)  # the room used up to the bound
    # At or below f_min there is no room at all: no roll, every motor at f_min.
    r0 = allocate((0.5, 1.0, 0.5, 0.0), ginv, f_min, f_max)
    assert r0.rp_scale == 0.0 and r0.thrust == pytest.approx((f_min,) * 4)
    # At the top the collective still gives way to roll/pitch.
    top = allocate((90.0, 2.0, 0.0, 0.0), ginv, f_min, f_max)
    assert top.rp_scale == 1.0 and (G @ np.array(top.thrust))[0] < 90.0


def test_tilt_raises_yaw_authority_by_the_lever_factor(naca):
    p = load_airframe("xwing-naca0015")
    flat = derive(p.model_copy(update={"geometry": p.geometry.model_copy(update={"motor_tilt_deg": 0.0})}))
    yaw_tilted = abs(np.array(naca.allocation_matrix())[3, 0])
    yaw_flat = abs(np.array(flat.allocation_matrix())[3, 0])
    r, k, d = 0.55, naca.drag_torque_ratio, math.radians(5.0)
    assert yaw_flat == pytest.approx(flat.drag_torque_ratio, rel=1e-9)
    assert yaw_tilted / yaw_flat == pytest.approx((r * math.sin(d) + k * math.cos(d)) / flat.drag_torque_ratio,
                                                  rel=1e-6)
    assert yaw_tilted / yaw_flat > 4.5  # the 5 deg tilt gives almost five times the yaw torque per newton


def _ref(pos=(0.0, 0.0, 2.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=0.0):
    return FlatReference(0.0, pos, vel, acc, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw, 0.0)


def _tick(ctrl, q=(1, 0, 0, 0), ref=None, p=(0.0, 0.0, 2.0), v=(0.0, 0.0, 0.0), gyro=(0, 0, 0), height=None,
          krpm=None):
    af = ctrl.af
    k = af.thrust_map.krpm_for_thrust(af.hover_thrust)
    return ctrl.update(p, v, q, gyro, (0.0, 0.0, 9.81), krpm or (k, k, k, k), 23.0, ref or _ref(), height)


def test_pure_yaw_error_gives_a_pure_z_rate(naca):
    ctrl = Controller(naca)
    out = _tick(ctrl, q=quat_from_euler(0.0, 0.0, 0.3))
    wx, wy, wz = out.omega_cmd
    assert abs(wx) < 1e-9 and abs(wy) < 1e-9
    assert wz < -0.1  # turn back towards yaw 0


def test_heading_switches_at_0_2_m_s_and_flips(naca):
    ctrl = Controller(naca)

    def heading(out):
        w, x, y, z = out.q_cmd
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    slow = _tick(ctrl, ref=_ref(vel=(0.0, 0.19, 0.0), yaw=0.0))
    fast = _tick(Controller(naca), ref=_ref(vel=(0.0, 0.21, 0.0), yaw=0.0))
    assert heading(slow) == pytest.approx(0.0, abs=1e-6)  # reference yaw below 0.2 m/s
    assert heading(fast) == pytest.approx(math.pi / 2, abs=1e-6)  # along the velocity above it
    # y flip: body heading pi, reference heading 0: the desired y axis stays on the body's side, so the
    # commanded heading is pi (the X-wing is symmetric; no half turn).
    flipped = _tick(Controller(naca), q=quat_from_euler(0, 0, math.pi), ref=_ref(yaw=0.0))
    assert abs(abs(heading(flipped)) - math.pi) < 1e-6


def test_anti_degeneracy_rule(naca):
    """Commanded acceleration along the heading (a 90 deg pitch command): x_c becomes -e_z, no NaN."""
    ctrl = Controller(naca, controller_params(tilt_max_deg=89.0))
    out = _tick(ctrl, ref=_ref(acc=(1000.0, 0.0, 0.0), vel=(5.0, 0.0, 0.0)))
    assert out.valid and all(math.isfinite(c) for c in out.commands)


def test_below_half_a_metre_the_ndi_path_is_used(naca):
    ctrl = Controller(naca)
    low = _tick(ctrl, height=0.4)
    high = _tick(ctrl, height=0.6)
    assert not low.indi_active and not low.aero_active
    assert high.indi_active and high.aero_active
    nd = _tick(Controller(naca, controller_params(variant="ndi")), height=2.0)
    assert not nd.indi_active and not nd.aero_active


def test_non_finite_input_never_reaches_a_motor(naca):
    out = _tick(Controller(naca), p=(float("nan"), 0.0, 2.0))
    assert not out.valid and out.commands == (0.0, 0.0, 0.0, 0.0)


def test_bad_controller_parameter_is_named():
    with pytest.raises(ControllerParamsError, match=r"'kp_xy'.*less than or equal to 400"):
        controller_params(kp_xy=1e4)
    with pytest.raises(ControllerParamsError, match="'variant'"):
        controller_params(variant="pid")


def _disturbed_hover(naca, variant, torque, ticks=400):
    """Hover in the plant (noise off), a constant roll torque from tick 50 on.

    Returns per tick the commanded roll torque and the attitude tracking error (angle between the body's and
    the commanded attitude) [rad]."""
    plant = Plant(naca, PlantConfig(ground=False, sensors=SensorParams(noise=False)))
    plant.set_state(position=(0, 0, 2))
    k = naca.thrust_map.krpm_for_thrust(naca.hover_thrust)
    plant.spin_up(k)
    ctrl = Controller(naca, controller_params(variant=variant))
    cmds = (naca.thrust_map.command_for_krpm(k, plant.battery.voltage),) * 4
    G1 = np.array(naca.allocation_matrix())[1]
    torques, errors = [], []
    for i in range(ticks):
        plant.disturbance_torque = (torque, 0.0, 0.0) if i >= 50 else (0.0, 0.0, 0.0)
        for _ in range(2):
            plant.step(cmds)
        esc = plant.sensors.esc
        krpm = tuple(r * 1e-3 for r in esc.rpm) if esc else tuple(plant.rotors.krpm)
        out = ctrl.update(plant.p, plant.v, plant.q, plant.sensors.imu.gyro, plant.sensors.imu.accel,
                          krpm, plant.battery.voltage, _ref())
        cmds = out.commands
        torques.append(float(G1 @ np.array(out.thrust)))
        dot = abs(sum(a * b for a, b in zip(plant.q, out.q_cmd, strict=True)))
        errors.append(2 * math.acos(min(1.0, dot)))
    return np.array(torques), np.array(errors)


def test_indi_cancels_a_constant_disturbance_torque(naca):
    tau = 0.5  # N m, about a tenth of the roll authority at hover
    torque_i, err_i = _disturbed_hover(naca, "indi", tau)
    torque_n, err_n = _disturbed_hover(naca, "ndi", tau)
    # INDI: 5 ticks (10 ms) after the step the commanded roll torque already opposes it to within 10 %,
    # and at the end it matches it to 10 % (the rest trims the side force of the tilted rotors).
    assert torque_i[55] == pytest.approx(-tau, rel=0.10)
    assert torque_i[-1] == pytest.approx(-tau, rel=0.10)
    # Attitude tracking: INDI leaves under 15 % of the error NDI (no integrator) holds, tau / (J k_rate k_att).
    j_xx = naca.inertia[0][0]
    p = controller_params()
    assert err_n[-1] == pytest.approx(tau / (j_xx * p.krate_xy * p.katt_xy), rel=0.25)
    assert err_i[-1] < 0.15 * err_n[-1]
