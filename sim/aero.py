"""Wing aerodynamics by spanwise strips (per-step code: the strip sums are compiled with numba).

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

import numpy as np
from numba import njit

from flight.airframe import MU_AIR, RHO_AIR, Airframe, wing_aspect_ratio
from sim.polars import polar_lookup

TWO_PI = 2.0 * math.pi


def pair_interference(dihedral_deg: float) -> float:
    """Induced drag of the X's two wing pairs flown together over that of the two alone [-].

    Each pair of opposite wings is a straight lifting line through the hub at +-dihedral from the horizontal
    (seen along the flight path), elliptically loaded, both pairs at the same lift coefficient. In the
    Trefftz plane the trailing sheet of a line on [-a, a] with circulation G0 sqrt(1 - s^2/a^2) induces the
    complex velocity u - i v = i G0 / (2 a) (1 - z / sqrt(z^2 - a^2)) (the flat plate's flow; on the line
    the downwash is the uniform G0 / (2 a)). The mutual drag D_12 = -rho/2 int G_2 w_n is that velocity's
    component along the other line's lift normal, integrated along it (Gauss-Legendre in s = a sin theta,
    smooth through the crossing). The ratio is 1 + D_12 / D_11, D_11 = pi rho G0^2 / 8: 1 at +-45 deg
    (the normalwash of one line on a perpendicular one cancels by symmetry), 1.35 at +-20 deg, 2 as the
    pairs merge. It multiplies the induced angle and drag of the finite-span correction (docs/aerodynamics.md).
    """
    if not (0.0 < dihedral_deg < 90.0):
        raise ValueError(f"dihedral must be in (0, 90) deg (got {dihedral_deg})")
    phi = 2.0 * math.radians(dihedral_deg)  # angle between the two lines
    theta, weight = np.polynomial.legendre.leggauss(64)
    theta = 0.25 * math.pi * (theta + 1.0)  # [0, pi/2]
    weight = 0.25 * math.pi * weight
    # Line 1 on the real axis, a = 1, G0 = 1; line 2 at angle phi, its lift normal i e^{i phi}.
    along = complex(math.cos(phi), math.sin(phi))
    z = np.sin(theta) * along
    f = 0.5j * (1.0 - z / (np.sqrt(z - 1.0) * np.sqrt(z + 1.0)))  # u - i v of line 1's sheet
    w_n = (f * (1j * along)).real  # velocity along line 2's normal
    # Both halves of line 2 see the same normalwash (the sheet is symmetric), hence the factor 2.
    d12 = -0.5 * 2.0 * float(np.sum(weight * np.cos(theta) * w_n * np.cos(theta)))
    d11 = math.pi / 8.0
    return 1.0 + d12 / d11


class Wings:
    """The four wings (or the quad's arms) of an airframe; :meth:`forces` is the per-step entry."""

    def __init__(self, airframe: Airframe, strips: int | None = None, air_density: float = RHO_AIR):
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
        self.strip_k = tuple(float(0.5 * air_density * g.chord * half * w) for w in weights)
        """1/2 rho S_j of each strip [kg/m]."""
        self.chord = g.chord
        self.z_qc = airframe.quarter_chord_z
        self.re_per_speed = g.chord * air_density / MU_AIR
        ar = wing_aspect_ratio(airframe) if wp.finite_span else None
        self.aspect_ratio = ar
        self.interference = pair_interference(g.dihedral_deg) if (wp.interference and ar is not None) else 1.0
        """Induced-drag factor of the two pairs flown together (1: independent lifting lines)."""
        # The interference scales the induced angle and drag k = 1 / (pi e AR): the same as a span
        # efficiency e / interference.
        self.lookup = polar_lookup(wp.airfoil, ar, wp.oswald / self.interference)
        # Each wing's upper (suction) side faces body -x: up when the vehicle pitches forward to fly along
        # +x. sigma = +1 when that side is the +n side; a cambered section's lift then helps in cruise.
        self.arms = tuple((m.arm[0], m.arm[1], m.upper_side * m.normal[0], m.upper_side * m.normal[1], m.upper_side)
                          for m in airframe.motors)
        self.mid = len(self.radii) // 2
        # The compiled kernel's inputs (arrays of float64) and its per-wing output of the last call.
        self._tables = self.lookup.tables  # shared by every Wings of this section, read only
        self._edges = np.array(self.lookup.edges_speed2(self.re_per_speed), dtype=np.float64)
        self._strip_rk = np.array([self.radii, self.strip_k], dtype=np.float64).T.copy()
        self._arms = np.array(self.arms, dtype=np.float64)
        self._consts = np.array([self.lookup.inv_step, self.z_qc, self.chord, self.radii[self.mid]])
        self._per_wing = np.zeros((len(self.arms), 5))
        # Compile (or load from numba's cache) now, not in the first step of a real-time loop.
        self.forces(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def alpha_mid(self) -> list[float]:
        """Angle of attack of each wing at mid span in the last :meth:`forces` call [rad]."""
        return [math.atan2(-vn, vc) for vn, vc in self._per_wing[:, 0:2].tolist()]

    @property
    def wing_force(self) -> list[tuple[float, float, float]]:
        """Force of each wing in the last :meth:`forces` call, body frame [N]."""
        return [tuple(f) for f in self._per_wing[:, 2:5].tolist()]

    def forces(self, vx: float, vy: float, vz: float, wx: float, wy: float, wz: float):
        """Total wing force and moment about the CG, body frame [N, N m].

        (vx, vy, vz): body velocity relative to the air [m/s]; (wx, wy, wz): body rates [rad/s].
        """
        return _loads(vx, vy, vz, wx, wy, wz, self._tables, self._edges, self._strip_rk, self._arms, self._consts,
                      self._per_wing)


@njit(cache=True)
def _loads(vx, vy, vz, wx, wy, wz, tables, edges, strip_rk, arms, consts, per_wing):
    """The strip sums of every wing (compiled; the same code runs interpreted under NUMBA_DISABLE_JIT=1).

    tables[bin, i] = (cl, dcl, cd, dcd, cm, dcm) on the uniform alpha grid from -pi; edges: squared chord-plane
    speeds of the Reynolds bins; strip_rk[j] = (r_j, 1/2 rho S_j); arms[w] = (a_x, a_y, n'_x, n'_y, sigma);
    consts = (1 / grid step, z_qc, chord, mid-span radius). per_wing[w] gets (v_n, v_c at mid span, force).
    """
    inv_step, z, chord, mid_r = consts[0], consts[1], consts[2], consts[3]
    offset = math.pi * inv_step
    fx = fy = fz = mx = my = mz = 0.0
    for w in range(arms.shape[0]):
        ax, ay, nx, ny, sig = arms[w, 0], arms[w, 1], arms[w, 2], arms[w, 3], arms[w, 4]
        # (nx, ny): the upper-side normal n' = sigma n; rates enter through the geometric normal.
        vn_base = nx * vx + ny * vy - sig * z * (wx * ax + wy * ay)
        wzs = sig * wz
        wn = sig * (wx * nx + wy * ny)
        # The chord-plane flow at mid span picks the Reynolds-number table (spanwise flow excluded).
        vn_m = vn_base + wzs * mid_r
        vc_m = vz - mid_r * wn
        b = np.searchsorted(edges, vn_m * vn_m + vc_m * vc_m, side="right")
        # The strip loop runs on u = -v_n (what atan2 takes) and sums -F_chord.
        u_base = -vn_base
        u_rate = -wzs
        s_gc = s_fn = s_rgc = s_rfn = s_m = 0.0
        for j in range(strip_rk.shape[0]):
            r, kj = strip_rk[j, 0], strip_rk[j, 1]
            u = u_base + u_rate * r
            vc = vz - r * wn
            v2 = u * u + vc * vc
            x = math.atan2(u, vc) * inv_step + offset
            i = int(x)
            f = x - i
            row = tables[b, i]
            cl = row[0] + f * row[1]
            cd = row[2] + f * row[3]
            s_m += kj * (row[4] + f * row[5]) * v2
            kq = kj * math.sqrt(v2)
            g_c = kq * (cd * vc - cl * u)
            f_n = kq * (cl * vc + cd * u)
            s_gc += g_c
            s_fn += f_n
            s_rgc += r * g_c
            s_rfn += r * f_n
        wfx = s_fn * nx
        wfy = s_fn * ny
        per_wing[w, 0] = vn_m
        per_wing[w, 1] = vc_m
        per_wing[w, 2] = wfx
        per_wing[w, 3] = wfy
        per_wing[w, 4] = -s_gc
        fx += wfx
        fy += wfy
        fz -= s_gc
        pitch = sig * (z * s_fn + chord * s_m)
        mx += sig * s_rgc * nx - pitch * ax
        my += sig * s_rgc * ny - pitch * ay
        mz += sig * s_rfn
    return fx, fy, fz, mx, my, mz
