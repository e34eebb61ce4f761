"""Wind at the vehicle: constant, turbulence (first-order Gauss-Markov per axis), discrete 1-cosine gusts.

World frame (ENU), velocities of the air [m/s]. Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim.noise import normal_stream


@dataclass(frozen=True)
class Gust:
    """A 1-cosine gust: the air speeds up by ``peak`` over ``duration`` seconds from ``start``."""

    start: float
    """Start time [s]."""
    duration: float
    """Rise and fall time [s]."""
    peak: tuple[float, float, float]
    """Peak wind added, world frame [m/s]."""
    shape: str = "1-cos"
    """'1-cos' (rises and falls smoothly over duration) or 'step' (on for duration, sharp edges)."""

    def __post_init__(self):
        vals = (self.start, self.duration, *self.peak)
        if not all(math.isfinite(x) for x in vals):
            raise ValueError(f"gust: every number must be finite (got {vals})")
        if not (0.01 <= self.duration <= 3600.0):
            raise ValueError(f"gust.duration must be in [0.01, 3600] s (got {self.duration})")
        if self.shape not in ("1-cos", "step"):
            raise ValueError(f"gust.shape must be '1-cos' or 'step' (got {self.shape!r})")


@dataclass(frozen=True)
class WindParams:
    constant: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Mean wind, world frame [m/s]."""
    turbulence: float = 0.0
    """Standard deviation of each turbulence component [m/s]."""
    turbulence_time: float = 1.0
    """Correlation time of the turbulence [s]."""
    gusts: tuple[Gust, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if not all(math.isfinite(x) for x in self.constant) or any(abs(x) > 40.0 for x in self.constant):
            raise ValueError(f"wind.constant: each component must be finite, |w| <= 40 m/s (got {self.constant})")
        if not (0.0 <= self.turbulence <= 10.0):
            raise ValueError(f"wind.turbulence must be in [0, 10] m/s (got {self.turbulence})")
        if not (0.01 <= self.turbulence_time <= 100.0):
            raise ValueError(f"wind.turbulence_time must be in [0.01, 100] s (got {self.turbulence_time})")


class Wind:
    def __init__(self, params: WindParams, seed: int = 0):
        self.params = params
        self.normal = normal_stream(seed)
        self.turb = [0.0, 0.0, 0.0]
        self._gm_dt = -1.0
        self._gm = (0.0, 0.0)
        """Gauss-Markov step factors (dt / tau, sigma sqrt(2 dt / tau)) for the step ``_gm_dt``."""
        self.gusts: list[Gust] = list(params.gusts)
        self.constant = tuple(params.constant)
        self.steady = not self.gusts and params.turbulence <= 0.0
        """True while the wind is the constant alone (per-step code skips :meth:`sample`)."""

    def add_gust(self, gust: Gust) -> None:
        self.gusts.append(gust)
        self.steady = False

    def set_constant(self, wind: tuple[float, float, float]) -> None:
        if len(wind) != 3 or not all(math.isfinite(x) and abs(x) <= 40.0 for x in wind):
            raise ValueError(f"wind.constant: three finite components within 40 m/s (got {wind!r})")
        self.constant = tuple(float(x) for x in wind)

    def sample(self, t: float, dt: float) -> tuple[float, float, float]:
        """Advance the turbulence by ``dt`` and return the wind at time ``t`` [m/s]."""
        wx, wy, wz = self.constant
        sigma = self.params.turbulence
        if sigma > 0.0:
            if dt != self._gm_dt:
                tau = self.params.turbulence_time
                a = dt / tau
                self._gm_dt = dt
                self._gm = (a, sigma * math.sqrt(2.0 * a))
            a, b = self._gm
            g = self.normal
            tb = self.turb
            tx, ty, tz = tb
            tx += -a * tx + b * g()
            ty += -a * ty + b * g()
            tz += -a * tz + b * g()
            tb[0], tb[1], tb[2] = tx, ty, tz
            wx += tx
            wy += ty
            wz += tz
        for gust in self.gusts:
            s = t - gust.start
            if 0.0 <= s <= gust.duration:
                k = 1.0 if gust.shape == "step" else 0.5 * (1.0 - math.cos(2.0 * math.pi * s / gust.duration))
                wx += k * gust.peak[0]
                wy += k * gust.peak[1]
                wz += k * gust.peak[2]
        return wx, wy, wz
