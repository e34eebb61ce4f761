"""Wing aerodynamics by spanwise strips, in plain floats (per-step code).

Each wing spans along its arm ``a`` (body xy plane) from the hub radius to the motor; its chord is along
body z (leading edge up, towards the thrust) and its normal is n = z x a. A strip at radius r sits on the
quarter-chord line (height ``z_qc`` above the CG). Its velocity through the air is the body airspeed plus
omega x r; the spanwise component is removed, leaving (v_c along the chord, v_n along the normal).

Angle of attack: alpha = atan2(-v_n, v_c), v_n measured along the wing's upper-side normal n' = sigma n
(sigma = +-1: the upper surface faces body -x, i.e. up in wing-borne flight along +x); alpha is positive
when the wing moves towards -n', so that lift, perpendicular to the local flow, has a +n' component.
With K = 1/2 rho S |v|:
    F_chord  = -K (CL v_n + CD v_c)      F_normal = K (CL v_c - CD v_n)
Drag is along the air's velocity relative to the strip and lift perpendicular to it. The pitching moment
CM q S c acts about -sigma a (nose-up moves the leading edge towards +n').
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from flight.airframe import NU_AIR, RHO_AIR, Airframe
from sim.polars import polar_lookup

TWO_PI = 2.0 * math.pi


def wing_aspect_ratio(airframe: Airframe) -> float:
    """Aspect ratio of a pair of opposite wings: tip-to-tip span squared over their area [-]."""
    g = airframe.params.geometry
    span = 2.0 * (g.hub_radius + g.wing_length)
    return span * span / (2.0 * g.wing_length * g.chord)


class Wings:
    """The four wings (or the quad's arms) of an airframe; :meth:`forces` is the per-step entry."""

    def __init__(self, airframe: Airframe, strips: int | None = None):
        wp = airframe.params.wing
        if wp is None:
            raise ValueError(f"airframe '{airframe.name}' has no wings")
        g = airframe.params.geometry
        n = strips or wp.strips
        # Strips at Gauss-Legendre points of the span, each with its share of the area: n points integrate
        # the spanwise load exactly up to degree 2n - 1 in r (n midpoint strips: degree 1), so three of
        # them beat four equal strips at three quarters of the cost. One strip is the midpoint.
        nodes, weights = np.polynomial.legendre.leggauss(n)
        half = 0.5 * g.wing_length
        self.radii = tuple(float(g.hub_radius + half * (1.0 + x)) for x in nodes)
        self.strip_k = tuple(float(0.5 * RHO_AIR * g.chord * half * w) for w in weights)
        """1/2 rho S_j of each strip [kg/m]."""
        self.strips = tuple(zip(self.radii, self.strip_k, strict=True))
        self.chord = g.chord
        self.z_qc = airframe.quarter_chord_z
        self.re_per_speed = g.chord / NU_AIR
        ar = wing_aspect_ratio(airframe) if wp.finite_span else None
        self.aspect_ratio = ar
        self.lookup = polar_lookup(wp.airfoil, ar, wp.oswald)
        # Each wing's upper (suction) side faces body -x: up when the vehicle pitches forward to fly along
        # +x. sigma = +1 when that side is the +n side; a cambered section's lift then helps in cruise.
        self.arms = tuple(
            (m.arm[0], m.arm[1], s * m.normal[0], s * m.normal[1], s)
            for m in airframe.motors
            for s in ((1.0 if m.normal[0] <= 0.0 else -1.0),)
        )
        self.mid = len(self.radii) // 2
        self.edges2 = self.lookup.edges_speed2(self.re_per_speed)
        # Per-wing diagnostics are recomputed on demand from the last call's inputs (off the per-step path).
        self._last = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._detail_for = None
        self._mid_flow: list = []
        self._wing_force: list = []

    @property
    def alpha_mid(self) -> list[float]:
        """Angle of attack of each wing at mid span in the last :meth:`forces` call [rad]."""
        self._detail()
        return [math.atan2(-vn, vc) for vn, vc in self._mid_flow]

    @property
    def wing_force(self) -> list[tuple[float, float, float]]:
        """Force of each wing in the last :meth:`forces` call, body frame [N]."""
        self._detail()
        return self._wing_force

    def _detail(self) -> None:
        if self._detail_for is not self._last:
            self._mid_flow, self._wing_force = [], []
            self._loads(*self._last, True)
            self._detail_for = self._last

    def forces(self, vx: float, vy: float, vz: float, wx: float, wy: float, wz: float):
        """Total wing force and moment about the CG, body frame [N, N m].

        (vx, vy, vz): body velocity relative to the air [m/s]; (wx, wy, wz): body rates [rad/s].
        """
        self._last = (vx, vy, vz, wx, wy, wz)
        return self._loads(vx, vy, vz, wx, wy, wz, False)

    def _loads(self, vx, vy, vz, wx, wy, wz, detail: bool):
        tables = self.lookup.tables
        edges = self.edges2
        inv_step = self.lookup.inv_step
        offset = math.pi * inv_step
        atan2 = math.atan2
        sqrt = math.sqrt
        to_int = int
        z = self.z_qc
        chord = self.chord
        strips = self.strips
        mid_r = self.radii[self.mid]
        fx = fy = fz = mx = my = mz = 0.0
        for ax, ay, nx, ny, sig in self.arms:
            # (nx, ny): the upper-side normal n' = sigma n; rates enter through the geometric normal.
            vn_base = nx * vx + ny * vy - sig * z * (wx * ax + wy * ay)
            wzs = sig * wz
            wn = sig * (wx * nx + wy * ny)
            # The chord-plane flow at mid span picks the Reynolds-number table (spanwise flow excluded).
            vn_m = vn_base + wzs * mid_r
            vc_m = vz - mid_r * wn
            tab = tables[bisect_right(edges, vn_m * vn_m + vc_m * vc_m)]
            # The strip loop runs on u = -v_n (what atan2 takes) and sums -F_chord; both negations are exact,
            # so the sums are the same bit for bit as with v_n and F_chord.
            u_base = -vn_base
            u_rate = -wzs
            s_gc = s_fn = s_rgc = s_rfn = s_m = 0.0
            for r, kj in strips:
                u = u_base + u_rate * r
                vc = vz - r * wn
                v2 = u * u + vc * vc
                x = atan2(u, vc) * inv_step + offset
                i = to_int(x)
                f = x - i
                l0, dl, d0, dd, m0, dm = tab[i]
                cl = l0 + f * dl
                cd = d0 + f * dd
                s_m += kj * (m0 + f * dm) * v2
                kq = kj * sqrt(v2)
                g_c = kq * (cd * vc - cl * u)
                f_n = kq * (cl * vc + cd * u)
                s_gc += g_c
                s_fn += f_n
                s_rgc += r * g_c
                s_rfn += r * f_n
            wfx = s_fn * nx
            wfy = s_fn * ny
            if detail:
                self._mid_flow.append((vn_m, vc_m))
                self._wing_force.append((wfx, wfy, -s_gc))
            fx += wfx
            fy += wfy
            fz -= s_gc
            pitch = sig * (z * s_fn + chord * s_m)
            mx += sig * s_rgc * nx - pitch * ax
            my += sig * s_rgc * ny - pitch * ay
            mz += sig * s_rfn
        return fx, fy, fz, mx, my, mz
