"""Minimum-derivative splines with fixed segment times as one banded linear system, its exact time
gradient, and time allocation.

Minimising the integral of the k-th derivative squared (k = 4: snap, k = 3: jerk) through fixed waypoints
gives, on each segment, a polynomial of degree 2k - 1 whose derivatives 1..2k-2 are continuous at interior
waypoints (the Euler-Lagrange conditions; only the (2k-1)-th jumps). With derivatives 1..k-1 given at both
ends (at rest unless told otherwise), those conditions are exactly 2kN linear equations in the 2kN
coefficients: no quadratic programme is needed, and ordering the equations segment by segment makes the
matrix banded (bandwidth ~3k), so the solve is linear in the number of waypoints.

A velocity (or acceleration) fixed at an interior waypoint replaces the continuity of derivative 2k-2
(or 2k-3): the multiplier of the new constraint is exactly the jump that derivative may then take.

The time gradient of the optimal cost J*(T) comes from the adjoint: with A(T) a = b in absolute-time
coefficients, dJ*/dT_i = snap_i(T_i)^2 - lambda^T (dA/dT_i) a with A^T lambda = dJ/da, which is one more
banded solve with the transposed matrix. Time allocation minimises J*(T) + rho sum T over the segment
times with that gradient, then scales all times together so the binding speed or acceleration limit is
met exactly (J* is homogeneous of degree 1 - 2k in T, so the scale does not change the optimal shares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_banded
from scipy.optimize import minimize

from flight.traj.poly import Piecewise, derivative_table


class PlanError(ValueError):
    """A planning request that cannot be met; the message names the waypoint or field."""


@dataclass(frozen=True)
class Constraints:
    """Boundary and interior derivative constraints for :func:`solve`.

    ``start``/``end``: (k-1, D) derivatives 1..k-1 at the ends (None: all zero, at rest; NaN entries: zero).
    ``fixed``: {waypoint index: {derivative order: (D,) value}} for interior waypoints, orders 1..k-2.
    """

    start: np.ndarray | None = None
    end: np.ndarray | None = None
    fixed: dict[int, dict[int, np.ndarray]] | None = None


class _System:
    """The banded system for given durations and constraints (shared by the axes), built with numpy."""

    def __init__(self, k: int, durations: np.ndarray, cons: Constraints, axes: int):
        N = durations.shape[0]
        m = 2 * k
        self.k, self.N, self.m, self.D = k, N, m, axes
        self.T = durations
        self.F = derivative_table(m, 2 * k - 1)
        n_rows = m * N
        self.fixed = cons.fixed or {}
        self.base = (k - 1) + m * np.arange(N)
        # Per row: the segment whose END it evaluates (-1: none), the derivative there, and the factor that
        # turns the absolute-time equation into the normalised one.
        self.row_seg = np.full(n_rows, -1)
        self.row_der = np.full(n_rows, -1)
        self.row_scale = np.ones(n_rows)
        # The matrix entries (row, column, value), block by block.
        R, C, V = [], [], []
        self._add_start(R, C, V)
        self._add_positions(R, C, V)
        self.fixed_rows: list[tuple[int, int, int]] = []
        """(row, waypoint, derivative order) of each fixed interior derivative."""
        if N > 1:
            self._add_junctions(R, C, V)
            self._add_fixed(R, C, V)
        self._add_end(R, C, V)
        self._assemble_band(R, C, V)

    def _add_start(self, R: list, C: list, V: list) -> None:
        """Start: d! c_{0,d} = given_d T_0^d, rows 0..k-2."""
        dk = np.arange(1, self.k)
        R.append(dk - 1)
        C.append(dk)
        V.append(np.array([math.factorial(d) for d in dk], float))
        self.row_scale[dk - 1] = self.T[0] ** dk

    def _add_positions(self, R: list, C: list, V: list) -> None:
        """Positions at each segment's start and end."""
        m, N, base = self.m, self.N, self.base
        j = np.arange(m)
        idx = np.arange(N)
        R.append(base)
        C.append(m * idx)
        V.append(np.ones(N))
        R.append(np.repeat(base + 1, m))
        C.append((m * idx[:, None] + j[None, :]).ravel())
        V.append(np.ones(N * m))
        self.row_seg[base + 1] = idx
        self.row_der[base + 1] = 0

    def _add_junctions(self, R: list, C: list, V: list) -> None:
        """Junctions i | i + 1, derivatives d = 1..2k-2 at rows base_i + 1 + d (N > 1), but those a fixed
        derivative replaces."""
        k, m, N, base, durations = self.k, self.m, self.N, self.base, self.T
        j = np.arange(m)
        ii = np.arange(N)[:-1]
        d = np.arange(1, 2 * k - 1)
        keep = np.ones((N - 1, d.shape[0]), bool)
        for w, orders in self.fixed.items():
            for q in orders:
                keep[w - 1, (2 * k - 1 - q) - 1] = False
        r = base[ii][:, None] + 1 + d[None, :]  # (N-1, 2k-2)
        ratio = (durations[ii][:, None] / durations[ii + 1][:, None]) ** d[None, :]
        kr = r[keep]
        ki = np.broadcast_to(ii[:, None], r.shape)[keep]
        kd = np.broadcast_to(d[None, :], r.shape)[keep]
        R.append(np.repeat(kr, m))
        C.append((m * ki[:, None] + j[None, :]).ravel())
        V.append(self.F[kd].ravel())
        R.append(kr)
        C.append(m * (ki + 1) + kd)
        V.append(-np.array([math.factorial(x) for x in range(2 * k - 1)], float)[kd] * ratio[keep])
        self.row_seg[kr] = ki
        self.row_der[kr] = kd
        self.row_scale[kr] = durations[ki] ** kd

    def _add_fixed(self, R: list, C: list, V: list) -> None:
        """Fixed derivatives at interior waypoints replace the continuity of order 2k-1-q."""
        k, m, base, durations = self.k, self.m, self.base, self.T
        j = np.arange(m)
        for w, orders in self.fixed.items():
            for q in orders:
                rr = base[w - 1] + 1 + (2 * k - 1 - q)
                R.append(np.full(m, rr))
                C.append(m * (w - 1) + j)
                V.append(self.F[q])
                self.row_seg[rr], self.row_der[rr] = w - 1, q
                self.row_scale[rr] = durations[w - 1] ** q
                self.fixed_rows.append((rr, w, q))

    def _add_end(self, R: list, C: list, V: list) -> None:
        """End conditions on the last segment, rows base_{N-1} + 1 + d."""
        k, m, N = self.k, self.m, self.N
        j = np.arange(m)
        dk = np.arange(1, k)
        re_ = self.base[N - 1] + 1 + dk
        R.append(np.repeat(re_, m))
        C.append(np.tile(m * (N - 1) + j, k - 1))
        V.append(self.F[dk].ravel())
        self.row_seg[re_] = N - 1
        self.row_der[re_] = dk
        self.row_scale[re_] = self.T[N - 1] ** dk
        self.end_rows = re_

    def _assemble_band(self, R: list, C: list, V: list) -> None:
        """The entries as arrays and the banded (LAPACK) form of the matrix."""
        R = np.concatenate(R).astype(int)
        C = np.concatenate(C).astype(int)
        V = np.concatenate(V).astype(float)
        self.R, self.C, self.V = R, C, V
        self.l = int(np.max(R - C))
        self.u = int(np.max(C - R))
        ab = np.zeros((self.l + self.u + 1, self.m * self.N))
        ab[self.u + R - C, C] = V
        self.ab = ab

    def rhs(self, points: np.ndarray, cons: Constraints) -> np.ndarray:
        k, D = self.k, self.D
        b = np.zeros((self.m * self.N, D))
        b[self.base] = points[:-1]
        b[self.base + 1] = points[1:]
        if cons.start is not None:
            b[: k - 1] = np.nan_to_num(cons.start) * self.row_scale[: k - 1, None]
        if cons.end is not None:
            b[self.end_rows] = np.nan_to_num(cons.end) * self.row_scale[self.end_rows, None]
        for rr, w, q in self.fixed_rows:
            b[rr] = np.asarray(self.fixed[w][q], float) * self.row_scale[rr]
        return b

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = solve_banded((self.l, self.u), self.ab, b, check_finite=False)
        return x.reshape(self.N, self.m, self.D)

    def solve_transposed(self, g: np.ndarray) -> np.ndarray:
        abT = np.zeros((self.l + self.u + 1, self.m * self.N))
        abT[self.l + self.C - self.R, self.R] = self.V
        return solve_banded((self.u, self.l), abT, g, check_finite=False)


