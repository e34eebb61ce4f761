"""Control allocation (thesis 6.16-6.18) with a prioritised saturation handler.

``allocate`` is one pure function: the requested (f_T, tau_x, tau_y, tau_z), the inverse allocation
matrix and the motor bounds in; motor thrusts and a status out. Unsaturated, it is exactly G^-1 mu.
Saturated, priorities are (1) roll and pitch, (2) collective thrust, (3) yaw, and every thrust stays in
[f_min, f_max]:
1. split u = G^-1 mu into the collective part (equal thrusts), the roll/pitch part and the yaw part;
2. if the roll/pitch spread alone exceeds f_max - f_min, scale it down to fit (roll/pitch reduced);
3. shift the collective to the value nearest the request that keeps collective + roll/pitch in bounds;
4. add the largest share k in [0, 1] of the yaw part that stays in bounds.
"""

from __future__ import annotations

from typing import NamedTuple


class AllocationResult(NamedTuple):
    thrust: tuple[float, float, float, float]
    """Motor thrusts 1..4 [N]."""
    saturated: tuple[bool, bool, bool, bool]
    """Motor at a bound."""
    rp_scale: float
    """Share of the requested roll/pitch torque delivered (1: all)."""
    thrust_delivered: float
    """Collective thrust along z delivered [N]."""
    yaw_scale: float
    """Share of the requested yaw torque delivered."""


def allocate(mu, ginv, f_min: float, f_max: float, cos_tilt: float) -> AllocationResult:
    """mu = (f_T, tau_x, tau_y, tau_z) [N, N m]; ginv: 4x4 rows (motor) x cols (mu component)."""
    fT, tx, ty, tz = mu
    g0, g1, g2, g3 = ginv
    # Parts: collective (equal thrusts), roll/pitch, yaw.
    c = fT * g0[0]  # the collective column is uniform: every motor gets the same
    rp = (g0[1] * tx + g0[2] * ty, g1[1] * tx + g1[2] * ty, g2[1] * tx + g2[2] * ty, g3[1] * tx + g3[2] * ty)
    yw = (g0[3] * tz, g1[3] * tz, g2[3] * tz, g3[3] * tz)
    u0, u1, u2, u3 = c + rp[0] + yw[0], c + rp[1] + yw[1], c + rp[2] + yw[2], c + rp[3] + yw[3]
    if f_min <= u0 <= f_max and f_min <= u1 <= f_max and f_min <= u2 <= f_max and f_min <= u3 <= f_max:
        return AllocationResult((u0, u1, u2, u3), (False, False, False, False), 1.0, fT, 1.0)
    span = f_max - f_min
    lo, hi = min(rp), max(rp)
    s = 1.0
    if hi - lo > span:
        s = span / (hi - lo)
        rp = (rp[0] * s, rp[1] * s, rp[2] * s, rp[3] * s)
        lo, hi = lo * s, hi * s
    # Collective within [f_min - lo, f_max - hi].
    c_lo, c_hi = f_min - lo, f_max - hi
    c = c_lo if c < c_lo else (c_hi if c > c_hi else c)
    base = (c + rp[0], c + rp[1], c + rp[2], c + rp[3])
    k = 1.0
    for b, y in zip(base, yw, strict=True):
        if y > 0.0 and b + y > f_max:
            k = min(k, (f_max - b) / y)
        elif y < 0.0 and b + y < f_min:
            k = min(k, (f_min - b) / y)
    k = max(0.0, k)
    u = tuple(min(f_max, max(f_min, b + k * y)) for b, y in zip(base, yw, strict=True))
    sat = tuple(x <= f_min + 1e-9 or x >= f_max - 1e-9 for x in u)
    return AllocationResult(u, sat, s, c / g0[0] if g0[0] else 0.0, k)  # type: ignore[arg-type]
