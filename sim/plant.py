"""The X-wing plant: 6-DoF rigid body with rotors, wings, body drag, wind, battery, sensors and faults.

``Plant.step(commands)`` advances one fixed step (1 kHz default). No clocks, sockets or global state: time
is the plant's own ``t``, and every random draw comes from streams seeded by ``PlantConfig.seed``, so
the same seed and inputs give the same run bit for bit.

Integration (thesis eqs 4.8-4.11): translation by the trapezoidal rule on a semi-implicit velocity update
(exact for constant acceleration); rotation by the implicit midpoint rule on the body angular momentum
Pi = J omega with the attitude advanced by the Cayley map of dt * omega_mid. For torque-free motion this
pair conserves the kinetic energy and the world angular momentum R Pi exactly (up to the fixed-point
tolerance), which a plain Euler step does not.

Ground: a flat floor at z = 0. While the vehicle rests on its feet and its forces press it down, it
stays put, level, at its resting height; it leaves as soon as the net vertical force lifts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flight.airframe import AIR_DENSITY_LIMITS, GRAVITY, RHO_AIR, Airframe
from flight.rotation import quat_to_matrix, quat_yaw
from sim.aero import Wings
from sim.battery import Battery
from sim.rotor import Rotors
from sim.sensors import SensorParams, Sensors
from sim.wind import Wind, WindParams


@dataclass(frozen=True)
class PlantConfig:
    dt: float = 0.001
    """Integration step [s]."""
    seed: int = 0
    """Seed of every random stream (sensors, turbulence)."""
    aero: bool = True
    """Wings, body drag and rotor H-force on (False: vacuum, for tests of the rigid body)."""
    ground: bool = True
    """Floor at z = 0."""
    gravity: bool = True
    strips: int | None = None
    """Strips per wing (None: the airframe's)."""
    esc_rate: float = 500.0
    """ESC telemetry rate [Hz]."""
    imu_rate: float = 1000.0
    """IMU sample rate [Hz]: every step at 1 kHz, or a divisor of the step rate (e.g. 500 to match the
    controller directly in lockstep runs)."""
    battery_soc: float = 1.0
    """Initial state of charge [-]."""
    air_density: float = RHO_AIR
    """Air density [kg/m^3]: wings, body drag and rotors (the thrust map holds at RHO_AIR; docs/model.md)."""
    wind: WindParams = field(default_factory=WindParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def __post_init__(self):
        if not (1e-5 <= self.dt <= 0.02):
            raise ValueError(f"dt must be in [1e-5, 0.02] s (got {self.dt})")
        if not (0.0 <= self.battery_soc <= 1.0):
            raise ValueError(f"battery_soc must be in [0, 1] (got {self.battery_soc})")
        lo, hi = AIR_DENSITY_LIMITS
        if not (math.isfinite(self.air_density) and lo <= self.air_density <= hi):
            raise ValueError(f"air_density must be in [{lo:g}, {hi:g}] kg/m^3 (got {self.air_density})")
        if not (1.0 <= self.esc_rate <= 2000.0):
            raise ValueError(f"esc_rate must be in [1, 2000] Hz (got {self.esc_rate})")
        ratio = 1.0 / (self.dt * self.imu_rate) if self.imu_rate > 0 else 0.0
        if not (self.imu_rate > 0 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1):
            raise ValueError(f"imu_rate must divide the step rate {1.0 / self.dt:g} Hz (got {self.imu_rate})")


@dataclass(frozen=True)
class TruthState:
    """Ground truth at one instant (world ENU, body FLU)."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    omega_body: tuple[float, float, float]
    accel_world: tuple[float, float, float]
    """Acceleration over the last step [m/s^2]."""
    motor_krpm: tuple[float, float, float, float]
    motor_thrust: tuple[float, float, float, float]
    wing_force_body: tuple[float, float, float]
    """Total aerodynamic force of the wings, body frame [N]."""
    wind: tuple[float, float, float]
    battery_voltage: float
    battery_current: float
    battery_soc: float
    electrical_power: float
    """Battery output power [W]."""
    energy: float
    """Electrical energy drawn so far [J]."""
    on_ground: bool


def body_drag_coefficients(airframe: Airframe, air_density: float) -> tuple[float, float]:
    """1/2 rho C_D A of the body [kg/m] for air across it (body x, y) and along it (body z).

    The drag is -1/2 rho |v_a| (C_DA_side v_x, C_DA_side v_y, C_DA_axial v_z) in body axes: each component of
    the airspeed meets the area facing it (hub side and motors across, hub face and batteries along z)."""
    b = airframe.params.body
    return 0.5 * air_density * b.drag_area, 0.5 * air_density * b.axial_drag_area


class Plant:
    def __init__(self, airframe: Airframe, config: PlantConfig | None = None):
        self.af = airframe
        self.cfg = config or PlantConfig()
        cfg = self.cfg
        self.dt = cfg.dt
        self.t = 0.0
        self.mass = airframe.mass
        J = airframe.inertia
        self.J = J
        self.Jinv = _inv3(J)
        self._J_flat = tuple(x for row in J for x in row)
        self._Jinv_flat = tuple(x for row in self.Jinv for x in row)
        """J and its inverse row-major, for the per-step rotation (the airframe's inertia is fixed)."""
        rho = cfg.air_density
        self.wings = Wings(airframe, cfg.strips, rho) if (airframe.params.wing is not None and cfg.aero) else None
        self.rotors = Rotors(airframe, rho)
        self.rotors.aero = cfg.aero
        bp = airframe.params.battery
        self.battery = Battery(bp.cells, bp.capacity_mah, bp.internal_resistance, cfg.battery_soc)
        self.avionics_power = bp.avionics_power
        self.wind = Wind(cfg.wind, cfg.seed * 104729 + 11)

        hover_k = airframe.thrust_map.krpm_for_thrust(airframe.hover_thrust)
        self.sensors = Sensors(cfg.sensors, cfg.seed, hover_k)
        self.body_drag = body_drag_coefficients(airframe, rho) if cfg.aero else (0.0, 0.0)
        """1/2 rho C_D A across (body x, y) and along body z [kg/m]."""
        self.g = GRAVITY if cfg.gravity else 0.0
        g = airframe.params.geometry
        self.rest_height = max(0.75 * g.chord + 0.02, 0.08) - airframe.quarter_chord_z
        """CG height when standing on the floor [m]."""
        self.esc_period = 1.0 / cfg.esc_rate
        self._imu_every = int(round(1.0 / (cfg.dt * cfg.imu_rate)))
        self._imu_dt = cfg.dt * self._imu_every
        self._imu_count = self._imu_every - 1
        self._next_esc = 0.0
        # State.
        self.p = [0.0, 0.0, self.rest_height if cfg.ground else 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.q = [1.0, 0.0, 0.0, 0.0]
        self._R = quat_to_matrix(1.0, 0.0, 0.0, 0.0)
        """Rotation matrix of q, row-major, kept in step with q."""
        self.w = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, -self.g]
        self.on_ground = cfg.ground
        self.held_q: list[float] | None = None
        """A forced attitude q_wxyz (sim control ``attitude`` or ``flip``): standing on the floor keeps it."""
        self._ground = cfg.ground
        self.wind_now = (0.0, 0.0, 0.0)
        self.wing_force = (0.0, 0.0, 0.0)
        self.wing_moment = (0.0, 0.0, 0.0)
        self.power = 0.0
        self.energy = 0.0
        self.armed = False
        self.disturbance_torque = (0.0, 0.0, 0.0)
        """Fault/test hook: an external torque on the body, body frame [N m]."""

    @property
    def imu_every(self) -> int:
        """Plant steps per IMU sample (1 at the 1 kHz IMU)."""
        return self._imu_every

    @property
    def rotation(self) -> tuple[float, ...]:
        """Body-to-world rotation matrix, row-major (r00, r01, r02, r10, ..., r22)."""
        return self._R

    # ---- set-up helpers -------------------------------------------------------------------------
    def set_state(self, position=None, velocity=None, q_wxyz=None, omega_body=None) -> None:
        """Place the vehicle (world ENU, body FLU); unspecified parts are kept."""
        for name, val, n in (("position", position, 3), ("velocity", velocity, 3), ("q_wxyz", q_wxyz, 4),
                             ("omega_body", omega_body, 3)):
            if val is not None and (len(val) != n or not all(math.isfinite(x) for x in val)):
                raise ValueError(f"{name}: expected {n} finite numbers (got {val!r})")
        if position is not None:
            self.p = [float(x) for x in position]
        if velocity is not None:
            self.v = [float(x) for x in velocity]
        if q_wxyz is not None:
            n = math.sqrt(sum(x * x for x in q_wxyz))
            self.q = [float(x) / n for x in q_wxyz]
        if omega_body is not None:
            self.w = [float(x) for x in omega_body]
        self._R = quat_to_matrix(*self.q)
        self.on_ground = self.cfg.ground and self.p[2] <= self.rest_height + 1e-9

    def spin_up(self, krpm: float) -> None:
        """Start the rotors at a speed (e.g. trimmed hover) instead of from rest."""
        self.rotors.set_speeds(krpm)

    # ---- the step -------------------------------------------------------------------------------
    def step(self, commands, armed: bool = True) -> None:
        """Advance one step with normalised motor commands u_1..u_4 in [0, 1] (Betaflight order)."""
        u0, u1, u2, u3 = commands
        if not (0.0 <= u0 <= 1.0 and 0.0 <= u1 <= 1.0 and 0.0 <= u2 <= 1.0 and 0.0 <= u3 <= 1.0):
            raise ValueError(f"motor commands must be finite and in [0, 1] (got {tuple(commands)!r})")
        self.armed = armed
        dt = self.dt
        t = self.t
        p, v, w = self.p, self.v, self.w
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._R
        wnd = self.wind
        wind = wnd.constant if wnd.steady else wnd.sample(t, dt)
        self.wind_now = wind
        # Body-frame airspeed v_a = R^T (v - v_w).
        ax_, ay_, az_ = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]
        bx = r00 * ax_ + r10 * ay_ + r20 * az_
        by = r01 * ax_ + r11 * ay_ + r21 * az_
        bz = r02 * ax_ + r12 * ay_ + r22 * az_
        wx, wy, wz = w
        battery = self.battery
        # Forces and moments in the body frame.
        fx, fy, fz, mx, my, mz, p_elec = self.rotors.step(commands, armed, battery.voltage, dt, bx, by, bz, wx, wy, wz)
        wings = self.wings
        if wings is not None:
            afx, afy, afz, amx, amy, amz = wings.forces(bx, by, bz, wx, wy, wz)
            self.wing_force = (afx, afy, afz)
            self.wing_moment = (amx, amy, amz)
            fx += afx
            fy += afy
            fz += afz
            mx += amx
            my += amy
            mz += amz
        dtq = self.disturbance_torque
        mx += dtq[0]
        my += dtq[1]
        mz += dtq[2]
        k_side, k_axial = self.body_drag
        if k_side > 0.0 or k_axial > 0.0:
            speed = math.sqrt(bx * bx + by * by + bz * bz)
            k_side *= speed
            fx -= k_side * bx
            fy -= k_side * by
            fz -= k_axial * speed * bz
        # Battery.
        p_elec += self.avionics_power
        self.power = p_elec
        battery.step(p_elec, dt)
        self.energy += p_elec * dt
        # Translation: world acceleration, trapezoidal position update.
        inv_m = 1.0 / self.mass
        awx = (r00 * fx + r01 * fy + r02 * fz) * inv_m
        awy = (r10 * fx + r11 * fy + r12 * fz) * inv_m
        awz = (r20 * fx + r21 * fy + r22 * fz) * inv_m - self.g
        if self.on_ground and awz <= 0.0:
            self._stand()
        else:
            self.on_ground = False
            vx0, vy0, vz0 = v
            vx1, vy1, vz1 = vx0 + awx * dt, vy0 + awy * dt, vz0 + awz * dt
            px1 = p[0] + 0.5 * (vx0 + vx1) * dt
            py1 = p[1] + 0.5 * (vy0 + vy1) * dt
            pz1 = p[2] + 0.5 * (vz0 + vz1) * dt
            self.a = [awx, awy, awz]
            if self._ground and pz1 <= self.rest_height:
                # Touch-down: the feet stop the vertical motion.
                pz1 = self.rest_height
                self.on_ground = True
                self.a = [awx, awy, (0.0 - vz0) / dt]
                vz1 = 0.0
            self.p = [px1, py1, pz1]
            self.v = [vx1, vy1, vz1]
            self._rotate(mx, my, mz, dt)
        self.t = t + dt
        self._sense()

    def _stand(self) -> None:
        """Standing on the feet: the floor carries the weight, friction holds it (at rest, level, at the resting
        height, the heading kept)."""
        self.a = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.w = [0.0, 0.0, 0.0]
        self.p[2] = self.rest_height
        if self.held_q is not None:  # propped at a forced attitude (sim control), not levelled by the floor
            self.q = list(self.held_q)
        else:
            yaw = quat_yaw(*self.q)
            self.q = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]
        self._R = quat_to_matrix(*self.q)

    def _rotate(self, mx: float, my: float, mz: float, dt: float) -> None:
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._J_flat
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self._Jinv_flat
        wx, wy, wz = self.w
        # Body angular momentum and the implicit midpoint Pi_m = Pi + dt/2 (Pi_m x w_m + tau).
        p0x = j00 * wx + j01 * wy + j02 * wz
        p0y = j10 * wx + j11 * wy + j12 * wz
        p0z = j20 * wx + j21 * wy + j22 * wz
        h = 0.5 * dt
        pmx, pmy, pmz = p0x, p0y, p0z
        omx, omy, omz = wx, wy, wz
        # Fixed point: each pass shrinks the error by ~dt |omega| / 2 (1e-3 at 2 rad/s), so three passes leave
        # ~1e-12 relative; the energy test (1e-6 over 10 s) bounds what this costs.
        for _ in range(3):
            pmx, pmy, pmz = (p0x + h * (pmy * omz - pmz * omy + mx), p0y + h * (pmz * omx - pmx * omz + my),
                             p0z + h * (pmx * omy - pmy * omx + mz))
            omx = i00 * pmx + i01 * pmy + i02 * pmz
            omy = i10 * pmx + i11 * pmy + i12 * pmz
            omz = i20 * pmx + i21 * pmy + i22 * pmz
        p1x, p1y, p1z = 2.0 * pmx - p0x, 2.0 * pmy - p0y, 2.0 * pmz - p0z
        self.w = [i00 * p1x + i01 * p1y + i02 * p1z,
                  i10 * p1x + i11 * p1y + i12 * p1z,
                  i20 * p1x + i21 * p1y + i22 * p1z]
        # Attitude: q <- q (x) cay(dt w_m), i.e. (1, dt w_m / 2) normalised.
        cx, cy, cz = h * omx, h * omy, h * omz
        qw, qx, qy, qz = self.q
        nw = qw - qx * cx - qy * cy - qz * cz
        nx = qx + qw * cx + qy * cz - qz * cy
        ny = qy + qw * cy + qz * cx - qx * cz
        nz = qz + qw * cz + qx * cy - qy * cx
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        nw, nx, ny, nz = nw * inv, nx * inv, ny * inv, nz * inv
        self.q = [nw, nx, ny, nz]
        self._R = quat_to_matrix(nw, nx, ny, nz)

    def _sense(self) -> None:
        t = self.t
        s = self.sensors
        rotors = self.rotors
        self._imu_count += 1
        if self._imu_count >= self._imu_every:
            self._imu_count = 0
            r = self._R
            a = self.a
            ax, ay, az = a[0], a[1], a[2] + self.g
            spec = (r[0] * ax + r[3] * ay + r[6] * az, r[1] * ax + r[4] * ay + r[7] * az,
                    r[2] * ax + r[5] * ay + r[8] * az)
            s.sample_imu(t, self._imu_dt, spec, self.w, rotors.krpm, rotors.angle)
        if t + 1e-9 >= self._next_esc:
            self._next_esc += self.esc_period
            b = self.battery
            s.sample_esc(t, rotors.krpm, b.voltage, b.current)
        # The same tests as inside sample_mocap, so that the call is skipped exactly when it would do nothing.
        if t + 1e-9 >= s.next_mocap or s.mocap_oldest <= t - s.mocap_latency + 1e-9:
            s.sample_mocap(t, self.p, self.q)
        else:
            s.mocap_new = False

    # ---- outputs --------------------------------------------------------------------------------
    def truth(self) -> TruthState:
        b = self.battery
        return TruthState(
            t=self.t, position=tuple(self.p), velocity=tuple(self.v), q_wxyz=tuple(self.q),
            omega_body=tuple(self.w), accel_world=tuple(self.a), motor_krpm=tuple(self.rotors.krpm),
            motor_thrust=tuple(self.rotors.thrust), wing_force_body=self.wing_force, wind=self.wind_now,
            battery_voltage=b.voltage, battery_current=b.current, battery_soc=b.soc,
            electrical_power=self.power, energy=self.energy, on_ground=self.on_ground,
        )  # type: ignore[arg-type]

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy [J]."""
        v, w, J = self.v, self.w, self.J
        jw = [sum(J[i][k] * w[k] for k in range(3)) for i in range(3)]
        return 0.5 * self.mass * sum(x * x for x in v) + 0.5 * sum(w[i] * jw[i] for i in range(3))

    def angular_momentum_world(self) -> tuple[float, float, float]:
        """R J omega about the CG, world frame [kg m^2/s]."""
        w, J = self.w, self.J
        jw = [sum(J[i][k] * w[k] for k in range(3)) for i in range(3)]
        r = quat_to_matrix(*self.q)
        return (r[0] * jw[0] + r[1] * jw[1] + r[2] * jw[2], r[3] * jw[0] + r[4] * jw[1] + r[5] * jw[2],
                r[6] * jw[0] + r[7] * jw[1] + r[8] * jw[2])


def _inv3(m):
    (a, b, c), (d, e, f), (g, h, i) = m
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if abs(det) < 1e-18:
        raise ValueError("inertia tensor is singular")
    inv = 1.0 / det
    return ((inv * (e * i - f * h), inv * (c * h - b * i), inv * (b * f - c * e)),
            (inv * (f * g - d * i), inv * (a * i - c * g), inv * (c * d - a * f)),
            (inv * (d * h - e * g), inv * (b * g - a * h), inv * (a * e - b * d)))
