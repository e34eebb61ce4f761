"""Geometric outer loop + INDI inner loop + allocation (thesis chapter 6, DESIGN section 7).

One call of :meth:`Controller.update` is one inner-loop tick: the estimate, the raw IMU sample, the
(delayed) motor speeds and the battery voltage in; motor commands and health out. No clock, no I/O: time
and every input are arguments, so the same object runs in the lockstep simulator and on the vehicle.

Per tick, in the thesis's order:
1. reference: flat outputs sampled by the caller (``FlatReference``);
2. outer loop (6.2): a_c = k_p (p_d - p) + k_v (v_d - v) + a_d - g, plus the aero feedforward (6.3)
   a_aero = R (f_T,f / m e_3 - a_B,f) above ``aero_min_height``: the specific force the rotors should be
   making minus the one the accelerometer measures. Both pass the SAME low-pass filter and the accelerometer
   is delayed like the ESC telemetry, so a thrust change leaves no lag-difference term; and the rotors' force
   is the full vector sum f_i t_i over the tilted axes, not f_T e_3: the 5 deg tilts turn the differential
   thrust of roll/pitch control into a side force, which f_T e_3 would feed back into the attitude command
   (an unstable loop in hover, found in the lockstep tests);
3. desired attitude (6.4): z_d along a_c; heading x_c from the reference velocity above 0.2 m/s (the
   coordinated turn), else from the reference yaw; x_c <- -e_z when z_d is within 5 deg of x_c; y_d flipped
   when it points against the body's current y axis; collective thrust by projection (6.5), f = m a_c . R e_3;
4. tilt-prioritised attitude control (6.6-6.8) gives omega_att. Where the thesis writes (6.9)
   alpha_d = omega_d + k_rate (omega_d - omega), adding a rate to an angular acceleration, we use the
   dimensionally consistent alpha_d = k_rate (omega_d - omega) + alpha_ff, with omega_d = omega_att + omega_ff:
   omega_ff and alpha_ff are the body rates and angular accelerations the reference's jerk and yaw rate call
   for (differential flatness; ``rate_feedforward``), the standard companion of INDI (Tal & Karaman);
5. INDI (6.11-6.15): omega_f and the rotor thrusts f_f = T(RPM) pass the SAME first-order filter;
   tau_f = G f_f; mu = (f, tau_f + J (alpha_d - d/dt omega_f)) with the yaw moment from the NDI request
   (J alpha_d + omega x J omega)_z; NDI only (all three moments nominal) below ``indi_min_height`` or for the
   ``ndi`` variants. The gyro path is delayed by ``indi_sync_ticks`` to line up with the ESC telemetry;
6. allocation (6.16-6.18) with the prioritised saturation handler, thrust -> RPM -> command through the
   static thrust map at the measured voltage. Any non-finite number anywhere makes the output invalid and the
   commands zero: nothing non-finite reaches a motor; the supervisor decides what to do.
(Thesis 6.13 writes m f_coll for the thrust entry; 6.5 already gives a force, so we use f_coll.)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from flight.airframe import GRAVITY, Airframe
from flight.control.allocation import allocate
from flight.control.params import ControllerParams
from flight.control.wingmodel import WingModel
from flight.traj.trajectory import FlatReference

W_UP, W_ACROSS, W_ALONG = 1.0, 1.0, 0.3
"""The guidance's weights of the force error: vertical, across the path, along it."""
COS_AIRMODE_TILT = math.cos(math.radians(30.0))
"""The guidance flies with the allocator's airmode beyond 30 deg of tilt (flight/control/allocation.py)."""
PITCH_OVER_RATE = 5.0
"""[deg/s] of planned tilt rate at which the guidance's pull doubles."""
GUIDANCE_TILT_MARGIN = 3.0
"""[deg] beyond the model's tilt for the reference that the guidance may tilt."""
FADE_LO, FADE_HI = math.radians(45.0), math.radians(60.0)
"""The guidance's pull towards the model's tilt fades in over these reference tilts."""


