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
STALL_BLEND = math.radians(18.0)
"""Angle past the stall over which the coefficients blend smoothly into the flat plate's [rad]: a thin
section's lift falls gradually after the stall and meets the flat plate's near 30-35 deg (Hoerner; the same
picture as the blend in sim/polars.py, which starts from XFLR5's tables instead of a straight line)."""


def secant_root(f, x: float, reach: float, tol: float, iters: int) -> float | None:
    """A root of ``f`` by secant steps from ``x`` (and x + 0.005): None where a step leaves ``reach`` of ``x``,
    the slope vanishes or ``iters`` steps do not bring it within ``tol``."""
    x0, x1 = x, x + 0.005
    g0 = f(x0)
    for _ in range(iters):
        g1 = f(x1)
        if g1 == g0:
            return None
        x2 = x1 - g1 * (x1 - x0) / (g1 - g0)
        if abs(x2 - x) > reach:
            return None
        if abs(x2 - x1) < tol:
            return x2
        x0, g0, x1 = x1, g1, x2
    return None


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
        b = airframe.params.body
        self.body_side = 0.5 * air_density * b.drag_area
        self.body_axial = 0.5 * air_density * b.axial_drag_area
        """1/2 rho C_D A of the body across and along its z axis [kg/m] (the plant's split, sim/plant.py)."""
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
        x = abs(alpha - edge) / STALL_BLEND
        if x >= 1.0:
            return fp_cl, fp_cd
        w = 1.0 - x * x * (3.0 - 2.0 * x)  # smoothstep from the stall's coefficients to the flat plate's
        return fp_cl + w * (cl_e - fp_cl), fp_cd + w * (cd_e - fp_cd)

    def force(self, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
        """The air's force on wings and body, body frame [N], for the body's velocity through the air
        (vx, vy, vz) [m/s]."""
        q = math.sqrt(vx * vx + vy * vy + vz * vz)
        fx, fy, fz = -self.body_side * q * vx, -self.body_side * q * vy, -self.body_axial * q * vz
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

    def level_tilts(self, speed: float, mass: float, gravity: float = GRAVITY, along: float = 0.0,
                    up: float = 0.0) -> list[float]:
        """Thrust-axis tilts [rad] at which the model flies straight along its path at ``speed`` with the path
        acceleration (``along``, ``up``) [m/s^2] (thrust along the axis, flying between the front arms): every
        root, low to high. Level and steady (the defaults): the lowest is the quad-like branch, the highest
        (where it is above 60 deg) the wing-borne one."""
        roots = []
        prev = None
        for i in range(0, 179):
            th = math.radians(0.5 * i)
            g = self.across(th, speed, mass, gravity, along, up)
            if prev is not None and (g > 0.0) != (prev[1] > 0.0):
                lo, hi, glo = prev[0], th, prev[1]
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    gm = self.across(mid, speed, mass, gravity, along, up)
                    if (gm > 0.0) == (glo > 0.0):
                        lo, glo = mid, gm
                    else:
                        hi = mid
                roots.append(0.5 * (lo + hi))
            prev = (th, g)
        return roots

    def tilt_near(self, tilt: float, speed: float, mass: float, along: float = 0.0, up: float = 0.0,
                  gravity: float = GRAVITY) -> float | None:
        """The root of :meth:`across` nearest ``tilt`` [rad] by secant steps (the continuation of a branch
        from one reference sample to the next), or None where it left 0.2 rad of ``tilt`` or did not
        converge (a fold: the branch ended)."""
        return secant_root(lambda th: self.across(th, speed, mass, gravity, along, up), tilt, 0.2, 1e-5, 6)

    def along_accel(self, tilt: float, speed: float, mass: float, up: float = 0.0,
                    gravity: float = GRAVITY) -> float:
        """The acceleration along the path [m/s^2] that tilt ``tilt`` [rad] gives at ``speed`` with vertical
        acceleration ``up`` (the thrust sets the balance along the axis, this one the balance across it)."""
        return (self.across(tilt, speed, mass, gravity, 0.0, up)) / (mass * math.cos(tilt))

    def level_force(self, tilt: float, speed: float) -> tuple[float, float]:
        """The air's force (world x, z) [N] flying along world x at ``speed`` with the thrust axis tilted
        ``tilt`` [rad] forward."""
        s, c = math.sin(tilt), math.cos(tilt)
        # Body: z = (s, 0, c) world, x = (c, 0, -s); the air velocity in the body: (speed c, 0, speed s).
        fx, _, fz = self.force(speed * c, 0.0, speed * s)
        return fx * c + fz * s, -fx * s + fz * c

    def thrust_for(self, tilt: float, speed: float, mass: float, along: float = 0.0, up: float = 0.0,
                   gravity: float = GRAVITY) -> float:
        """The collective thrust [N] that balances the forces along the thrust axis at tilt ``tilt`` flying along
        world x at ``speed`` with acceleration (``along``, 0, ``up``) (negative: the wings alone lift too much)."""
        s, c = math.sin(tilt), math.cos(tilt)
        wx, wz = self.level_force(tilt, speed)
        return mass * (along * s + (up + gravity) * c) - (wx * s + wz * c)

    def across(self, th: float, speed: float, mass: float, gravity: float = GRAVITY, along: float = 0.0,
               up: float = 0.0) -> float:
        """Force across the thrust axis that air and weight leave unbalanced at tilt ``th`` [rad], flying along
        world x at ``speed`` with acceleration (``along``, 0, ``up``) [N]: zero where the tilt flies it."""
        s, c = math.sin(th), math.cos(th)
        wx, wz = self.level_force(th, speed)
        # Across the axis: along body x = (c, 0, -s).
        return (wx - mass * along) * c - (wz - mass * gravity - mass * up) * s