def _hessian(k: int) -> np.ndarray:
    """H with c^T H c = integral over tau in [0, 1] of (d^k p / d tau^k)^2, for 2k coefficients."""
    m = 2 * k
    F = derivative_table(m, k)[k]
    H = np.zeros((m, m))
    for a in range(k, m):
        for b in range(k, m):
            H[a, b] = F[a] * F[b] / (a + b - 2 * k + 1)
    return H


def _validate(points: np.ndarray, durations: np.ndarray, k: int) -> None:
    if points.ndim != 2 or points.shape[0] < 2:
        raise PlanError(f"need at least two waypoints (got {points.shape[0] if points.ndim == 2 else 0})")
    if durations.shape != (points.shape[0] - 1,):
        raise PlanError(f"need {points.shape[0] - 1} segment durations (got {durations.shape[0]})")
    if not np.all(np.isfinite(points)):
        bad = int(np.argwhere(~np.isfinite(points))[0][0])
        raise PlanError(f"waypoint {bad}: position must be finite")
    for i, T in enumerate(durations):
        if not (math.isfinite(T) and T > 0.0):
            raise PlanError(f"segment {i} (waypoint {i} to {i + 1}): duration must be finite and > 0 (got {T})")
    if k < 2:
        raise PlanError("k must be >= 2")


