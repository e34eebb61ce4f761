"""The controller's own model of the wings: what the incremental guidance needs to know about them.

Deliberately simpler than the plant's (sim/aero.py): one point per wing at mid span, no body rates, a linear
lift curve with the finite-span slope up to the stall and a flat plate beyond, parabolic drag, no Reynolds
number, no pair interference. The guidance uses only its derivatives (how the air's force changes when the
thrust axis tilts): the accelerometer measures the force itself, so what this model gets wrong in level
becomes a residual the increments correct, not an error that stays.

Section constants are the thesis's XFLR5 figures at Re 2e5 (table 8.1, section 5.1.3): lift slope near zero
angle, zero-angle lift, maximum lift and minimum drag.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flight.airframe import GRAVITY, RHO_AIR, Airframe, wing_aspect_ratio


class Section(NamedTuple):
    lift_slope: float
    """dCL/dalpha of the 2D section near zero angle [1/rad]."""
    cl0: float
    """CL at zero angle (camber) [-]."""
    cl_max: float
    cd0: float


SECTIONS = {
    "naca0015": Section(5.7, 0.0, 1.05, 0.010),
    "ag25": Section(5.73, 0.33, 1.27, 0.008),
}
CD90 = 1.2
"""Broadside drag coefficient of a finite flat plate of aspect ratio ~5 [-] (Hoerner; the plant uses Viterna's
1.11 + 0.018 AR)."""
STALL_DECAY = 0.1
"""Angle over which the lift falls from its maximum towards the flat plate's past the stall [rad]."""


class WingModel:
    """Force of the four wings, body frame, for a body-frame air velocity (the vehicle's velocity through the
    air, in still air its velocity)."""

    def __init__(self, airframe: Airframe, air_density: float = RHO_AIR):
        wp = airframe.params.wing
        if wp is None or wp.airfoil not in SECTIONS:
            raise ValueError(f"airframe '{airframe.name}' has no wing the controller models")
        g = airframe.params.geometry
        sec = SECTIONS[wp.airfoil]
        k = 1.0 / (math.pi * wp.oswald * wing_aspect_ratio(airframe))
        self.lift_slope = sec.lift_slope / (1.0 + sec.lift_slope * k)
        """Finite-span lift slope (lifting line) [1/rad]."""
        self.cl0 = sec.cl0 * self.lift_slope / sec.lift_slope
        self.cl_max = sec.cl_max  # reached at the section's stall angle plus the induced angle
        self.cd0 = sec.cd0
        self.k_induced = k
        self.alpha_stall = (self.cl_max - self.cl0) / self.lift_slope
        """Angle of attack where the modelled lift peaks [rad]."""
        self.alpha_stall_neg = (-self.cl_max - self.cl0) / self.lift_slope
        self.half_rho_s = 0.5 * air_density * g.chord * g.wing_length
        # Each wing's upper side faces body -x (up in wing-borne flight along +x): (n'_x, n'_y) = sigma n.
        self.normals = tuple((m.upper_side * m.normal[0], m.upper_side * m.normal[1]) for m in airframe.motors)

    def coefficients(self, alpha: float) -> tuple[float, float]:
        """(CL, CD) at an angle of attack [rad], over the full range."""
        s, c = math.sin(alpha), math.cos(alpha)
        fp_cl, fp_cd = CD90 * s * c, self.cd0 + CD90 * s * s
        lo, hi = self.alpha_stall_neg, self.alpha_stall
        if lo <= alpha <= hi:
            cl = self.cl0 + self.lift_slope * alpha
            return cl, self.cd0 + self.k_induced * cl * cl
        edge = hi if alpha > hi else lo
        cl_e = self.cl0 + self.lift_slope * edge
        cd_e = self.cd0 + self.k_induced * cl_e * cl_e
        se, ce = math.sin(edge), math.cos(edge)
        w = math.exp(-abs(alpha - edge) / STALL_DECAY)
        return fp_cl + w * (cl_e - CD90 * se * ce), fp_cd + w * (cd_e - self.cd0 - CD90 * se * se)

    def force(self, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
        """The wings' force, body frame [N], for the body's velocity through the air (vx, vy, vz) [m/s]."""
        fx = fy = fz = 0.0
        hs = self.half_rho_s
        for nx, ny in self.normals:
            vn = nx * vx + ny * vy  # along the upper-side normal
            vc = vz  # along the chord (leading edge up the thrust axis)
            v2 = vn * vn + vc * vc
            if v2 < 1e-6:
                continue
            cl, cd = self.coefficients(math.atan2(-vn, vc))
            k = hs * math.sqrt(v2)
            f_chord = -k * (cl * vn + cd * vc)
            f_normal = k * (cl * vc - cd * vn)
            fx += f_normal * nx
            fy += f_normal * ny
            fz += f_chord
        return fx, fy, fz

    def level_tilts(self, speed: float, mass: float, gravity: float = GRAVITY) -> list[float]:
        """Thrust-axis tilts [rad] at which the model balances level flight at ``speed`` (thrust along the axis,
        flying between the front arms): the roots, low to high; the highest is the wing-borne branch."""
        roots = []
        prev = None
        for i in range(0, 179):
            th = math.radians(0.5 * i)
            g = self._perp(th, speed, mass, gravity)
            if prev is not None and (g > 0.0) != (prev[1] > 0.0):
                lo, hi, glo = prev[0], th, prev[1]
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    gm = self._perp(mid, speed, mass, gravity)
                    if (gm > 0.0) == (glo > 0.0):
                        lo, glo = mid, gm
                    else:
                        hi = mid
                roots.append(0.5 * (lo + hi))
            prev = (th, g)
        return roots

    def _perp(self, th: float, speed: float, mass: float, gravity: float) -> float:
        """Force across the thrust axis (wings and weight) at tilt ``th`` in level flight along world x [N]."""
        s, c = math.sin(th), math.cos(th)
        # Body: z = (s, 0, c) world, x = (c, 0, -s); the air velocity in the body: (speed c, 0, speed s).
        fx, _, fz = self.force(speed * c, 0.0, speed * s)
        wx, wz = fx * c + fz * s, -fx * s + fz * c  # world
        # Across the axis: along body x = (c, 0, -s).
        return wx * c - (wz - mass * gravity) * s
