"""Strip-model wing aerodynamics: hand calculations, flow geometry, symmetry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.airframe import RHO_AIR, derive, get_airframe, load_airframe
from sim.aero import Wings, wing_aspect_ratio
from sim.polars import section_polar


def _variant(name, **wing):
    p = load_airframe(name)
    return derive(p.model_copy(update={"wing": p.wing.model_copy(update=wing)}))


def _strip_velocity(wings, k, speed, alpha_deg):
    """Body velocity that makes wing k's strips see ``alpha_deg`` with no spanwise flow."""
    ax, ay, nx, ny, _ = wings.arms[k]
    a = math.radians(alpha_deg)
    # v = V (cos a e_z - sin a n'): alpha = atan2(-v_n', v_c) = a.
    return (-speed * math.sin(a) * nx, -speed * math.sin(a) * ny, speed * math.cos(a))


def test_single_strip_at_10_deg_in_12_m_s_is_the_hand_calculation():
    af = _variant("xwing-naca0015", strips=1, finite_span=False)
    wings = Wings(af)
    speed = 12.0
    v = _strip_velocity(wings, 3, speed, 10.0)
    wings.forces(*v, 0.0, 0.0, 0.0)
    f = np.array(wings.wing_force[3])
    s = af.params.geometry.chord * af.params.geometry.wing_length
    re = speed * af.params.geometry.chord / 1.4207e-5
    b = wings.lookup.bin_for(re)
    re_bin = math.exp(wings.lookup.log_re_lo + b / wings.lookup.inv_log_step)
    cl, cd, _ = section_polar("naca0015", re_bin).at(10.0)
    q = 0.5 * RHO_AIR * speed**2
    flow = -np.array(v) / speed  # the air's direction relative to the wing
    drag = float(f @ flow)
    lift_vec = f - drag * flow
    assert np.linalg.norm(lift_vec) == pytest.approx(q * s * cl, rel=1e-9)
    assert drag == pytest.approx(q * s * cd, rel=1e-9)
    assert cl == pytest.approx(0.97, abs=0.01)  # Re 2.1e5: the thesis's 0.97
    # Lift perpendicular to the local flow, on the wing's upper side; drag parallel to the flow.
    assert abs(float(lift_vec @ flow)) < 1e-12
    ax, ay, nx, ny, _ = wings.arms[3]
    assert float(lift_vec @ np.array([nx, ny, 0.0])) > 0.0
    # And the hand number itself: 0.5 * 1.225 * 144 * 0.1125 * 0.97 ~= 9.62 N.
    assert np.linalg.norm(lift_vec) == pytest.approx(0.5 * 1.225 * 144 * 0.1125 * 0.97, rel=0.01)


def test_spanwise_flow_is_removed():
    af = _variant("xwing-naca0015", strips=1, finite_span=False)
    wings = Wings(af)
    v = np.array(_strip_velocity(wings, 0, 10.0, 6.0))
    wings.forces(*v, 0.0, 0.0, 0.0)
    f0 = np.array(wings.wing_force[0])
    ax, ay = wings.arms[0][:2]
    wings.forces(*(v + 7.0 * np.array([ax, ay, 0.0])), 0.0, 0.0, 0.0)
    assert np.allclose(np.array(wings.wing_force[0]), f0, rtol=1e-12, atol=1e-12)
    assert abs(np.array(wings.wing_force[0]) @ np.array([ax, ay, 0.0])) < 1e-12


def test_rotation_adds_omega_cross_r():
    """Yaw rate alone: each strip moves tangentially at wz * r, the wing sees alpha = +-90 deg."""
    af = _variant("xwing-naca0015", strips=1, finite_span=False)
    wings = Wings(af)
    wz = 4.0
    wings.forces(0.0, 0.0, 0.0, 0.0, 0.0, wz)
    r = wings.radii[0]
    s = af.params.geometry.chord * af.params.geometry.wing_length
    cd90 = section_polar("naca0015", 1e5).at(90.0)[1]
    for k in range(4):
        assert np.linalg.norm(wings.wing_force[k]) == pytest.approx(0.5 * RHO_AIR * (wz * r) ** 2 * s * cd90,
                                                                    rel=1e-6)
    _, _, _, _, _, mz = wings.forces(0.0, 0.0, 0.0, 0.0, 0.0, wz)
    assert mz == pytest.approx(-4 * r * 0.5 * RHO_AIR * (wz * r) ** 2 * s * cd90, rel=1e-6)  # damping


