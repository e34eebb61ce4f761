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
from flight.traj.trajectory import FlatReference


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


def _lpf_alpha(cutoff_hz: float, dt: float) -> float:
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
        self.a_indi = _lpf_alpha(p.indi_cutoff_hz, self.dt)
        self.a_acc = _lpf_alpha(p.accel_cutoff_hz, self.dt)
        self.use_indi = p.variant in ("indi", "indi-noaero")
        self.use_aero = p.variant in ("indi", "ndi-aero")
        self.cos_degen = math.cos(math.radians(p.degeneracy_deg))
        self.tan_tilt_max = math.tan(math.radians(p.tilt_max_deg))
        self.reset()

    def reset(self) -> None:
        self.w_f = None  # filtered gyro
        self.w_f_prev = None
        self.f_f = None  # filtered rotor thrusts
        self.acc_f = None  # filtered accelerometer
        self.wdot_hist = [(0.0, 0.0, 0.0)] * (self.p.indi_sync_ticks + 1)
        self.w_hist = [(0.0, 0.0, 0.0)] * (self.p.indi_sync_ticks + 1)
        self.omega_ff_prev = None
        self._flip = False

    # ---- the tick -------------------------------------------------------------------------------
    def update(self, est_p, est_v, est_q, gyro, accel, motor_krpm, voltage: float, ref: FlatReference,
               height: float | None = None) -> ControlOutput:
        """One inner-loop tick. est_*: estimate (world p, v; q_wxyz body->world); gyro, accel: raw IMU (body);
        motor_krpm: measured speeds 1..4 [kRPM]; voltage [V]; ``height`` above ground for the mode switches
        (default: est_p z)."""
        p = self.p
        dt = self.dt
        m = self.mass
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self.J
        # ---- filters: gyro and rotor thrusts through the same LPF; accelerometer through its own.
        a = self.a_indi
        gx, gy, gz = gyro
        ta, tb, tc, k0 = self._tmap
        k_0, k_1, k_2, k_3 = motor_krpm
        f_meas = ((ta * k_0 + tb) * k_0 + tc if k_0 > k0 else 0.0, (ta * k_1 + tb) * k_1 + tc if k_1 > k0 else 0.0,
                  (ta * k_2 + tb) * k_2 + tc if k_2 > k0 else 0.0, (ta * k_3 + tb) * k_3 + tc if k_3 > k0 else 0.0)
        if self.w_f is None:
            self.w_f = (gx, gy, gz)
            self.w_f_prev = self.w_f
            self.f_f = f_meas
            self.acc_f = tuple(accel)
            self.acc_hist = [tuple(accel)] * (self.p.indi_sync_ticks + 1)
            ax_ = self.axes
            self.thrust_acc_f = tuple(sum(ax_[i][c] * f_meas[i] for i in range(4)) for c in range(3))
        wfx, wfy, wfz = self.w_f
        self.w_f_prev = self.w_f
        wfx += a * (gx - wfx)
        wfy += a * (gy - wfy)
        wfz += a * (gz - wfz)
        self.w_f = (wfx, wfy, wfz)
        px_, py_, pz_ = self.w_f_prev
        wdot = ((wfx - px_) / dt, (wfy - py_) / dt, (wfz - pz_) / dt)
        # The gyro path waits for the ESC telemetry (same filter, same time).
        self.wdot_hist.append(wdot)
        self.w_hist.append((wfx, wfy, wfz))
        wdot_s = self.wdot_hist.pop(0)
        w_s = self.w_hist.pop(0)
        ff = self.f_f
        f0 = ff[0] + a * (f_meas[0] - ff[0])
        f1 = ff[1] + a * (f_meas[1] - ff[1])
        f2 = ff[2] + a * (f_meas[2] - ff[2])
        f3 = ff[3] + a * (f_meas[3] - ff[3])
        self.f_f = (f0, f1, f2, f3)
        G = self.G
        # Aero feedforward inputs: accelerometer (delayed like the ESC telemetry) and the rotors' collective
        # thrust through the SAME accelerometer filter, so that only what the thrust model misses remains.
        self.acc_hist.append((accel[0], accel[1], accel[2]))
        acc_s = self.acc_hist.pop(0)
        b = self.a_acc
        afx, afy, afz = self.acc_f
        afx += b * (acc_s[0] - afx)
        afy += b * (acc_s[1] - afy)
        afz += b * (acc_s[2] - afz)
        self.acc_f = (afx, afy, afz)
        # The rotors' force vector in the body, tilted axes included: differential thrust for roll and pitch
        # leans it sideways (0.25 N per N of differential on the 5 deg X). Left out, as in thesis 6.3's
        # f_T e_3, the feedforward reads that as a disturbance and feeds it back into the attitude command.
        ax_ = self.axes
        tfx = ax_[0][0] * f_meas[0] + ax_[1][0] * f_meas[1] + ax_[2][0] * f_meas[2] + ax_[3][0] * f_meas[3]
        tfy = ax_[0][1] * f_meas[0] + ax_[1][1] * f_meas[1] + ax_[2][1] * f_meas[2] + ax_[3][1] * f_meas[3]
        tfz = ax_[0][2] * f_meas[0] + ax_[1][2] * f_meas[1] + ax_[2][2] * f_meas[2] + ax_[3][2] * f_meas[3]
        tx0, ty0, tz0 = self.thrust_acc_f
        self.thrust_acc_f = (tx0 + b * (tfx - tx0), ty0 + b * (tfy - ty0), tz0 + b * (tfz - tz0))
        tau_f = (G[1][0] * f0 + G[1][1] * f1 + G[1][2] * f2 + G[1][3] * f3,
                 G[2][0] * f0 + G[2][1] * f1 + G[2][2] * f2 + G[2][3] * f3,
                 G[3][0] * f0 + G[3][1] * f1 + G[3][2] * f2 + G[3][3] * f3)
        # ---- attitude of the estimate.
        qw, qx, qy, qz = est_q
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        r00, r01, r02 = 1 - 2 * (yy + zz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
        r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (xx + zz), 2 * (qy * qz - qw * qx)
        r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (xx + yy)
        h = est_p[2] if height is None else height
        # ---- outer loop (6.2) + aero feedforward (6.3).
        pd, vd, ad = ref.position, ref.velocity, ref.acceleration
        acx = p.kp_xy * (pd[0] - est_p[0]) + p.kv_xy * (vd[0] - est_v[0]) + ad[0]
        acy = p.kp_xy * (pd[1] - est_p[1]) + p.kv_xy * (vd[1] - est_v[1]) + ad[1]
        acz = p.kp_z * (pd[2] - est_p[2]) + p.kv_z * (vd[2] - est_v[2]) + ad[2] + GRAVITY
        # What the air does, world: R (a_B,f - f_T,f/m e_3).
        tax, tay, taz = self.thrust_acc_f
        sx, sy, sz = afx - tax / m, afy - tay / m, afz - taz / m
        aex = r00 * sx + r01 * sy + r02 * sz
        aey = r10 * sx + r11 * sy + r12 * sz
        aez = r20 * sx + r21 * sy + r22 * sz
        lim = p.aero_accel_limit
        n_ae = math.sqrt(aex * aex + aey * aey + aez * aez)
        if n_ae > lim:
            k = lim / n_ae
            aex, aey, aez = aex * k, aey * k, aez * k
        aero_active = self.use_aero and h > p.aero_min_height
        if aero_active:
            acx -= aex
            acy -= aey
            acz -= aez
        # Tilt limit on the commanded acceleration (keep the vertical, shorten the horizontal).
        if acz < 0.1 * GRAVITY:
            acz = 0.1 * GRAVITY
        hor = math.sqrt(acx * acx + acy * acy)
        if hor > acz * self.tan_tilt_max:
            k = acz * self.tan_tilt_max / hor
            acx, acy = acx * k, acy * k
        n_ac = math.sqrt(acx * acx + acy * acy + acz * acz)
        zdx, zdy, zdz = acx / n_ac, acy / n_ac, acz / n_ac
        # ---- heading (6.4): coordinated turn from the reference velocity, else the reference yaw.
        vxy = math.sqrt(vd[0] * vd[0] + vd[1] * vd[1])
        follow = p.heading_from_velocity and vxy > p.heading_speed
        if follow:
            xcx, xcy, xcz = vd[0] / vxy, vd[1] / vxy, 0.0
        else:
            xcx, xcy, xcz = math.cos(ref.yaw), math.sin(ref.yaw), 0.0
        if abs(zdx * xcx + zdy * xcy + zdz * xcz) > self.cos_degen:
            xcx, xcy, xcz = 0.0, 0.0, -1.0
        ydx, ydy, ydz = zdy * xcz - zdz * xcy, zdz * xcx - zdx * xcz, zdx * xcy - zdy * xcx
        n_y = math.sqrt(ydx * ydx + ydy * ydy + ydz * ydz)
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
        n_x = math.sqrt(xdx * xdx + xdy * xdy + xdz * xdz)
        xdx, xdy, xdz = xdx / n_x, xdy / n_x, xdz / n_x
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
        sc = 2.0 / math.sqrt(ew * ew + ez * ez) if (ew * ew + ez * ez) > 1e-12 else 0.0
        wax, way, waz = sc * p.katt_xy * t1, sc * p.katt_xy * t2, sc * p.katt_z * t3
        # ---- feedforward rates from the reference jerk and yaw rate, in the desired frame, then body.
        wffx = wffy = wffz = 0.0
        if p.rate_feedforward:
            jx, jy, jz = ref.jerk
            fm = n_ac
            dj = jx * zdx + jy * zdy + jz * zdz
            hx, hy, hz = (jx - dj * zdx) / fm, (jy - dj * zdy) / fm, (jz - dj * zdz) / fm
            o1 = -(hx * ydx + hy * ydy + hz * ydz)
            o2 = hx * xdx + hy * xdy + hz * xdz
            if follow:  # heading follows the velocity: its rate, from a and v
                psi_dot = (vd[0] * ad[1] - vd[1] * ad[0]) / (vxy * vxy)
            else:
                psi_dot = ref.yaw_rate
            o3 = psi_dot * zdz
            # Desired frame -> world -> body.
            owx = o1 * xdx + o2 * ydx + o3 * zdx
            owy = o1 * xdy + o2 * ydy + o3 * zdy
            owz = o1 * xdz + o2 * ydz + o3 * zdz
            wffx = r00 * owx + r10 * owy + r20 * owz
            wffy = r01 * owx + r11 * owy + r21 * owz
            wffz = r02 * owx + r12 * owy + r22 * owz
        prev = self.omega_ff_prev
        self.omega_ff_prev = (wffx, wffy, wffz)
        if prev is None:
            prev = self.omega_ff_prev
        aff = ((wffx - prev[0]) / dt, (wffy - prev[1]) / dt, (wffz - prev[2]) / dt)
        wdx, wdy, wdz = wax + wffx, way + wffy, waz + wffz
        # ---- desired angular acceleration (dimensionally consistent 6.9).
        alx = p.krate_xy * (wdx - wfx) + aff[0]
        aly = p.krate_xy * (wdy - wfy) + aff[1]
        alz = p.krate_z * (wdz - wfz) + aff[2]
        # ---- moments: NDI request and INDI increment.
        jwx = j00 * wfx + j01 * wfy + j02 * wfz
        jwy = j10 * wfx + j11 * wfy + j12 * wfz
        jwz = j20 * wfx + j21 * wfy + j22 * wfz
        gyx, gyy, gyz = wfy * jwz - wfz * jwy, wfz * jwx - wfx * jwz, wfx * jwy - wfy * jwx
        ndi = (j00 * alx + j01 * aly + j02 * alz + gyx,
               j10 * alx + j11 * aly + j12 * alz + gyy,
               j20 * alx + j21 * aly + j22 * alz + gyz)
        indi_active = self.use_indi and h > p.indi_min_height
        if indi_active:
            ddx, ddy, ddz = alx - wdot_s[0], aly - wdot_s[1], alz - wdot_s[2]
            tx = tau_f[0] + j00 * ddx + j01 * ddy + j02 * ddz
            ty = tau_f[1] + j10 * ddx + j11 * ddy + j12 * ddz
            tz = tau_f[2] + j20 * ddx + j21 * ddy + j22 * ddz if p.indi_yaw else ndi[2]  # 6.15: NDI yaw
        else:
            tx, ty, tz = ndi
        # INDI residual (health): tau_f - J omega_dot_f - omega x J omega, on the synchronised samples.
        ws0, ws1, ws2 = w_s
        jws = (j00 * ws0 + j01 * ws1 + j02 * ws2, j10 * ws0 + j11 * ws1 + j12 * ws2,
               j20 * ws0 + j21 * ws1 + j22 * ws2)
        res = (tau_f[0] - (j00 * wdot_s[0] + j01 * wdot_s[1] + j02 * wdot_s[2]) - (ws1 * jws[2] - ws2 * jws[1]),
               tau_f[1] - (j10 * wdot_s[0] + j11 * wdot_s[1] + j12 * wdot_s[2]) - (ws2 * jws[0] - ws0 * jws[2]),
               tau_f[2] - (j20 * wdot_s[0] + j21 * wdot_s[1] + j22 * wdot_s[2]) - (ws0 * jws[1] - ws1 * jws[0]))
        # ---- allocation and the thrust map.
        alloc = allocate((f_coll, tx, ty, tz), self.ginv, self.f_min, self.f_max)
        v = voltage if voltage > 1.0 else self.tm.v_ref
        th = alloc.thrust
        # Thrust -> speed (inverse of the static map, 6.17) -> command at the measured voltage, clipped.
        scale = self._vref_over_slope / v
        off = self._off_over_slope
        sq = math.sqrt
        b2, a4, inv2a = tb * tb, 4.0 * ta, 0.5 / ta
        cmds = []
        for f in th:
            k = (-tb + sq(b2 - a4 * (tc - f))) * inv2a if f > 0.0 else k0
            u = k * scale - off
            cmds.append(0.0 if u < 0.0 else (1.0 if u > 1.0 else u))
        cmds = tuple(cmds)
        # A NaN or infinity anywhere propagates into this sum.
        valid = math.isfinite(th[0] + th[1] + th[2] + th[3] + f_coll + tx + ty + tz + cmds[0] + cmds[1] + cmds[2]
                              + cmds[3])
        if not valid:
            cmds = (0.0, 0.0, 0.0, 0.0)
        return ControlOutput(cmds, th, valid, indi_active, aero_active, alloc.saturated, alloc.rp_scale,
                             alloc.yaw_scale, f_coll, res, (aex, aey, aez), (wdx, wdy, wdz), (dw, dx_, dy_, dz_))
