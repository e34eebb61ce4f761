"""Minimum snap: agreement with an independent QP, continuity, waypoints, time gradient, allocation."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial
from scipy.linalg import solve as dense_solve

from flight.traj import minsnap
from flight.traj.minsnap import Constraints, PlanError


def qp_reference(points, durations, fixed_velocity=None):
    """Independent minimum-snap QP: 7th-order monomials in absolute segment time, only C3 imposed.

    Minimises sum integral snap^2 subject to the waypoints, rest at both ends (v = a = j = 0), and
    continuity of derivatives 1..3 at interior waypoints, by the dense KKT system. The optimum must come
    out C6 on its own if the banded solver's optimality conditions are right.
    """
    N = len(durations)
    m = 8
    n = N * m

    def row(i, t, d):
        r = np.zeros(n)
        for j in range(m):
            c = np.zeros(m)
            c[j] = 1.0
            r[i * m + j] = Polynomial(c).deriv(d)(t) if d else Polynomial(c)(t)
        return r

    A, b = [], []
    for i, T in enumerate(durations):
        A.append(row(i, 0.0, 0))
        b.append(points[i])
        A.append(row(i, T, 0))
        b.append(points[i + 1])
    for d in (1, 2, 3):
        A.append(row(0, 0.0, d))
        b.append(0.0)
        A.append(row(N - 1, durations[-1], d))
        b.append(0.0)
    for i in range(N - 1):
        for d in (1, 2, 3):
            A.append(row(i, durations[i], d) - row(i + 1, 0.0, d))
            b.append(0.0)
        if fixed_velocity is not None and (i + 1) in fixed_velocity:
            A.append(row(i, durations[i], 1))
            b.append(fixed_velocity[i + 1])
    A = np.array(A)
    b = np.array(b)
    Q = np.zeros((n, n))
    for i, T in enumerate(durations):
        for j in range(m):
            for k in range(m):
                pj = Polynomial(np.eye(m)[j]).deriv(4)
                pk = Polynomial(np.eye(m)[k]).deriv(4)
                Q[i * m + j, i * m + k] = (pj * pk).integ()(T)
    K = np.block([[2 * Q, A.T], [A, np.zeros((len(b), len(b)))]])
    sol = dense_solve(K, np.concatenate([np.zeros(n), b]))
    return sol[:n].reshape(N, m)


def _absolute_to_samples(coef, durations, t):
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(durations) - 1)
    return np.array([Polynomial(coef[k])(tt - starts[k]) for k, tt in zip(i, t, strict=True)])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fixed_times_agree_with_an_independent_qp(seed):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(7, 3)) * 2.0
    durations = rng.uniform(0.6, 1.8, size=6)
    p = minsnap.solve(points, durations)
    t = np.linspace(0, durations.sum(), 301)
    ours = p.sample(t, 0)[0]
    scale = np.max(np.abs(ours))
    for axis in range(3):
        ref = _absolute_to_samples(qp_reference(points[:, axis], durations), durations, t)
        assert np.max(np.abs(ours[:, axis] - ref)) / scale < 1e-8
    # And the optimal costs agree.
    J_ref = 0.0
    for axis in range(3):
        c = qp_reference(points[:, axis], durations)
        J_ref += sum((Polynomial(ci).deriv(4) ** 2).integ()(T) for ci, T in zip(c, durations, strict=True))
    assert minsnap.cost(p) == pytest.approx(J_ref, rel=1e-8)


def test_interior_velocity_constraint_agrees_with_the_qp():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(5, 1))
    durations = np.array([1.0, 1.3, 0.8, 1.1])
    p = minsnap.solve(points, durations, constraints=Constraints(fixed={2: {1: np.array([0.7])}}))
    ref = qp_reference(points[:, 0], durations, fixed_velocity={2: 0.7})
    t = np.linspace(0, durations.sum(), 201)
    assert np.max(np.abs(p.sample(t, 0)[0][:, 0] - _absolute_to_samples(ref, durations, t))) < 1e-8
    assert p.sample([durations[:2].sum()], 1)[1][0, 0] == pytest.approx(0.7, abs=1e-10)


def _check_spline(p, points):
    at_knots = p.sample(p.starts, 0)[0]
    assert np.max(np.abs(at_knots - points)) <= 1e-8 * max(1.0, np.max(np.abs(points)))
    if p.segments < 2:
        return
    jumps = p.boundary_jumps(6)  # (N-1, 7, D)
    ends = np.abs(p.sample(p.starts[1:-1], 6))  # magnitude of each derivative at the knots
    for d in range(1, 7):
        scale = max(np.max(ends[d]), 1e-12)
        assert np.max(np.abs(jumps[:, d, :])) / scale <= 1e-8, f"derivative {d} jumps"


def test_passes_every_waypoint_and_is_c6():
    rng = np.random.default_rng(3)
    points = np.cumsum(rng.normal(size=(40, 3)), axis=0)
    durations = rng.uniform(0.3, 3.0, size=39)
    p = minsnap.solve(points, durations)
    _check_spline(p, points)
    s = p.sample([0.0, p.duration], 3)
    assert np.max(np.abs(s[1:])) < 1e-9  # at rest at both ends: v = a = j = 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(2, 25), st.integers(0, 10_000), st.floats(0.2, 5.0))
def test_property_random_waypoints_finite_continuous(n, seed, spread):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3)) * spread
    durations = rng.uniform(0.2, 4.0, size=n - 1)
    p = minsnap.solve(points, durations)
    assert np.all(np.isfinite(p.coeffs))
    _check_spline(p, points)


def test_time_gradient_matches_finite_differences():
    rng = np.random.default_rng(7)
    points = rng.normal(size=(6, 3)) * 3
    T = rng.uniform(0.5, 2.0, size=5)
    cons = Constraints(start=np.array([[0.5, 0, 0], [0, 0, 0], [0, 0, 0]]), fixed={3: {1: np.array([1.0, 0, 0])}})
    for c in (None, cons):
        J, g = minsnap.cost_and_gradient(points, T, constraints=c)
        num = []
        for i in range(5):
            h = 1e-6 * T[i]
            tp, tm = T.copy(), T.copy()
            tp[i] += h
            tm[i] -= h
            num.append((minsnap.cost_and_gradient(points, tp, constraints=c)[0]
                        - minsnap.cost_and_gradient(points, tm, constraints=c)[0]) / (2 * h))
        assert np.allclose(g, num, rtol=1e-5)
        assert J == pytest.approx(minsnap.cost(minsnap.solve(points, T, constraints=c)), rel=1e-12)


def test_allocation_respects_limits_and_lowers_the_cost():
    rng = np.random.default_rng(11)
    points = np.cumsum(rng.normal(size=(30, 3)) * 2.0, axis=0)
    alloc = minsnap.allocate(points, v_max=3.0, a_max=4.0)
    p = minsnap.solve(points, alloc.durations)
    v, a = minsnap.peak_speed_accel(p, 200)
    assert v <= 3.0 * 1.005 and a <= 4.0 * 1.005
    assert max(v / 3.0, a / 4.0) > 0.99  # one limit binds: no time wasted
    assert alloc.cost_final < alloc.cost_initial  # the optimiser improved the shares


def test_bad_inputs_name_the_problem():
    with pytest.raises(PlanError, match="at least two waypoints"):
        minsnap.solve(np.zeros((1, 3)), np.zeros(0))
    with pytest.raises(PlanError, match=r"segment 1 \(waypoint 1 to 2\): duration must be finite and > 0"):
        minsnap.solve(np.arange(9.0).reshape(3, 3), np.array([1.0, 0.0]))
    with pytest.raises(PlanError, match="waypoint 2: position must be finite"):
        minsnap.solve(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0]]), np.ones(2))
    with pytest.raises(PlanError, match="v_max must be finite and > 0"):
        minsnap.allocate(np.eye(3), v_max=-1.0, a_max=2.0)
    assert math.isfinite(minsnap.cost(minsnap.solve(np.eye(3), np.ones(2))))