def _rot_z(v, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-15, 15), st.floats(-15, 15), st.floats(-15, 15),
    st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3),
)
def test_four_fold_symmetry_naca0015(vx, vy, vz, wx, wy, wz):
    af = _variant("xwing-naca0015", strips=4, finite_span=True)
    wings = Wings(af)
    f0 = wings.forces(vx, vy, vz, wx, wy, wz)
    v1 = _rot_z((vx, vy, vz), 90.0)
    w1 = _rot_z((wx, wy, wz), 90.0)
    f1 = wings.forces(*v1, *w1)
    n0, n1 = math.hypot(*f0[:3]), math.hypot(*f1[:3])
    m0, m1 = math.hypot(*f0[3:]), math.hypot(*f1[3:])
    assert n1 == pytest.approx(n0, rel=1e-9, abs=1e-9)
    assert m1 == pytest.approx(m0, rel=1e-9, abs=1e-9)
    # Stronger: the force rotates with the flow.
    assert np.allclose(_rot_z(f0[:3], 90.0), f1[:3], rtol=1e-9, atol=1e-9)


def test_aspect_ratio_of_opposite_wing_pair(naca):
    assert wing_aspect_ratio(naca) == pytest.approx(1.1**2 / (2 * 0.45 * 0.25))


def test_broadside_dash_is_an_air_brake_and_wing_borne_flow_lifts(naca):
    wings = Wings(naca)
    # Sideways dash at 10 m/s, level: the wings are broadside to the flow.
    fx, fy, fz, *_ = wings.forces(10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # Each wing sees the normal half of the dynamic pressure at 90 deg; force along its normal.
    cd90 = section_polar("naca0015", 1e5, aspect_ratio=wing_aspect_ratio(naca)).at(90.0)[1]
    s = 0.45 * 0.25
    expected = 4 * 0.5 * RHO_AIR * (10.0 * math.sqrt(0.5)) ** 2 * s * cd90 * math.sqrt(0.5)
    assert fx == pytest.approx(-expected, rel=1e-6) and abs(fz) < 1e-9 and abs(fy) < 1e-9
    # Pitched 80 deg forward at 12 m/s: thrust axis along the flow, wings at ~7 deg lift up (-x body).
    th = math.radians(80.0)
    fx, fy, fz, *_ = wings.forces(12.0 * math.cos(th), 0.0, 12.0 * math.sin(th), 0.0, 0.0, 0.0)
    world_up = -fx * math.sin(th) + fz * math.cos(th)  # world z of the body force for R_y(80 deg)
    assert world_up > 15.0


@pytest.mark.parametrize("name", ["xwing-naca0015", "xwing-ag25", "quad"])
def test_the_compiled_strip_sums_equal_the_interpreted_code_bit_for_bit(name):
    """numba compiles sim/aero.py's _loads; its forces must be the plain-Python function's, not just close."""
    from sim import aero

    wings = Wings(get_airframe(name))
    assert aero._loads.signatures, "the kernel did not compile"
    rng = np.random.default_rng(7)
    args = (wings._tables, wings._edges, wings._strip_rk, wings._arms, wings._consts)
    for state in rng.normal(0.0, 8.0, (400, 6)).tolist():
        compiled = wings.forces(*state)
        per_wing = wings._per_wing.copy()
        out = np.zeros_like(per_wing)
        interpreted = aero._loads.py_func(*state, *args, out)
        assert compiled == interpreted, state
        assert np.array_equal(per_wing, out), state

