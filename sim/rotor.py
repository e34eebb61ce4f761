"""Rotors: first-order speed lag, thrust map with voltage dependence, tilt, H-force, power and torque.

Per motor and step (plain floats):
- speed k [kRPM] relaxes towards k_ss = (a_u u + b_u) V / V_ref with time constant tau (exact discretisation);
- thrust T = T_0 (V_p - v_a - v_i) / (V_p - v_h0): blade-element theory's thrust of an ideally twisted
  (constant-pitch) prop, C_T ~ theta_tip - lambda, normalised by the static map. T_0 = T_map(k) (1 - thrust
  loss) is the static thrust at this speed (thesis fig 8.1; the loss is the motor-fault option), V_p = J_0 n D
  the pitch speed (J_0 the advance ratio where axial inflow cancels the thrust), v_h0 = sqrt(T_0 / (2 rho A))
  the static induced velocity and v_i the Glauert induced velocity below (the last tick's: the fixed point
  converges at a rate v_h / (2 (V_p - v_h)) < 0.5 a tick). In hover v_i = v_h0 and T = T_0 exactly; axial
  inflow lowers the thrust to zero at J_0, less than linearly in J (v_i falls with it); edgewise flow lowers
  v_i and raises the thrust at a given RPM ("translational lift"). Clamped to [0, 1.5 T_0] (fast descent).
  The thrust map's pitch speed must stay above 1.2 v_h0 at every speed (checked). The controller knows only
  the static map: in fast flight the real thrust at a given RPM differs, one of the unmodelled effects INDI
  must absorb;
- H-force: -c_H T v_edge, the drag of the disc in edgewise flow (v_edge: the local airspeed in the disc plane);
- power from momentum theory: the induced velocity v_i solves Glauert's
  v_i sqrt(v_e^2 + (v_a + v_i)^2) = T / (2 rho A) with v_a the speed along the thrust axis;
  P_shaft = T (v_a + v_i) (not below 0) + P_profile, with P_profile = (1/FM - 1) T_s^1.5 / sqrt(2 rho A)
  (1 + 4.65 mu^2) where T_s is the static thrust at the current speed (so profile power grows as Omega^3),
  and in hover P_shaft = T^1.5 / (FM sqrt(2 rho A)) exactly;
- reaction torque (P_shaft / Omega + I_r dOmega/dt) along the tilted thrust axis, sign by spin direction;
- electrical power per motor from a DC motor's losses: iron and friction P_0 = I_0 (10 V) (Omega / Omega_10)^1.5
  (the datasheet's no-load current at 10 V, Omega_10 = Kv 10 V; hysteresis grows with the field's frequency,
  eddy currents with its square), the current I = (Q + P_0 / Omega) / K_t (K_t = 60 / (2 pi Kv), Q the shaft
  torque) and copper I^2 R; the ESC passes P / eta_ESC and loses a fixed switching power while the motor
  spins. The spin-up energy is taken back in braking (regenerative ESCs), so it is not counted. At hover
  this is the 0.78 the constant efficiency used to assume; in the 12 m/s wing-borne cruise (1.25 N a prop)
  0.69 (docs/model.md).

Air density: the thrust map and the figure of merit hold at ``RHO_AIR`` (where they were measured); at another
density the static thrust at a speed scales with rho / RHO_AIR and the momentum-theory terms use rho.
"""

from __future__ import annotations

import math

from flight.airframe import RHO_AIR, Airframe

KRPM_TO_RAD_S = 1000.0 * 2.0 * math.pi / 60.0
TWO_PI = 2.0 * math.pi


