"""Piecewise polynomials in normalised segment time, and sampling of the flat outputs.

Segment i runs for ``durations[i]`` seconds; on it p(t) = sum_j c[i, j] tau^j with tau = (t - t_i) / T_i in
[0, 1]. Normalised time keeps the coefficients the size of the motion (metres), whatever the durations, so
the solver's matrices stay well conditioned and the JSON stays readable.

Two samplers: :meth:`Piecewise.sample` (numpy, many times at once, for plots and checks) and
:meth:`Piecewise.eval_scalar` (plain floats, Horner, for the control loop).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np


def derivative_table(m: int, orders: int) -> np.ndarray:
    """F[d, j] = j! / (j - d)!: the factor of c_j tau^(j - d) in the d-th derivative (0 for j < d)."""
    F = np.zeros((orders + 1, m))
    for d in range(orders + 1):
        for j in range(d, m):
            F[d, j] = math.factorial(j) / math.factorial(j - d)
    return F


@dataclass(frozen=True)
class Piecewise:
    """``coeffs`` shape (N, m, D): N segments, m = order + 1 coefficients, D axes; ``durations`` shape (N,)."""

    durations: np.ndarray
    coeffs: np.ndarray

    def __post_init__(self):
        d = np.asarray(self.durations, float)
        c = np.asarray(self.coeffs, float)
        if d.ndim != 1 or c.ndim != 3 or c.shape[0] != d.shape[0] or d.shape[0] < 1:
            raise ValueError(f"piecewise: durations (N,) and coeffs (N, m, D) disagree: {d.shape} vs {c.shape}")
        if not (np.all(np.isfinite(d)) and np.all(d > 0)):
            raise ValueError("piecewise: every segment duration must be finite and > 0")
        if not np.all(np.isfinite(c)):
            raise ValueError("piecewise: coefficients must be finite")
        object.__setattr__(self, "durations", d)
        object.__setattr__(self, "coeffs", c)
        object.__setattr__(self, "_starts", np.concatenate([[0.0], np.cumsum(d)]))
        object.__setattr__(self, "_starts_list", self._starts.tolist())
        object.__setattr__(self, "_t_list", d.tolist())
        object.__setattr__(self, "_cache", {})

    @property
    def duration(self) -> float:
        return float(self._starts[-1])

    @property
    def segments(self) -> int:
        return int(self.durations.shape[0])

    @property
    def order(self) -> int:
        return int(self.coeffs.shape[1]) - 1

    @property
    def axes(self) -> int:
        return int(self.coeffs.shape[2])

    @property
    def starts(self) -> np.ndarray:
        """Start time of each segment and the end time, shape (N + 1,)."""
        return self._starts

    def segment_index(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, self.segments - 1)

    def sample(self, t, derivatives: int = 0) -> np.ndarray:
        """Values at times t (clamped to [0, duration]): shape (derivatives + 1, len(t), D)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        i = self.segment_index(t)
        T = self.durations[i]
        tau = (t - self._starts[i]) / T
        m = self.coeffs.shape[1]
        F = derivative_table(m, derivatives)
        powers = tau[:, None] ** np.arange(m)[None, :]  # (n, m)
        out = np.empty((derivatives + 1, t.shape[0], self.axes))
        c = self.coeffs[i]  # (n, m, D)
        for d in range(derivatives + 1):
            shifted = np.zeros_like(powers)
            shifted[:, d:] = powers[:, : m - d]
            out[d] = np.einsum("nj,nj,njk->nk", shifted, np.broadcast_to(F[d], shifted.shape), c) / T[:, None] ** d
        return out

    def _scalar_matrix(self, i: int, derivatives: int) -> np.ndarray:
        """Per segment: rows (d, axis), columns powers of tau, so that M @ tau^0..m-1 gives every value."""
        key = (i, derivatives)
        cache = self._cache
        M = cache.get(key)
        if M is None:
            m, D = self.coeffs.shape[1], self.coeffs.shape[2]
            F = derivative_table(m, derivatives)
            T = self.durations[i]
            M = np.zeros(((derivatives + 1) * D, m))
            for d in range(derivatives + 1):
                for j in range(d, m):
                    M[d * D:(d + 1) * D, j - d] = F[d, j] * self.coeffs[i, j, :] / T**d
            if len(cache) > 4096:
                cache.clear()
            cache[key] = M
        return M

    def _locate(self, t: float) -> tuple[int, float]:
        """Segment index and normalised time of ``t`` (clamped to the trajectory)."""
        starts = self._starts_list
        if t <= 0.0:
            return 0, 0.0
        if t >= starts[-1]:
            return len(self._t_list) - 1, 1.0
        i = bisect_right(starts, t) - 1
        return i, (t - starts[i]) / self._t_list[i]

    def eval_flat(self, t: float, derivatives: int) -> list[float]:
        """Like :meth:`eval_scalar` but one flat list, derivative-major: [d0 axes..., d1 axes..., ...]."""
        i, tau = self._locate(t)
        M = self._cache.get((i, derivatives))
        if M is None:
            M = self._scalar_matrix(i, derivatives)
        t2 = tau * tau
        t4 = t2 * t2
        m = M.shape[1]
        pw = (1.0, tau, t2, t2 * tau, t4, t4 * tau, t4 * t2, t4 * t2 * tau)
        if m != 8:
            pw = tuple(tau**j for j in range(m))
        return M.dot(np.array(pw)).tolist()  # ndarray.dot: half the call overhead of the @ operator here

    def eval_scalar(self, t: float, derivatives: int) -> list[list[float]]:
        """Plain-float sample at one time (clamped): out[d][axis] for d = 0..derivatives."""
        vals = self.eval_flat(t, derivatives)
        D = self.coeffs.shape[2]
        return [vals[d * D:(d + 1) * D] for d in range(derivatives + 1)]

    def boundary_jumps(self, derivatives: int) -> np.ndarray:
        """Jump of each derivative 0..derivatives at each interior knot, shape (N - 1, derivatives + 1, D)."""
        F = derivative_table(self.coeffs.shape[1], derivatives)
        T = self.durations
        end = np.einsum("dj,njk->ndk", F, self.coeffs) / T[:, None, None] ** np.arange(derivatives + 1)[None, :, None]
        start = np.stack([math.factorial(d) * self.coeffs[:, d, :] for d in range(derivatives + 1)], axis=1)
        start = start / T[:, None, None] ** np.arange(derivatives + 1)[None, :, None]
        return start[1:] - end[:-1]