def solve(points, durations, k: int = 4, constraints: Constraints | None = None) -> Piecewise:
    """The minimum-k-th-derivative spline through ``points`` (M, D) with segment ``durations`` (M - 1,)."""
    points = np.asarray(points, float)
    durations = np.asarray(durations, float)
    _validate(points, durations, k)
    cons = constraints or Constraints()
    sys_ = _System(k, durations, cons, points.shape[1])
    return Piecewise(durations, sys_.solve(sys_.rhs(points, cons)))


def cost(p: Piecewise, k: int = 4) -> float:
    """Integral of the squared k-th derivative, summed over the axes."""
    H = _hessian(k)
    T = p.durations
    return float(np.sum(np.einsum("nja,jl,nla->n", p.coeffs, H, p.coeffs) / T ** (2 * k - 1)))


def cost_and_gradient(points, durations, k: int = 4, constraints: Constraints | None = None):
    """J*(T) and dJ*/dT (N,) of the optimal spline, by the adjoint of the banded system."""
    points = np.asarray(points, float)
    T = np.asarray(durations, float)
    cons = constraints or Constraints()
    s = _System(k, T, cons, points.shape[1])
    c = s.solve(s.rhs(points, cons))  # (N, m, D)
    H = _hessian(k)
    p = 2 * k - 1
    Hc = np.einsum("jl,nla->nja", H, c)
    J = float(np.sum(np.einsum("nja,nja->n", c, Hc) / T**p))
    g_c = (2.0 * Hc / T[:, None, None] ** p).reshape(s.m * s.N, s.D)
    lam = s.solve_transposed(g_c) * s.row_scale[:, None]  # absolute-time multipliers
    F = s.F
    # Explicit term: the k-th derivative at each segment's end, squared (absolute time).
    snap_end = np.einsum("j,nja->na", F[k], c) / T[:, None] ** k
    grad = np.sum(snap_end**2, axis=1)
    # Constraint term: rows that evaluate derivative d at segment i's end change by p_i^(d+1)(T_i).
    rows = np.nonzero(s.row_seg >= 0)[0]
    seg = s.row_seg[rows]
    der = s.row_der[rows]
    dnext = np.einsum("rj,rja->ra", F[der + 1], c[seg]) / T[seg][:, None] ** (der + 1)[:, None]
    np.add.at(grad, seg, -np.sum(lam[rows] * dnext, axis=1))
    return J, grad


