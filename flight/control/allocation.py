"""Control allocation (thesis 6.16-6.18) with a prioritised saturation handler.

``allocate`` is one pure function: the requested (f_T, tau_x, tau_y, tau_z), the inverse allocation
matrix and the motor bounds in; motor thrusts and a status out. Unsaturated, it is exactly G^-1 mu.
Saturated, priorities are (1) roll and pitch, (2) collective thrust, (3) yaw, and every thrust stays in
[f_min, f_max]; except at the lower bound, where the collective comes first:
1. split u = G^-1 mu into the collective part (equal thrusts), the roll/pitch part and the yaw part;
2. if the roll/pitch spread alone exceeds f_max - f_min, scale it down to fit (roll/pitch reduced);
3. if the collective asked for leaves too little room below for roll/pitch, scale roll/pitch down to the room
   there is (none when the request is at or below f_min): raising the collective to make room, as step 4 would,
   adds a vertical force nobody asked for. Braking a brisk climb, the collective falls towards zero; raised for
   roll/pitch, it pushed the vehicle on up, the controller asked for less still, and a 0.3 m climb at 1 m/s
   flew 1.6-2.3 m past its end (PX4's mixer without airmode makes the same choice);
4. shift the collective to the value nearest the request that keeps collective + roll/pitch in bounds (at the
   top: the collective is cut so roll/pitch keep their authority);
5. add the largest share k in [0, 1] of the yaw part that stays in bounds.

With ``airmode`` step 3 is skipped: roll and pitch keep their priority at the lower bound too, the collective
raised to make room (as PX4's airmode). The controller asks for it where the wings carry the vehicle: the
collective falls to the floor there whenever the guidance wants less forward force, and without roll/pitch
authority the wings' own pitching moment swung the NACA X-wing at 12 m/s from 76 to 110 deg of tilt, and
the AG25 over on its back, within 0.5 s.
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


def allocate(mu, ginv, f_min: float, f_max: float, airmode: bool = False) -> AllocationResult:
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
    r0, r1, r2, r3 = rp
    lo = min(r0, r1, r2, r3)
    hi = max(r0, r1, r2, r3)
    s = 1.0
    if hi - lo > span:
        s = span / (hi - lo)
        r0, r1, r2, r3 = r0 * s, r1 * s, r2 * s, r3 * s
        lo, hi = lo * s, hi * s
    # Collective within [f_min - lo, f_max - hi].
    c_lo, c_hi = f_min - lo, f_max - hi
    if c < c_lo and not airmode:
        # Too little room below the collective: roll/pitch give way to it (step 3).
        room = c - f_min if c > f_min else 0.0
        k_rp = room / -lo if lo < 0.0 else 0.0
        r0, r1, r2, r3 = r0 * k_rp, r1 * k_rp, r2 * k_rp, r3 * k_rp
        s *= k_rp
        lo, hi = lo * k_rp, hi * k_rp
        c_lo, c_hi = f_min - lo, f_max - hi
    c = c_lo if c < c_lo else (c_hi if c > c_hi else c)
    b0, b1, b2, b3 = c + r0, c + r1, c + r2, c + r3
    k = 1.0
    for b, y in ((b0, yw[0]), (b1, yw[1]), (b2, yw[2]), (b3, yw[3])):
        if y > 0.0:
            if b + y > f_max:
                k = min(k, (f_max - b) / y)
        elif y < 0.0 and b + y < f_min:
            k = min(k, (f_min - b) / y)
    if k < 0.0:
        k = 0.0
    u0, u1, u2, u3 = b0 + k * yw[0], b1 + k * yw[1], b2 + k * yw[2], b3 + k * yw[3]
    u0 = f_min if u0 < f_min else (f_max if u0 > f_max else u0)
    u1 = f_min if u1 < f_min else (f_max if u1 > f_max else u1)
    u2 = f_min if u2 < f_min else (f_max if u2 > f_max else u2)
    u3 = f_min if u3 < f_min else (f_max if u3 > f_max else u3)
    lo_s, hi_s = f_min + 1e-9, f_max - 1e-9
    sat = (u0 <= lo_s or u0 >= hi_s, u1 <= lo_s or u1 >= hi_s, u2 <= lo_s or u2 >= hi_s, u3 <= lo_s or u3 >= hi_s)
    return AllocationResult((u0, u1, u2, u3), sat, s, c / g0[0] if g0[0] else 0.0, k)
