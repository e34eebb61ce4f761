"""Rotors: first-order speed lag, thrust map with voltage dependence, tilt, H-force, power and torque.

Per motor and step (plain floats):
- speed k [kRPM] relaxes towards k_ss = (a_u u + b_u) V / V_ref with time constant tau (exact discretisation);
- thrust T = T_map(k) (thesis fig 8.1, static) times the axial-inflow factor 1 - J/J_0 (J = v_a/(n D), the
  advance ratio, J_0 where the thrust vanishes; capped at 1.25 in descent) times (1 - thrust loss) for the
  motor-fault option. The controller knows only the static map: in fast flight along the thrust axis the
  real thrust at a given RPM is lower, one of the unmodelled effects INDI must absorb;
- H-force: -c_H T v_edge, the drag of the disc in edgewise flow (v_edge: the local airspeed in the disc plane);
- power from momentum theory: the induced velocity v_i solves Glauert's
  v_i sqrt(v_e^2 + (v_a + v_i)^2) = T / (2 rho A) with v_a the speed along the thrust axis;
  P_shaft = T (v_a + v_i) (not below 0) + P_profile, with P_profile = (1/FM - 1) T_s^1.5 / sqrt(2 rho A)
  (1 + 4.65 mu^2) where T_s is the static thrust at the current speed (so profile power grows as Omega^3),
  and in hover P_shaft = T^1.5 / (FM sqrt(2 rho A)) exactly;
- reaction torque (P_shaft / Omega + I_r dOmega/dt) along the tilted thrust axis, sign by spin direction.
"""

from __future__ import annotations

import math

from flight.airframe import RHO_AIR, Airframe

KRPM_TO_RAD_S = 1000.0 * 2.0 * math.pi / 60.0
TWO_PI = 2.0 * math.pi


def induced_velocity(thrust: float, v_axial: float, v_edge: float, area: float, guess: float = -1.0) -> float:
    """Glauert induced velocity [m/s] for thrust [N] with axial and edgewise inflow [m/s]; Newton steps.

    ``guess`` < 0 starts from the hover value. Valid outside the vortex-ring state; clamped to [0, 4 v_h].
    """
    if thrust <= 0.0:
        return 0.0
    c = thrust / (2.0 * RHO_AIR * area)
    vh = math.sqrt(c)
    v = vh if guess < 0.0 else guess
    for _ in range(30):
        u = v_axial + v
        s = math.sqrt(v_edge * v_edge + u * u)
        f = v * s - c
        df = s + (v * u / s if s > 1e-9 else 0.0)
        step = f / df if df > 1e-9 else 0.0
        v -= step
        if v < 0.0:
            v = 0.0
        if abs(step) < 1e-9 * (vh + 1.0):
            break
    return min(v, 4.0 * vh)