def peak_speed_accel(p: Piecewise, samples_per_segment: int = 48) -> tuple[float, float]:
    """Peak speed [m/s] and acceleration (gravity excluded) [m/s^2] over densely sampled times."""
    t = (p.starts[:-1, None] + p.durations[:, None] * np.linspace(0, 1, samples_per_segment)[None, :]).ravel()
    s = p.sample(t, 2)
    return float(np.max(np.linalg.norm(s[1], axis=1))), float(np.max(np.linalg.norm(s[2], axis=1)))


def initial_times(points: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """Segment times from a trapezoidal speed profile per segment: a good starting point."""
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    d_ramp = v_max * v_max / a_max
    t = np.where(d > d_ramp, d / v_max + v_max / a_max, 2.0 * np.sqrt(np.maximum(d, 1e-9) / a_max))
    return np.maximum(t, 1e-3)


@dataclass(frozen=True)
class Allocation:
    durations: np.ndarray
    iterations: int
    cost_initial: float
    cost_final: float
    """Snap cost of the initial and optimised shares at the same total time."""
    scale: float
    """Factor the optimised times were stretched by to meet the limits."""


def allocate(points, v_max: float, a_max: float, k: int = 4, constraints: Constraints | None = None,
             rho: float = 1.0, max_iter: int = 200) -> Allocation:
    """Segment times minimising snap cost plus rho x total time, then scaled to meet v_max and a_max."""
    points = np.asarray(points, float)
    for name, v in (("v_max", v_max), ("a_max", a_max)):
        if not (math.isfinite(v) and v > 0.0):
            raise PlanError(f"{name} must be finite and > 0 (got {v})")
    T0 = initial_times(points, v_max, a_max)
    _validate(points, T0, k)
    cons = constraints or Constraints()
    J0, _ = cost_and_gradient(points, T0, k, cons)
    scale_j = J0 if J0 > 0 else 1.0
    total0 = float(np.sum(T0))
    # Penalty weight so that the initial guess is near the optimum of J + rho' sum T in scale.
    rho_n = rho * (2 * k - 1) * J0 / total0 / scale_j if J0 > 0 else rho

    def f(s):
        T = np.exp(s)
        J, g = cost_and_gradient(points, T, k, cons)
        return J / scale_j + rho_n * np.sum(T), (g / scale_j + rho_n) * T

    res = minimize(f, np.log(T0), jac=True, method="L-BFGS-B",
                   bounds=[(math.log(1e-3), math.log(1e4))] * len(T0), options={"maxiter": max_iter})
    T = np.exp(res.x)
    # Compare shares at equal total time.
    T_cmp = T * total0 / np.sum(T)
    J1, _ = cost_and_gradient(points, T_cmp, k, cons)
    # Scale to the limits: speed scales as 1/alpha, acceleration as 1/alpha^2 (exactly, at rest ends).
    scale = 1.0
    for _ in range(3):
        p = solve(points, T * scale, k, cons)
        v_peak, a_peak = peak_speed_accel(p)
        alpha = max(v_peak / v_max, math.sqrt(a_peak / a_max))
        if abs(alpha - 1.0) < 1e-3:
            break
        scale *= alpha
    return Allocation(T * scale, int(res.nit), J0, J1, scale)