class ControlOutput(NamedTuple):
    commands: tuple[float, float, float, float]
    """Normalised motor commands 1..4 in [0, 1]."""
    thrust: tuple[float, float, float, float]
    """Motor thrusts asked of the allocation result [N]."""
    valid: bool
    """False when a non-finite number appeared: commands are zero."""
    indi_active: bool
    aero_active: bool
    saturated: tuple[bool, bool, bool, bool]
    rp_scale: float
    yaw_scale: float
    collective: float
    """Collective thrust requested [N]."""
    residual: tuple[float, float, float]
    """INDI residual tau_f - J omega_dot_f - omega x J omega [N m]."""
    aero_accel: tuple[float, float, float]
    """Aero acceleration estimate (world, the term of 6.3 with its sign reversed: what the air does) [m/s^2]."""
    omega_cmd: tuple[float, float, float]
    """Desired body rates [rad/s]."""
    q_cmd: tuple[float, float, float, float]
    """Desired attitude (w, x, y, z)."""
    omega_dot_f: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Filtered angular acceleration, synchronised with the rotor thrusts [rad/s^2] (the onboard log's)."""
    tau_f: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Moment of the filtered rotor thrusts G f_f [N m]."""


class Gains(NamedTuple):
    """What every tick reads of ``ControllerParams``, as plain floats (params are frozen; reading a pydantic field
    costs several times a tuple's unpacking). Named: the tick unpacks them by position, the rest reads by name."""

    kp_xy: float
    kv_xy: float
    kp_z: float
    kv_z: float
    katt_xy: float
    katt_z: float
    krate_xy: float
    krate_z: float
    rate_feedforward: bool
    indi_yaw: bool
    indi_min_height: float
    aero_min_height: float
    heading_speed: float
    heading_from_velocity: bool
    aero_accel_limit: float
    aero_lateral_speed: float
    aero_turn_accel: float

    @classmethod
    def of(cls, p: ControllerParams) -> Gains:
        return cls(**{name: getattr(p, name) for name in cls._fields})


def lpf_alpha(cutoff_hz: float, dt: float) -> float:
    """Gain of the first-order low-pass y += alpha (x - y) at ``cutoff_hz`` for a step ``dt`` (every filter here)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)


def _mat_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        return 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    if r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        return (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    if r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        return (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
    return (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s


def _dot3(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _solve_sym3(a, b, c, d, e, f, r0, r1, r2):
    """The solution of [[a, b, c], [b, d, e], [c, e, f]] u = r (symmetric, positive definite) by its adjugate."""
    k11, k12, k13 = d * f - e * e, c * e - b * f, b * e - c * d
    k22, k23, k33 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * k11 + b * k12 + c * k13
    return ((k11 * r0 + k12 * r1 + k13 * r2) / det, (k12 * r0 + k22 * r1 + k23 * r2) / det,
            (k13 * r0 + k23 * r1 + k33 * r2) / det)


class Controller:
    FLIP_HYSTERESIS = 0.2
    """|cos| of the angle past 90 deg by which the other y_d must be better before the flip changes."""

    def __init__(self, airframe: Airframe, params: ControllerParams | None = None):
        self.af = airframe
        self.p = params or ControllerParams()
        p = self.p
        self.dt = 1.0 / p.rate_hz
        self.mass = airframe.mass
        self.J = airframe.inertia
        G = np.array(airframe.allocation_matrix())
        self.G = G.tolist()
        ginv = np.linalg.inv(G)
        if np.ptp(ginv[:, 0]) > 1e-9 * abs(ginv[0, 0]):
            raise ValueError("allocation: the collective column of G^-1 must be uniform (symmetric airframe)")
        self.ginv = ginv.tolist()
        self.axes = tuple(m.thrust_axis for m in airframe.motors)
        self.tm = airframe.thrust_map
        tm = self.tm
        self._tmap = (tm.a, tm.b, tm.c, tm.krpm_zero_thrust)
        self._vref_over_slope = tm.v_ref / tm.rpm_slope
        self._off_over_slope = tm.rpm_offset / tm.rpm_slope
        self.f_max = airframe.thrust_map.max_thrust(airframe.params.rotor.v_ref) * p.thrust_max_fraction
        self.f_min = p.thrust_min
        self.a_indi = lpf_alpha(p.indi_cutoff_hz, self.dt)
        self.a_acc = lpf_alpha(p.accel_cutoff_hz, self.dt)
        self._a_lat = lpf_alpha(p.aero_lateral_hz, self.dt) if p.aero_lateral_hz > 0.0 else 0.0
        self._a_lon = lpf_alpha(p.aero_longitudinal_hz, self.dt) if p.aero_longitudinal_hz > 0.0 else 0.0
        self._slow = bool(self._a_lat or self._a_lon)
        self.use_indi = p.variant in ("indi", "indi-noaero")
        self.use_aero = p.variant in ("indi", "ndi-aero")
        self.wing = None
        """The controller's wing model, when ``wing_guidance`` asks for the incremental guidance."""
        if p.wing_guidance and self.use_aero and airframe.has_wings:
            self.wing = WingModel(airframe)
        self.cos_degen = math.cos(math.radians(p.degeneracy_deg))
        self.tan_tilt_max = math.tan(math.radians(p.tilt_max_deg))
        self._gains = Gains.of(p)
        self._J_flat = tuple(x for row in self.J for x in row)
        self._axes_flat = tuple(x for axis in self.axes for x in axis)
        self._G_moments = tuple(x for row in self.G[1:] for x in row)
        """Rows 1-3 of G (roll, pitch, yaw moment per motor thrust), row-major."""
        self.reset()

    def reset(self) -> None:
        self.w_f = None  # filtered gyro
        self.f_f = None  # filtered rotor thrusts
        self.acc_f = None  # filtered accelerometer
        self.wdot_hist = [(0.0, 0.0, 0.0)] * (self.p.indi_sync_ticks + 1)
        self.w_hist = [(0.0, 0.0, 0.0)] * (self.p.indi_sync_ticks + 1)
        self.omega_ff_prev = None
        self._flip = False
        self._path_f = None  # slow-filtered aero acceleration in the path frame (across, along, up)
        self._z_f = None  # filtered thrust axis (world), the guidance's base
        self._th_ref = None  # the wing model's tilt for the reference, continued tick to tick
        self._tilt_prev = None  # the last tick's planned tilt
        self._tilt_rate = 0.0  # its rate [rad/s], the guidance's rate feedforward

    def _slowed(self, aex, aey, aez, vdx, vdy, adx, ady):
        """The aero feedforward in fast, straight-ish flight: each component in the path frame through its own
        slow filter (cross-path ``aero_lateral_hz``; along-path and vertical ``aero_longitudinal_hz``; 0 Hz:
        unfiltered, the thesis's 6.3).

        Why. Across the path, the air's force in straight flight comes from the vehicle's own sideslip: it is
        the stalled wings' side-force damping, and cancelling it one filter lag late makes a lateral departure
        above ~9 m/s, straight and in 1 g turns. Along the path and vertically, the wings' force depends on the
        attitude the feedforward itself commands (the thrust axis is the chord: tilting to cancel drag or
        lift changes the angle of attack, hence the drag and lift): at speed, with the wings near or past
        stall, that loop's gain exceeds one and it oscillates at ~4 Hz until the vehicle departs (the AG25 from
        8 m/s, the pitch swinging 30-53 deg before it tumbles). Slowed, the position and velocity loops settle
        the trim first and the feedforward follows it.

        Where. Not at all below half of the reference speed ``aero_lateral_speed`` (the filters then just
        follow), fully from that speed on, and not at or above a reference lateral acceleration of
        ``aero_turn_accel``, where a hard turn makes large aero forces the feedforward must cancel at once;
        both blended linearly (the turn over the 1 g below the threshold), so the feedforward never steps."""
        vh2 = vdx * vdx + vdy * vdy
        if vh2 < 1e-4:  # no path direction
            self._path_f = None
            return aex, aey, aez
        vh = math.sqrt(vh2)
        lx, ly = -vdy / vh, vdx / vh  # across the path (left); along it: (ly, -lx)
        d = aex * lx + aey * ly
        e = aex * ly - aey * lx
        s = vh / self._gains.aero_lateral_speed * 2.0 - 1.0  # 0 at half the speed, 1 at the full speed
        prev = self._path_f
        if s <= 0.0 or prev is None:
            self._path_f = (d, e, aez)
            return aex, aey, aez
        fd, fe, fz = prev
        a_lat, a_lon = self._a_lat, self._a_lon
        fd = fd + a_lat * (d - fd) if a_lat else d
        if a_lon:
            fe += a_lon * (e - fe)
            fz += a_lon * (aez - fz)
        else:
            fe, fz = e, aez
        self._path_f = (fd, fe, fz)
        # 0 one g below the turn threshold, 1 at it
        turn = (abs(adx * lx + ady * ly) - self._gains.aero_turn_accel) / GRAVITY + 1.0
        w = (1.0 if s > 1.0 else s) * (1.0 - (0.0 if turn < 0.0 else (1.0 if turn > 1.0 else turn)))
        if w <= 0.0:
            return aex, aey, aez
        kd = w * (fd - d)
        ke = w * (fe - e)
        return aex + kd * lx + ke * ly, aey + kd * ly - ke * lx, aez + w * (fz - aez)

    def _reference_tilt(self, vh, vdx, vdy, adx, ady, adz, z_up):
        """The wing model's thrust-axis tilt for the reference's speed and path acceleration, continued from the
        previous tick's along its branch (flight/traj/transition.py plans a reference whose branch never
        folds). With none to continue (the first tick at speed, or a fold of a reference not planned through
        the model): the root nearest the vehicle's own tilt (``z_up``, the thrust axis's vertical component),
        or none this tick. A few secant steps at most, never a scan in the loop (WingModel.level_tilts' 179
        points took tens of milliseconds)."""
        if vh < 0.5:
            self._th_ref = None
            return None
        along = (adx * vdx + ady * vdy) / vh
        prev = self._th_ref
        th = None if prev is None else self.wing.tilt_near(prev, vh, self.mass, along, adz)
        if th is None:
            th = self.wing.tilt_near(math.acos(max(-1.0, min(1.0, z_up))), vh, self.mass, along, adz)
        self._th_ref = th
        return th

    def _guide(self, acx, acy, acz, R, acc_f, thrust_f, v, vdx, vdy, adx, ady, adz, tilt_ref):
        """Incremental guidance (INDI's outer loop, as Smeur et al. fly tailsitters): the thrust axis and the
        collective that change the measured specific force by what the outer loop asks, through the wing
        model's derivatives G = d(specific force)/d(collective, rotation about body x, about body y):

            u = argmin |W (G u - (a_c - f_meas))|^2 + d^2 |u_att|^2,   z_cmd = z_f (+) relax u_att,
            f_cmd = f_f + u_T (within its bounds; at a bound the attitude alone does what it can)

        with f_meas the filtered accelerometer in the world frame, z_f and f_f the thrust axis and collective
        through the same filter, W the path frame's weights (vertical and across the path 1, along it 0.3:
        an X-wing trades speed before height), d = ``guidance_damping``. The measured force carries what the
        model misses (the static map's error in axial inflow cancels: the same map measures and commands).

        Plain floats, 3x3 by hand: numpy on these sizes cost 711 us a tick on the slow machine (array
        creation dominates), more than the whole quad controller."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        m = self.mass
        b = self.a_acc
        zx, zy, zz = r02, r12, r22
        zf = self._z_f
        if zf is None:
            zf = (zx, zy, zz)
        zf = (zf[0] + b * (zx - zf[0]), zf[1] + b * (zy - zf[1]), zf[2] + b * (zz - zf[2]))
        self._z_f = zf
        ax_, ay_, az_ = acc_f
        # The force error in the world frame: what the outer loop asks minus the measured specific force.
        dfx = acx - (r00 * ax_ + r01 * ay_ + r02 * az_)
        dfy = acy - (r10 * ax_ + r11 * ay_ + r12 * az_)
        dfz = acz - (r20 * ax_ + r21 * ay_ + r22 * az_)
        vx, vy, vz = v
        force = self.wing.force
        ex, ey, ez = (r00, r10, r20), (r01, r11, r21), (r02, r12, r22)  # the body axes in the world

        def aero(cx, cy, cz):
            """The model's aero acceleration (world) with the body axes cx, cy, cz (world)."""
            f0, f1, f2 = force(cx[0] * vx + cx[1] * vy + cx[2] * vz, cy[0] * vx + cy[1] * vy + cy[2] * vz,
                               cz[0] * vx + cz[1] * vy + cz[2] * vz)
            return ((cx[0] * f0 + cy[0] * f1 + cz[0] * f2) / m, (cx[1] * f0 + cy[1] * f1 + cz[1] * f2) / m,
                    (cx[2] * f0 + cy[2] * f1 + cz[2] * f2) / m)

        def turned(a, bb, c, s):
            return (c * a[0] + s * bb[0], c * a[1] + s * bb[1], c * a[2] + s * bb[2])

        a0 = aero(ex, ey, ez)
        h = 0.01
        ch, sh = math.cos(h), math.sin(h)
        # The body turned by h about its x axis (y, z rotate), then about its y axis (z, x rotate).
        a_x = aero(ex, turned(ey, ez, ch, sh), turned(ez, ey, ch, -sh))
        a_y = aero(turned(ex, ez, ch, -sh), ey, turned(ez, ex, ch, sh))
        t = thrust_f / m
        g0 = (ez[0] / m, ez[1] / m, ez[2] / m)
        g1 = tuple(-t * ey[i] + (a_x[i] - a0[i]) / h for i in range(3))
        g2 = tuple(t * ex[i] + (a_y[i] - a0[i]) / h for i in range(3))
        # Path frame: up, across, along (the rows of W before their weights).
        vh = math.hypot(vdx, vdy)
        zh = math.hypot(zx, zy)
        if vh > 0.5:
            lx, ly = vdx / vh, vdy / vh
        elif zh > 1e-3:  # no path yet: the way the thrust axis leans
            lx, ly = zx / zh, zy / zh
        else:
            lx, ly = 1.0, 0.0

        def weighted(g):
            """W g: a world vector in the path frame (up, across, along), each component weighted."""
            return (W_UP * g[2], W_ACROSS * (lx * g[1] - ly * g[0]), W_ALONG * (lx * g[0] + ly * g[1]))

        c0, c1, c2 = weighted(g0), weighted(g1), weighted(g2)  # the columns of A = W G
        y = weighted((dfx, dfy, dfz))
        d2 = self.p.guidance_damping ** 2
        prior = 0.0
        pw = 0.0
        planned = tilt_ref == tilt_ref  # not NaN: the trajectory carries the planner's tilt
        # Its rate, tick to tick: the pull's scale and the rate feedforward (0 without a planned tilt).
        rate = 0.0
        if planned and self._tilt_prev is not None:
            rate = math.degrees(tilt_ref - self._tilt_prev) / self.dt
        self._tilt_prev = tilt_ref if planned else None
        self._tilt_rate = math.radians(rate)
        th_ref = tilt_ref if planned else self._reference_tilt(vh, vdx, vdy, adx, ady, adz, zf[2])
        if th_ref is not None:
            # The attitude step is pulled towards the model's tilt for the reference's speed and acceleration
            # (``guidance_branch_weight``, faded in over FADE_LO..FADE_HI of tilt, where the stalled wings make
            # the model's level least trustworthy): the guidance alone stays on whichever branch it is on, and
            # at the quad-like branch's fold its pitch column loses rank.
            # The price: the model's tilt is 1-2 deg off the plant's, and the position loop holds the
            # difference as a steady error of a few centimetres.
            fade = (th_ref - FADE_LO) / (FADE_HI - FADE_LO)
            fade = 0.0 if fade < 0.0 else (1.0 if fade > 1.0 else fade)
            # While the plan swings the tilt across the stalled angles (a pitch-over), the plan's tilt leads:
            # the pull grows with the planned tilt rate (x2 at 5 deg/s, x5 at 10 deg/s).
            if fade > 0.0:
                prior = th_ref - math.acos(max(-1.0, min(1.0, zf[2])))
                pw = fade * self.p.guidance_branch_weight ** 2 * (1.0 + (rate / PITCH_OVER_RATE) ** 2)
        # The normal equations (A^T A + damping + pull) u = A^T y + pull prior, symmetric.
        m11, m12, m22 = _dot3(c1, c1) + d2, _dot3(c1, c2), _dot3(c2, c2) + d2 + pw
        b1, b2 = _dot3(c1, y), _dot3(c2, y) + pw * prior
        u0, u1, u2 = _solve_sym3(_dot3(c0, c0) + 1e-4, _dot3(c0, c1), _dot3(c0, c2), m11, m12, m22,
                                 _dot3(c0, y), b1, b2)
        t_lo, t_hi = 4.0 * self.f_min, 4.0 * self.f_max
        f = thrust_f + u0
        if f < t_lo or f > t_hi:
            f = t_lo if f < t_lo else t_hi
            # The pull stays: at the floor, the force error alone would swing the tilt off the plan.
            k = f - thrust_f
            b1 -= k * _dot3(c1, c0)
            b2 -= k * _dot3(c2, c0)
            det = m11 * m22 - m12 * m12
            u1, u2 = (m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det
        dx, dy = self.p.guidance_relax * u1, self.p.guidance_relax * u2
        lim = 0.5
        n = math.hypot(dx, dy)
        if n > lim:
            dx, dy = dx * lim / n, dy * lim / n
        zc0, zc1, zc2 = (zf[0] - dx * ey[0] + dy * ex[0], zf[1] - dx * ey[1] + dy * ex[1],
                         zf[2] - dx * ey[2] + dy * ex[2])
        # The tilt limit: the controller's own, or the model's tilt for the reference plus GUIDANCE_TILT_MARGIN
        # where that is more (up to ``guidance_tilt_max_deg``): past the wing-borne tilt the wings unload and
        # the speed runs away.
        lim_deg = self.p.tilt_max_deg
        if th_ref is not None:
            lim_deg = max(lim_deg, min(self.p.guidance_tilt_max_deg, math.degrees(th_ref) + GUIDANCE_TILT_MARGIN))
        cmin = math.cos(math.radians(lim_deg))
        if zc2 < cmin:
            zc2 = cmin
        n = math.sqrt(zc0 * zc0 + zc1 * zc1 + zc2 * zc2)
        return zc0 / n, zc1 / n, zc2 / n, f

    # ---- the tick -------------------------------------------------------------------------------
    def update(self, est_p, est_v, est_q, gyro, accel, motor_krpm, voltage: float, ref: FlatReference,
               height: float | None = None) -> ControlOutput:
        """One inner-loop tick. est_*: estimate (world p, v; q_wxyz body->world); gyro, accel: raw IMU (body);
        motor_krpm: measured speeds 1..4 [kRPM]; voltage [V]; ``height`` above ground for the mode switches
        (default: est_p z)."""
        (kp_xy, kv_xy, kp_z, kv_z, katt_xy, katt_z, krate_xy, krate_z, rate_ff, indi_yaw, indi_min_height,
         aero_min_height, heading_speed, heading_from_velocity, aero_accel_limit, _, _) = self._gains
        dt = self.dt
        m = self.mass
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._J_flat
        # ---- filters: gyro and rotor thrusts through the same LPF; accelerometer through its own.
        a = self.a_indi
        gx, gy, gz = gyro
        ta, tb, tc, k0 = self._tmap
        k_0, k_1, k_2, k_3 = motor_krpm
        fm0 = (ta * k_0 + tb) * k_0 + tc if k_0 > k0 else 0.0
        fm1 = (ta * k_1 + tb) * k_1 + tc if k_1 > k0 else 0.0
        fm2 = (ta * k_2 + tb) * k_2 + tc if k_2 > k0 else 0.0
        fm3 = (ta * k_3 + tb) * k_3 + tc if k_3 > k0 else 0.0
        if self.w_f is None:
            f_meas = (fm0, fm1, fm2, fm3)
            self.w_f = (gx, gy, gz)
            self.f_f = f_meas
            self.acc_f = tuple(accel)
            self.acc_hist = [tuple(accel)] * (self.p.indi_sync_ticks + 1)
            ax_ = self.axes
            self.thrust_acc_f = tuple(sum(ax_[i][c] * f_meas[i] for i in range(4)) for c in range(3))
        px_, py_, pz_ = self.w_f
        wfx = px_ + a * (gx - px_)
        wfy = py_ + a * (gy - py_)
        wfz = pz_ + a * (gz - pz_)
        self.w_f = (wfx, wfy, wfz)
        wdot = ((wfx - px_) / dt, (wfy - py_) / dt, (wfz - pz_) / dt)
        # The gyro path waits for the ESC telemetry (same filter, same time).
        wdot_hist, w_hist = self.wdot_hist, self.w_hist
        wdot_hist.append(wdot)
        w_hist.append(self.w_f)
        wds0, wds1, wds2 = wdot_hist.pop(0)
        ws0, ws1, ws2 = w_hist.pop(0)
        ff0, ff1, ff2, ff3 = self.f_f
        f0 = ff0 + a * (fm0 - ff0)
        f1 = ff1 + a * (fm1 - ff1)
        f2 = ff2 + a * (fm2 - ff2)
        f3 = ff3 + a * (fm3 - ff3)
        self.f_f = (f0, f1, f2, f3)
        # Aero feedforward inputs: accelerometer (delayed like the ESC telemetry) and the rotors' collective
        # thrust through the SAME accelerometer filter, so that only what the thrust model misses remains.
        acc_hist = self.acc_hist
        acc_hist.append((accel[0], accel[1], accel[2]))
        as0, as1, as2 = acc_hist.pop(0)
        b = self.a_acc
        afx, afy, afz = self.acc_f
        afx += b * (as0 - afx)
        afy += b * (as1 - afy)
        afz += b * (as2 - afz)
        self.acc_f = (afx, afy, afz)
        # The rotors' force vector in the body, tilted axes included: differential thrust for roll and pitch
        # leans it sideways (0.25 N per N of differential on the 5 deg X). Left out, as in thesis 6.3's
        # f_T e_3, the feedforward reads that as a disturbance and feeds it back into the attitude command.
        a0x, a0y, a0z, a1x, a1y, a1z, a2x, a2y, a2z, a3x, a3y, a3z = self._axes_flat
        tfx = a0x * fm0 + a1x * fm1 + a2x * fm2 + a3x * fm3
        tfy = a0y * fm0 + a1y * fm1 + a2y * fm2 + a3y * fm3
        tfz = a0z * fm0 + a1z * fm1 + a2z * fm2 + a3z * fm3
        tx0, ty0, tz0 = self.thrust_acc_f
        tax, tay, taz = tx0 + b * (tfx - tx0), ty0 + b * (tfy - ty0), tz0 + b * (tfz - tz0)
        self.thrust_acc_f = (tax, tay, taz)
        g10, g11, g12, g13, g20, g21, g22, g23, g30, g31, g32, g33 = self._G_moments
        tau0 = g10 * f0 + g11 * f1 + g12 * f2 + g13 * f3
        tau1 = g20 * f0 + g21 * f1 + g22 * f2 + g23 * f3
        tau2 = g30 * f0 + g31 * f1 + g32 * f2 + g33 * f3
        # ---- attitude of the estimate.
        qw, qx, qy, qz = est_q
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)
        r10, r11, r12 = 2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (xx + zz), 2.0 * (qy * qz - qw * qx)
        r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (xx + yy)
        px, py, pz = est_p
        h = pz if height is None else height
        # ---- outer loop (6.2) + aero feedforward (6.3).
        pdx, pdy, pdz = ref.position
        vdx, vdy, vdz = ref.velocity
        adx, ady, adz = ref.acceleration
        vx, vy, vz = est_v
        acx = kp_xy * (pdx - px) + kv_xy * (vdx - vx) + adx
        acy = kp_xy * (pdy - py) + kv_xy * (vdy - vy) + ady
        acz = kp_z * (pdz - pz) + kv_z * (vdz - vz) + adz + GRAVITY
        # What the air does, world: R (a_B,f - f_T,f/m e_3).
        sx, sy, sz = afx - tax / m, afy - tay / m, afz - taz / m
        aex = r00 * sx + r01 * sy + r02 * sz
        aey = r10 * sx + r11 * sy + r12 * sz
        aez = r20 * sx + r21 * sy + r22 * sz
        sqrt = math.sqrt
        n_ae = sqrt(aex * aex + aey * aey + aez * aez)
        if n_ae > aero_accel_limit:
            k = aero_accel_limit / n_ae
            aex, aey, aez = aex * k, aey * k, aez * k
        aero_active = self.use_aero and h > aero_min_height
        guided = aero_active and self.wing is not None
        if guided:
            zdx, zdy, zdz, f_coll = self._guide(acx, acy, acz, (r00, r01, r02, r10, r11, r12, r20, r21, r22),
                                                (afx, afy, afz), taz, est_v, vdx, vdy, adx, ady, adz, ref.tilt)
            n_ac = sqrt(acx * acx + acy * acy + acz * acz)
        else:
            if aero_active:
                # The health output keeps the estimate as measured; the feedforward is slowed in fast flight.
                ffx, ffy, ffz = self._slowed(aex, aey, aez, vdx, vdy, adx, ady) if self._slow else (aex, aey, aez)
                acx -= ffx
                acy -= ffy
                acz -= ffz
            # Tilt limit on the commanded acceleration (keep the vertical, shorten the horizontal). The floor
            # of 0.1 g also keeps the thrust axis from the wing-borne attitudes (the AG25 cruises with 0.4 %
            # of g from its rotors): only the guidance flies those.
            if acz < 0.1 * GRAVITY:
                acz = 0.1 * GRAVITY
            hor = sqrt(acx * acx + acy * acy)
            if hor > acz * self.tan_tilt_max:
                k = acz * self.tan_tilt_max / hor
                acx, acy = acx * k, acy * k
            n_ac = sqrt(acx * acx + acy * acy + acz * acz)
            zdx, zdy, zdz = acx / n_ac, acy / n_ac, acz / n_ac
        # ---- heading (6.4): coordinated turn from the reference velocity, else the reference yaw.
        vxy = sqrt(vdx * vdx + vdy * vdy)
        follow = heading_from_velocity and vxy > heading_speed
        if follow:
            xcx, xcy, xcz = vdx / vxy, vdy / vxy, 0.0
        else:
            xcx, xcy, xcz = math.cos(ref.yaw), math.sin(ref.yaw), 0.0
        if guided:
            # Tilted towards the heading, z_d x x_c shrinks as cos(tilt) and its direction swings with every
            # sideways lean; past 85 deg the thesis's fallback (x_c straight down) switched in and out and the
            # heading command swung +-50 deg. Where the thrust axis leans forward the span is also up x z_d
            # (horizontal, across the lean), weighted by the forward lean squared so that hover and sideways
            # leans keep the thesis's construction.
            fwd = zdx * xcx + zdy * xcy + zdz * xcz
            k = fwd * fwd if fwd > 0.0 else 0.0
            ydx = zdy * xcz - zdz * xcy - k * zdy
            ydy = zdz * xcx - zdx * xcz + k * zdx
            ydz = zdx * xcy - zdy * xcx
        else:
            if abs(zdx * xcx + zdy * xcy + zdz * xcz) > self.cos_degen:
                xcx, xcy, xcz = 0.0, 0.0, -1.0
            ydx, ydy, ydz = zdy * xcz - zdz * xcy, zdz * xcx - zdx * xcz, zdx * xcy - zdy * xcx
        n_y = sqrt(ydx * ydx + ydy * ydy + ydz * ydz)
        ydx, ydy, ydz = ydx / n_y, ydy / n_y, ydz / n_y
        # y flip (6.4): take -y_d when y_d points against the body's y axis. With hysteresis: near a
        # 90 deg heading error the sign of that dot product is noise, and flipping every tick would make
        # the heading command jump by 180 deg back and forth.
        side = ydx * r01 + ydy * r11 + ydz * r21
        if self._flip:
            if side > self.FLIP_HYSTERESIS:
                self._flip = False
        elif side < -self.FLIP_HYSTERESIS:
            self._flip = True
        if self._flip:
            ydx, ydy, ydz = -ydx, -ydy, -ydz
        xdx, xdy, xdz = ydy * zdz - ydz * zdy, ydz * zdx - ydx * zdz, ydx * zdy - ydy * zdx
        n_x = sqrt(xdx * xdx + xdy * xdy + xdz * xdz)
        xdx, xdy, xdz = xdx / n_x, xdy / n_x, xdz / n_x
        if not guided:
            # Collective by projection (6.5).
            f_coll = m * (acx * r02 + acy * r12 + acz * r22)
        # ---- attitude error q_e = q^-1 (x) q_d (6.6-6.8).
        dw, dx_, dy_, dz_ = _mat_to_quat(xdx, ydx, zdx, xdy, ydy, zdy, xdz, ydz, zdz)
        ew = qw * dw + qx * dx_ + qy * dy_ + qz * dz_
        ex = qw * dx_ - qx * dw - qy * dz_ + qz * dy_
        ey = qw * dy_ + qx * dz_ - qy * dw - qz * dx_
        ez = qw * dz_ - qx * dy_ + qy * dx_ - qz * dw
        t1 = ew * ex - ey * ez
        t2 = ew * ey + ex * ez
        t3 = ez
        if ew <= 0.0:
            t3 = -t3
        sc = 2.0 / sqrt(ew * ew + ez * ez) if (ew * ew + ez * ez) > 1e-12 else 0.0
        wax, way, waz = sc * katt_xy * t1, sc * katt_xy * t2, sc * katt_z * t3
        # ---- feedforward rates from the reference jerk and yaw rate, in the desired frame, then body.
        wffx = wffy = wffz = 0.0
        if rate_ff:
            if follow:  # heading follows the velocity: its rate, from a and v
                psi_dot = (vdx * ady - vdy * adx) / (vxy * vxy)
            else:
                psi_dot = ref.yaw_rate
            o3 = psi_dot * zdz
            if guided:
                # The jerk's rates assume the rotors alone accelerate the vehicle; where the wings do, the plan's
                # own tilt rate is the feedforward (about the horizontal axis across the path), with the
                # heading's.
                owx = owy = 0.0
                tr = self._tilt_rate
                if tr and vxy > 0.5:
                    owx, owy = -tr * vdy / vxy, tr * vdx / vxy
                owx, owy, owz = owx + o3 * zdx, owy + o3 * zdy, o3 * zdz
            else:
                jx, jy, jz = ref.jerk
                fm = n_ac
                dj = jx * zdx + jy * zdy + jz * zdz
                hx, hy, hz = (jx - dj * zdx) / fm, (jy - dj * zdy) / fm, (jz - dj * zdz) / fm
                o1 = -(hx * ydx + hy * ydy + hz * ydz)
                o2 = hx * xdx + hy * xdy + hz * xdz
                # Desired frame -> world.
                owx = o1 * xdx + o2 * ydx + o3 * zdx
                owy = o1 * xdy + o2 * ydy + o3 * zdy
                owz = o1 * xdz + o2 * ydz + o3 * zdz
            # World -> body.
            wffx = r00 * owx + r10 * owy + r20 * owz
            wffy = r01 * owx + r11 * owy + r21 * owz
            wffz = r02 * owx + r12 * owy + r22 * owz
        prev = self.omega_ff_prev
        self.omega_ff_prev = (wffx, wffy, wffz)
        if prev is None:
            prev = self.omega_ff_prev
        wdx, wdy, wdz = wax + wffx, way + wffy, waz + wffz
        # ---- desired angular acceleration (dimensionally consistent 6.9).
        alx = krate_xy * (wdx - wfx) + (wffx - prev[0]) / dt
        aly = krate_xy * (wdy - wfy) + (wffy - prev[1]) / dt
        alz = krate_z * (wdz - wfz) + (wffz - prev[2]) / dt
        # ---- moments: NDI request J alpha_d + omega x J omega and INDI increment.
        jwx = j00 * wfx + j01 * wfy + j02 * wfz
        jwy = j10 * wfx + j11 * wfy + j12 * wfz
        jwz = j20 * wfx + j21 * wfy + j22 * wfz
        ndi_z = j20 * alx + j21 * aly + j22 * alz + (wfx * jwy - wfy * jwx)
        indi_active = self.use_indi and h > indi_min_height
        if indi_active:
            ddx, ddy, ddz = alx - wds0, aly - wds1, alz - wds2
            tx = tau0 + j00 * ddx + j01 * ddy + j02 * ddz
            ty = tau1 + j10 * ddx + j11 * ddy + j12 * ddz
            tz = tau2 + j20 * ddx + j21 * ddy + j22 * ddz if indi_yaw else ndi_z  # 6.15: NDI yaw
        else:
            tx = j00 * alx + j01 * aly + j02 * alz + (wfy * jwz - wfz * jwy)
            ty = j10 * alx + j11 * aly + j12 * alz + (wfz * jwx - wfx * jwz)
            tz = ndi_z
        # INDI residual (health): tau_f - J omega_dot_f - omega x J omega, on the synchronised samples.
        jws0 = j00 * ws0 + j01 * ws1 + j02 * ws2
        jws1 = j10 * ws0 + j11 * ws1 + j12 * ws2
        jws2 = j20 * ws0 + j21 * ws1 + j22 * ws2
        res = (tau0 - (j00 * wds0 + j01 * wds1 + j02 * wds2) - (ws1 * jws2 - ws2 * jws1),
               tau1 - (j10 * wds0 + j11 * wds1 + j12 * wds2) - (ws2 * jws0 - ws0 * jws2),
               tau2 - (j20 * wds0 + j21 * wds1 + j22 * wds2) - (ws0 * jws1 - ws1 * jws0))
        # ---- allocation and the thrust map.
        # Where the wings carry it (guided, thrust axis past AIRMODE_TILT), attitude before the collective.
        alloc = allocate((f_coll, tx, ty, tz), self.ginv, self.f_min, self.f_max,
                         guided and r22 < COS_AIRMODE_TILT)
        v = voltage if voltage > 1.0 else self.tm.v_ref
        th = alloc.thrust
        # Thrust -> speed (inverse of the static map, 6.17) -> command at the measured voltage, clipped.
        scale = self._vref_over_slope / v
        off = self._off_over_slope
        b2, a4, inv2a = tb * tb, 4.0 * ta, 0.5 / ta
        th0, th1, th2, th3 = th
        u0 = ((-tb + sqrt(b2 - a4 * (tc - th0))) * inv2a if th0 > 0.0 else k0) * scale - off
        u1 = ((-tb + sqrt(b2 - a4 * (tc - th1))) * inv2a if th1 > 0.0 else k0) * scale - off
        u2 = ((-tb + sqrt(b2 - a4 * (tc - th2))) * inv2a if th2 > 0.0 else k0) * scale - off
        u3 = ((-tb + sqrt(b2 - a4 * (tc - th3))) * inv2a if th3 > 0.0 else k0) * scale - off
        cmds = (0.0 if u0 < 0.0 else (1.0 if u0 > 1.0 else u0), 0.0 if u1 < 0.0 else (1.0 if u1 > 1.0 else u1),
                0.0 if u2 < 0.0 else (1.0 if u2 > 1.0 else u2), 0.0 if u3 < 0.0 else (1.0 if u3 > 1.0 else u3))
        # A NaN or infinity anywhere propagates into this sum.
        valid = math.isfinite(th0 + th1 + th2 + th3 + f_coll + tx + ty + tz + cmds[0] + cmds[1] + cmds[2] + cmds[3])
        if not valid:
            cmds = (0.0, 0.0, 0.0, 0.0)
        return ControlOutput(cmds, th, valid, indi_active, aero_active, alloc.saturated, alloc.rp_scale,
                             alloc.yaw_scale, f_coll, res, (aex, aey, aez), (wdx, wdy, wdz), (dw, dx_, dy_, dz_),
                             (wds0, wds1, wds2), (tau0, tau1, tau2))