class Rotors:
    """The four rotors of an airframe and their state (speeds, induced velocities, phases)."""

    def __init__(self, airframe: Airframe):
        rp = airframe.params.rotor
        self.tm = airframe.thrust_map
        self.k0 = self.tm.krpm_zero_thrust
        self.tau = rp.time_constant
        self.area = airframe.rotor_area
        self.tip_radius = 0.5 * rp.prop_diameter
        self.k_profile = (1.0 / rp.figure_of_merit - 1.0) / math.sqrt(2.0 * RHO_AIR * self.area)
        self.inv_2rhoa = 1.0 / (2.0 * RHO_AIR * self.area)
        self.c_h = rp.h_force_coeff
        self.i_r = rp.rotor_inertia
        self.inv_eta = 1.0 / rp.motor_esc_efficiency
        # Inflow factor 1 - v_a / (J0 n D) = 1 - v_a * inflow_k / k with k in kRPM (0: off).
        j0 = rp.zero_thrust_advance_ratio
        self.inflow_k = 0.0 if j0 <= 0.0 else 1.0 / (j0 * rp.prop_diameter * 1000.0 / 60.0)
        self.geom = tuple((m.position, m.thrust_axis, m.spin) for m in airframe.motors)
        self._motors = tuple((i, *pos, *axis, spin) for i, (pos, axis, spin) in enumerate(self.geom))
        """Per motor (index, position x y z, thrust axis x y z, spin), flat for the per-step loop."""
        tm = self.tm
        self._map = (tm.a, tm.b, tm.c, self.k0, tm.v_ref, tm.rpm_slope, tm.rpm_offset)
        """The thrust and speed maps' constants (the map is frozen)."""
        self.inv_tip = 1.0 / self.tip_radius
        self.krpm = [0.0, 0.0, 0.0, 0.0]
        self.v_induced = [0.0, 0.0, 0.0, 0.0]
        self.angle = [0.0, 0.0, 0.0, 0.0]
        self.thrust = [0.0, 0.0, 0.0, 0.0]
        self.shaft_power = [0.0, 0.0, 0.0, 0.0]
        self.thrust_loss = [0.0, 0.0, 0.0, 0.0]
        """Fault: fraction of each motor's thrust lost (0 healthy, 1 no thrust)."""
        self.aero = True
        """False: no H-force (aerodynamic damping off); power uses hover inflow."""
        self._lag_dt = -1.0
        self._lag = 0.0

    def krpm_for_thrust(self, thrust: float, v_axial: float) -> float:
        """Speed [kRPM] at which a rotor gives ``thrust`` [N] with axial inflow ``v_axial`` [m/s]."""
        tm = self.tm
        if thrust <= 0.0:
            return tm.krpm_zero_thrust
        k = tm.krpm_for_thrust(thrust)
        if self.inflow_k <= 0.0:
            return k
        lo, hi = tm.krpm_zero_thrust, max(k, 1.0)
        while self._thrust_at(hi, v_axial) < thrust and hi < 1e3:
            hi *= 1.5
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self._thrust_at(mid, v_axial) < thrust:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def _thrust_at(self, k: float, v_axial: float) -> float:
        t = self.tm.thrust(k)
        if t <= 0.0 or self.inflow_k <= 0.0:
            return t
        fac = 1.0 - v_axial * self.inflow_k / k
        return t * min(max(fac, 0.0), 1.25)

    def set_speeds(self, krpm: float) -> None:
        """Start every rotor spinning at ``krpm`` (e.g. trimmed hover)."""
        for i in range(4):
            self.krpm[i] = krpm

    def step(self, commands, spinning: bool, voltage: float, dt: float,
             vx: float, vy: float, vz: float, wx: float, wy: float, wz: float):
        """Advance the speeds and return (force, moment) on the body [N, N m] and electrical power [W].

        (vx, vy, vz): body velocity relative to the air; (wx, wy, wz): body rates.
        """
        if dt != self._lag_dt:
            self._lag_dt = dt
            self._lag = 1.0 - math.exp(-dt / self.tau)
        lag = self._lag
        ta, tb, tc, k0, v_ref, slope, offset = self._map
        vscale = voltage / v_ref
        sqrt = math.sqrt
        to_rad = KRPM_TO_RAD_S
        k_prof, inv2 = self.k_profile, self.inv_2rhoa
        c_h, i_r, aero = self.c_h, self.i_r, self.aero
        krpm, vind, thrusts, powers, loss, angles = (self.krpm, self.v_induced, self.thrust,
                                                     self.shaft_power, self.thrust_loss, self.angle)
        inv_tip = self.inv_tip
        inflow_k = self.inflow_k
        fx = fy = fz = mx = my = mz = 0.0
        p_total = 0.0
        two_pi = TWO_PI
        for i, px, py, pz, tx, ty, tz, spin in self._motors:
            k_old = krpm[i]
            k_ss = (slope * commands[i] + offset) * vscale if spinning else 0.0
            k = k_old + (k_ss - k_old) * lag
            krpm[i] = k
            omega = k * to_rad
            angles[i] = (angles[i] + spin * omega * dt) % two_pi
            t_static = ((ta * k + tb) * k + tc) if k > k0 else 0.0
            # Local air velocity at the rotor: v + omega x p.
            lx = vx + wy * pz - wz * py
            ly = vy + wz * px - wx * pz
            lz = vz + wx * py - wy * px
            va = lx * tx + ly * ty + lz * tz
            ex, ey, ez = lx - va * tx, ly - va * ty, lz - va * tz
            ve = sqrt(ex * ex + ey * ey + ez * ez)
            if not aero:
                va = ve = 0.0
            t = t_static * (1.0 - loss[i])
            if t > 0.0 and inflow_k > 0.0:
                fac = 1.0 - va * inflow_k / k
                t *= 0.0 if fac < 0.0 else (1.25 if fac > 1.25 else fac)
            thrusts[i] = t
            # Force: thrust along the axis, H-force against the edgewise flow.
            h = c_h * t if aero else 0.0
            rfx, rfy, rfz = t * tx - h * ex, t * ty - h * ey, t * tz - h * ez
            fx += rfx
            fy += rfy
            fz += rfz
            if t > 0.0:
                # Glauert inflow: one Newton step a tick from the last tick's value (quadratic convergence
                # and a 1 ms step keep it within 1e-6 of the root in flight; trim iterates to convergence).
                c = t * inv2
                v = vind[i]
                if v <= 0.0:
                    v = sqrt(c)
                u = va + v
                s = sqrt(ve * ve + u * u)
                v -= (v * s - c) / (s + v * u / s if s > 1e-9 else 1.0)
                if v < 0.0:
                    v = 0.0
                vind[i] = v
                mu = ve * inv_tip / omega if omega > 1.0 else 0.0
                p_ind = t * (va + v)
                p = (p_ind if p_ind > 0.0 else 0.0) + k_prof * t_static * sqrt(t_static) * (1.0 + 4.65 * mu * mu)
            else:
                vind[i] = 0.0
                p = k_prof * t_static * sqrt(t_static)
            powers[i] = p
            p_total += p
            q = (p / omega if omega > 1.0 else 0.0) + i_r * (k - k_old) * to_rad / dt
            q *= spin
            mx += py * rfz - pz * rfy + q * tx
            my += pz * rfx - px * rfz + q * ty
            mz += px * rfy - py * rfx + q * tz
        return fx, fy, fz, mx, my, mz, p_total * self.inv_eta
