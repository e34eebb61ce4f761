"""Strip-model wing aerodynamics: hand calculations, flow geometry, symmetry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.airframe import NU_AIR, RHO_AIR, derive, get_airframe, load_airframe
from sim.aero import Wings, pair_interference, wing_aspect_ratio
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
    re = speed * af.params.geometry.chord / NU_AIR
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
    assert np.linalg.norm(lift_vec) == pytest.approx(0.5 * 1.17 * 144 * 0.1125 * 0.97, rel=0.01)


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
    assert world_up == pytest.approx(14.8, abs=0.1)  # docs/aerodynamics.md: 14.8 N at the hall's 1.17 kg/m^3
    # Lift scales with the density (the Reynolds number barely moves the polar here).
    dense = Wings(naca, air_density=1.225)
    fx, fy, fz, *_ = dense.forces(12.0 * math.cos(th), 0.0, 12.0 * math.sin(th), 0.0, 0.0, 0.0)
    assert (-fx * math.sin(th) + fz * math.cos(th)) / world_up == pytest.approx(1.225 / 1.17, rel=0.01)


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



def _trefftz_vortex_lattice(dihedral_deg: float, n: int = 256) -> float:
    """Induced drag of two crossing elliptically loaded lines over the two alone, by discrete point vortices
    in the Trefftz plane (an independent method: no complex potential, no quadrature rule)."""
    g = math.radians(dihedral_deg)
    edges = np.cos(np.linspace(math.pi, 0.0, n + 1))
    mids = 0.5 * (edges[1:] + edges[:-1])
    circ = np.sqrt(1.0 - mids**2)
    shed = np.concatenate([[0.0], circ]) - np.concatenate([circ, [0.0]])
    lines = []
    for sign in (1.0, -1.0):
        d = np.array([math.cos(g), sign * math.sin(g)])
        lines.append((np.outer(edges, d), np.outer(mids, d), np.array([-d[1], d[0]])))

    def drag(on, by):
        r = lines[on][1][:, None, :] - lines[by][0][None, :, :]
        r2 = (r**2).sum(-1)
        u = (-r[..., 1] / r2 * shed).sum(1) / (2 * math.pi)
        v = (r[..., 0] / r2 * shed).sum(1) / (2 * math.pi)
        w_n = u * lines[on][2][0] + v * lines[on][2][1]
        return -(w_n * circ * np.diff(edges)).sum()

    return (drag(0, 0) + drag(0, 1)) / drag(0, 0)


def test_pair_interference_is_the_trefftz_plane_calculation():
    # +-45 deg: the lines are perpendicular and one's normalwash on the other cancels by symmetry.
    assert pair_interference(45.0) == pytest.approx(1.0, abs=1e-12)
    # +-20 deg (the AG25): the review's Trefftz-plane figures, 0.766 of a planar wing's induced drag against
    # 0.566 for two independent lifting lines.
    assert pair_interference(20.0) == pytest.approx(0.766 / 0.566, rel=2e-3)
    for deg in (10.0, 20.0, 30.0, 60.0):
        assert pair_interference(deg) == pytest.approx(_trefftz_vortex_lattice(deg), rel=3e-3)
    # Merging pairs: the induced drag of one wing carrying both pairs' lift, twice the pairs' own.
    assert 1.7 < pair_interference(5.0) < 2.0
    with pytest.raises(ValueError, match="dihedral"):
        pair_interference(90.0)


def test_interference_lowers_the_lift_slope_and_raises_the_induced_drag_of_the_ag25_only():
    naca, ag = get_airframe("xwing-naca0015"), get_airframe("xwing-ag25")
    assert Wings(naca).interference == pytest.approx(1.0, abs=1e-12)
    off = derive(load_airframe("xwing-ag25").model_copy(
        update={"wing": load_airframe("xwing-ag25").wing.model_copy(update={"interference": False})}))
    with_it, without = Wings(ag), Wings(off)
    assert with_it.interference == pytest.approx(1.3525, abs=1e-3)
    # The lookup's table at alpha 6 deg (attached flow): less lift, more drag, the induced part 35 % larger.
    i = int(round((math.radians(6.0) + math.pi) * with_it.lookup.inv_step))
    b = with_it.lookup.bins // 2
    cl_w, cd_w = with_it.lookup.tables[b, i, 0], with_it.lookup.tables[b, i, 2]
    cl_o, cd_o = without.lookup.tables[b, i, 0], without.lookup.tables[b, i, 2]
    assert cl_w < 0.95 * cl_o
    assert cd_w > cd_o