def induced_velocity(thrust: float, v_axial: float, v_edge: float, area: float, guess: float = -1.0,
                     air_density: float = RHO_AIR) -> float:
    """Glauert induced velocity [m/s] for thrust [N] with axial and edgewise inflow [m/s]; Newton steps.

    ``guess`` < 0 starts from the hover value. Valid outside the vortex-ring state; clamped to [0, 4 v_h].
    """
    if thrust <= 0.0:
        return 0.0
    c = thrust / (2.0 * air_density * area)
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

    def __init__(self, airframe: Airframe, air_density: float = RHO_AIR):
        rp = airframe.params.rotor
        self.tm = airframe.thrust_map
        self.air_density = air_density
        self.density_ratio = air_density / RHO_AIR
        """Static thrust at a speed over the map's (the map holds at RHO_AIR)."""
        self.k0 = self.tm.krpm_zero_thrust
        self.tau = rp.time_constant
        self.area = airframe.rotor_area
        self.tip_radius = 0.5 * rp.prop_diameter
        self.k_profile = (1.0 / rp.figure_of_merit - 1.0) / math.sqrt(2.0 * air_density * self.area)
        self.inv_2rhoa = 1.0 / (2.0 * air_density * self.area)
        self.c_h = rp.h_force_coeff
        self.i_r = rp.rotor_inertia
        self.kt = 60.0 / (2.0 * math.pi * rp.motor_kv)
        """Motor torque constant [N m / A] (= back-EMF per rad/s)."""
        omega_10 = 10.0 / self.kt
        iron = rp.motor_no_load_current * 10.0 / (omega_10 * math.sqrt(omega_10))
        self._motor = (1.0 / self.kt, iron, rp.motor_resistance, 1.0 / rp.esc_efficiency, rp.esc_fixed_power)
        """The loss model's constants: 1 / K_t, P_0 / Omega^1.5, R, 1 / eta_ESC, the ESC's fixed loss."""
        self.current = [0.0, 0.0, 0.0, 0.0]
        """Each motor's current in the last step [A]."""
        # Pitch speed V_p = J0 n D = k / inflow_k with k in kRPM (inflow_k 0: the static map only).
        j0 = rp.zero_thrust_advance_ratio
        self.inflow_k = 0.0 if j0 <= 0.0 else 1.0 / (j0 * rp.prop_diameter * 1000.0 / 60.0)
        if self.inflow_k > 0.0:
            self._check_pitch_speed(airframe)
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

    def _check_pitch_speed(self, airframe: Airframe) -> None:
        """The blade-element factor needs a pitch speed above the static induced velocity at every speed the
        motor reaches (up to 30 % above the map's reference voltage): else the prop would stall in hover."""
        tm = self.tm
        k_top = (tm.rpm_slope + tm.rpm_offset) * 1.3
        for j in range(1, 41):
            k = tm.krpm_zero_thrust + (k_top - tm.krpm_zero_thrust) * j / 40.0
            vp, vh = k / self.inflow_k, math.sqrt(self.static_thrust(k) * self.inv_2rhoa)
            if vp < 1.2 * vh:
                j0 = airframe.params.rotor.zero_thrust_advance_ratio
                raise ValueError(
                    f"{airframe.name}: rotor.zero_thrust_advance_ratio {j0}"
                    f" gives a pitch speed of {vp:.1f} m/s at {k:.1f} kRPM, below 1.2 x the static induced velocity"
                    f" {vh:.1f} m/s: raise it (or 0 for the static map only)")

    def static_thrust(self, k: float) -> float:
        """Thrust [N] of a healthy rotor at ``k`` [kRPM] without inflow, at this air density."""
        return self.tm.thrust(k) * self.density_ratio

    def inflow_factor(self, k: float, t0: float, v_axial: float, v_induced: float) -> float:
        """Thrust over the static thrust ``t0`` [N] at speed ``k`` [kRPM] with axial inflow and induced
        velocity [m/s] (blade element, ideal twist; clamped to [0, 1.5]; 1 without inflow modelling)."""
        if self.inflow_k <= 0.0 or t0 <= 0.0:
            return 1.0
        vp = k / self.inflow_k
        fac = (vp - v_axial - v_induced) / (vp - math.sqrt(t0 * self.inv_2rhoa))
        return 0.0 if fac < 0.0 else (1.5 if fac > 1.5 else fac)

    def steady_thrust(self, k: float, v_axial: float, v_edge: float = 0.0) -> float:
        """Thrust [N] of a healthy rotor held at ``k`` [kRPM] in steady inflow (axial, edgewise [m/s]): the
        fixed point T = T_0 f(v_i(T)), by bisection."""
        t0 = self.static_thrust(k)
        if t0 <= 0.0 or self.inflow_k <= 0.0:
            return t0
        lo, hi = 0.0, 1.5 * t0
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            vi = induced_velocity(mid, v_axial, v_edge, self.area, air_density=self.air_density)
            if mid < t0 * self.inflow_factor(k, t0, v_axial, vi):
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def krpm_for_thrust(self, thrust: float, v_axial: float, v_edge: float = 0.0) -> float:
        """Speed [kRPM] at which a healthy rotor gives ``thrust`` [N] in steady inflow (axial, edgewise [m/s])."""
        tm = self.tm
        if thrust <= 0.0:
            return tm.krpm_zero_thrust
        k = tm.krpm_for_thrust(thrust / self.density_ratio)
        if self.inflow_k <= 0.0:
            return k
        vi = induced_velocity(thrust, v_axial, v_edge, self.area, air_density=self.air_density)

        def made(kk: float) -> float:  # thrust at kk with the inflow this thrust induces
            t0 = self.static_thrust(kk)
            return t0 * self.inflow_factor(kk, t0, v_axial, vi) if t0 > 0.0 else 0.0

        lo, hi = tm.krpm_zero_thrust, max(k, 1.0)
        while made(hi) < thrust and hi < 1e3:
            hi *= 1.5
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if made(mid) < thrust:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def set_speeds(self, krpm: float) -> None:
        """Start every rotor spinning at ``krpm`` (e.g. trimmed hover)."""
        for i in range(4):
            self.krpm[i] = krpm

    def _speed_lag(self, dt: float) -> float:
        """The speed lag's gain per step ``dt`` [s]: k += (k_ss - k) (1 - exp(-dt / tau)), exact for a constant
        k_ss; kept for the next step of the same ``dt``."""
        self._lag_dt = dt
        self._lag = 1.0 - math.exp(-dt / self.tau)
        return self._lag

    def step(self, commands, spinning: bool, voltage: float, dt: float,
             vx: float, vy: float, vz: float, wx: float, wy: float, wz: float):
        """Advance the speeds and return (force, moment) on the body [N, N m] and electrical power [W].

        (vx, vy, vz): body velocity relative to the air; (wx, wy, wz): body rates.
        """
        lag = self._lag if dt == self._lag_dt else self._speed_lag(dt)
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
        rho_r = self.density_ratio
        inv_kt, iron, r_m, inv_esc, esc_fixed = self._motor
        currents = self.current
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
            t_static = ((ta * k + tb) * k + tc) * rho_r if k > k0 else 0.0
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
            if t > 0.0 and inflow_k > 0.0 and aero:
                # Blade element with the last tick's induced velocity (see the module docstring).
                vp = k / inflow_k
                vh = sqrt(t * inv2)
                v = vind[i]
                fac = (vp - va - (v if v > 0.0 else vh)) / (vp - vh)
                t *= 0.0 if fac < 0.0 else (1.5 if fac > 1.5 else fac)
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
            q_shaft = p / omega if omega > 1.0 else 0.0
            q = q_shaft + i_r * (k - k_old) * to_rad / dt
            if spinning:
                # The motor's input: the shaft torque plus the iron loss's torque P_0 / Omega through K_t,
                # copper, then the ESC's losses. The spin-up torque is left out: braking, complementary-PWM
                # ESCs return the rotor's energy (docs/model.md says what that leaves out).
                q_m = q_shaft + iron * sqrt(omega)
                amps = q_m * inv_kt
                currents[i] = amps
                p_total += (q_m * omega + amps * amps * r_m) * inv_esc + esc_fixed
            else:
                currents[i] = 0.0
            q *= spin
            mx += py * rfz - pz * rfy + q * tx
            my += pz * rfx - px * rfz + q * ty
            mz += px * rfy - py * rfx + q * tz
        return fx, fy, fz, mx, my, mz, p_total
