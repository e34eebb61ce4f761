"""Steady level flight: attitude, motor thrusts and power at an airspeed, from the plant's own models.

The vehicle flies along world +x at ``speed`` in still air. Its attitude is R = R_y(pitch) R_x(roll)
R_z(-heading): ``heading`` is the flight direction seen in the body frame (0: along body x, between the two
front arms; 45 deg for the +-45 deg X: along an arm), ``pitch`` tilts the thrust axis forward and ``roll``
leans it sideways. Six equations (world force, body moment) in six unknowns (pitch, roll, f_1..f_4) are
solved by Newton's method from every sign change of the longitudinal force found by scanning the pitch.

At a fixed heading the level-flight equilibria are isolated points; an airframe may have several (a
quad-like low-tilt branch with the wings broadside and a wing-borne branch with the thrust axis pitched
far forward). The one-parameter family of steady attitudes is the heading: :func:`heading_curve`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.airframe import GRAVITY, RHO_AIR, Airframe
from sim.aero import Wings
from sim.plant import body_drag_coefficients
from sim.rotor import Rotors, induced_velocity


class TrimError(ValueError):
    """Bad trim request (speed or heading out of range)."""


@dataclass(frozen=True)
class TrimPoint:
    """One steady level-flight condition."""

    airframe: str
    speed: float
    """Airspeed [m/s]."""
    heading_deg: float
    """Flight direction in the body frame [deg]."""
    pitch_deg: float
    """Forward tilt of the thrust axis [deg]."""
    roll_deg: float
    """Sideways lean [deg]."""
    tilt_deg: float
    """Angle of the thrust axis from the vertical [deg]."""
    wing_alpha_deg: tuple[float, ...]
    """Angle of attack of each wing at mid span, motors 1..4 [deg] (empty without wings)."""
    wing_lift: float
    """Vertical (world z) force of the wings [N]."""
    lift_share: float
    """wing_lift / weight [-]."""
    wing_drag: float
    """Force of the wings against the flight direction [N]."""
    motor_thrust: tuple[float, float, float, float]
    """Per-motor thrust [N]."""
    motor_command: tuple[float, float, float, float]
    """Per-motor command at the reference voltage [-] (may exceed 1 where infeasible)."""
    total_thrust: float
    electrical_power: float
    """Battery power including avionics [W]."""
    energy_per_metre: float
    """Electrical energy per metre flown [J/m] (inf at zero speed)."""
    feasible: bool
    """Every motor within [0, max thrust]."""

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


class Trimmer:
    """Evaluates forces for an attitude and thrusts, and solves for equilibria."""

    def __init__(self, airframe: Airframe, air_density: float = RHO_AIR):
        self.af = airframe
        self.air_density = air_density
        self.wings = Wings(airframe, air_density=air_density) if airframe.params.wing is not None else None
        self.rotors = Rotors(airframe, air_density)
        self.tm = airframe.thrust_map
        self.body_drag = body_drag_coefficients(airframe, air_density)
        self.weight = airframe.mass * GRAVITY

    @staticmethod
    def attitude(pitch: float, roll: float, heading: float) -> np.ndarray:
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        ch, sh = math.cos(-heading), math.sin(-heading)
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        rz = np.array([[ch, -sh, 0], [sh, ch, 0], [0, 0, 1]])
        return ry @ rx @ rz

    def loads(self, speed: float, heading: float, pitch: float, roll: float, thrusts):
        """World force residual [N], body moment [N m], electrical power [W], wing force (world) [N]."""
        R = self.attitude(pitch, roll, heading)
        vb = R.T @ np.array([speed, 0.0, 0.0])
        bx, by, bz = float(vb[0]), float(vb[1]), float(vb[2])
        rot = self.rotors
        cmds = []
        for i, f in enumerate(thrusts):
            axis = self.af.motors[i].thrust_axis
            va = bx * axis[0] + by * axis[1] + bz * axis[2]
            ve = math.sqrt(max(bx * bx + by * by + bz * bz - va * va, 0.0))
            k = rot.krpm_for_thrust(max(float(f), 0.0), va, ve)
            rot.krpm[i] = k
            cmds.append((k - self.tm.rpm_offset) / self.tm.rpm_slope)
            rot.v_induced[i] = induced_velocity(max(float(f), 0.0), va, ve, self.af.rotor_area,
                                                air_density=self.air_density)
        fx, fy, fz, mx, my, mz, p_elec = rot.step(cmds, True, self.tm.v_ref, 1.0, bx, by, bz, 0.0, 0.0, 0.0)
        # Negative requested thrust is not physical: keep the residual continuous for Newton.
        for i, f in enumerate(thrusts):
            if f < 0.0:
                a = self.af.motors[i].thrust_axis
                fx, fy, fz = fx + f * a[0], fy + f * a[1], fz + f * a[2]
        wing_world = np.zeros(3)
        if self.wings is not None:
            wfx, wfy, wfz, wmx, wmy, wmz = self.wings.forces(bx, by, bz, 0.0, 0.0, 0.0)
            fx, fy, fz = fx + wfx, fy + wfy, fz + wfz
            mx, my, mz = mx + wmx, my + wmy, mz + wmz
            wing_world = R @ np.array([wfx, wfy, wfz])
        k_side, k_axial = self.body_drag
        fx, fy, fz = fx - k_side * speed * bx, fy - k_side * speed * by, fz - k_axial * speed * bz
        f_world = R @ np.array([fx, fy, fz]) - np.array([0.0, 0.0, self.weight])
        p_elec += self.af.params.battery.avionics_power
        return f_world, np.array([mx, my, mz]), p_elec, wing_world, cmds

    def _residual(self, speed, heading, x):
        f, m, *_ = self.loads(speed, heading, x[0], x[1], x[2:])
        return np.concatenate([f / self.weight, m / (self.weight * 0.1)])

    def _newton(self, speed, heading, x0, iters=40):
        x = np.array(x0, float)
        for _ in range(iters):
            r = self._residual(speed, heading, x)
            if np.max(np.abs(r)) < 1e-9:
                return x, True
            J = np.empty((6, 6))
            for j in range(6):
                h = 1e-6 * (1.0 if j < 2 else max(1.0, abs(x[j])))
                xp = x.copy()
                xp[j] += h
                J[:, j] = (self._residual(speed, heading, xp) - r) / h
            try:
                dx = np.linalg.solve(J, -r)
            except np.linalg.LinAlgError:
                return x, False
            # Damped step: keep angle changes under 10 deg a step.
            scale = min(1.0, math.radians(10.0) / max(abs(dx[0]), abs(dx[1]), 1e-12))
            x = x + scale * dx
        r = self._residual(speed, heading, x)
        return x, bool(np.max(np.abs(r)) < 1e-7)

    def _point(self, speed, heading, x) -> TrimPoint:
        f, m, p, wing_world, cmds = self.loads(speed, heading, x[0], x[1], x[2:])
        R = self.attitude(x[0], x[1], heading)
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, R[2, 2]))))
        alphas = tuple(math.degrees(a) for a in self.wings.alpha_mid) if self.af.has_wings else ()
        thrusts = tuple(float(v) for v in x[2:])
        fmax = self.af.max_thrust
        return TrimPoint(
            airframe=self.af.name, speed=speed, heading_deg=math.degrees(heading),
            pitch_deg=math.degrees(x[0]), roll_deg=math.degrees(x[1]), tilt_deg=tilt,
            wing_alpha_deg=alphas, wing_lift=float(wing_world[2]), lift_share=float(wing_world[2]) / self.weight,
            wing_drag=float(-wing_world[0]), motor_thrust=thrusts,  # type: ignore[arg-type]
            motor_command=tuple(cmds), total_thrust=float(sum(thrusts)), electrical_power=p,  # type: ignore[arg-type]
            energy_per_metre=p / speed if speed > 0 else math.inf,
            feasible=all(-1e-6 <= t <= fmax + 1e-6 for t in thrusts),
        )

    def equilibria(self, speed: float, heading_deg: float = 0.0) -> list[TrimPoint]:
        """Every level-flight equilibrium found at this speed and heading, sorted by tilt."""
        if not (math.isfinite(speed) and 0.0 <= speed <= 40.0):
            raise TrimError(f"speed must be in [0, 40] m/s (got {speed})")
        if not math.isfinite(heading_deg) or abs(heading_deg) > 360.0:
            raise TrimError(f"heading must be in [-360, 360] deg (got {heading_deg})")
        heading = math.radians(heading_deg)
        t0 = self.af.hover_thrust
        if speed < 1e-3:
            x, ok = self._newton(speed, heading, [0.0, 0.0, t0, t0, t0, t0])
            return [self._point(speed, heading, x)] if ok else []
        # Scan pitch with equal thrusts chosen for vertical balance; find sign changes of the x force.
        starts = []
        prev = None
        for deg in np.arange(0.0, 110.1, 0.5):
            pitch = math.radians(deg)
            f0, *_ = self.loads(speed, heading, pitch, 0.0, [1.0] * 4)
            f1, *_ = self.loads(speed, heading, pitch, 0.0, [2.0] * 4)
            a = f1 - f0  # force change per +1 N on every motor
            if abs(a[2]) < 1e-9:
                continue
            per_motor = 1.0 - f0[2] / a[2]
            rx = f0[0] + (per_motor - 1.0) * a[0]
            if prev is not None and np.sign(rx) != np.sign(prev[1]):
                starts.append((pitch, per_motor))
            prev = (pitch, rx)
        found: list[TrimPoint] = []
        for pitch, per_motor in starts:
            x, ok = self._newton(speed, heading, [pitch, 0.0] + [per_motor] * 4)
            if not ok or not (-0.01 <= x[0] <= math.radians(115.0)):
                continue
            pt = self._point(speed, heading, x)
            if all(abs(pt.pitch_deg - q.pitch_deg) > 0.05 or abs(pt.roll_deg - q.roll_deg) > 0.05 for q in found):
                found.append(pt)
        return sorted(found, key=lambda p: p.tilt_deg)

    def best(self, speed: float, heading_deg: float = 0.0) -> TrimPoint | None:
        """The minimum-power feasible equilibrium (None when none exists)."""
        pts = [p for p in self.equilibria(speed, heading_deg) if p.feasible]
        return min(pts, key=lambda p: p.electrical_power) if pts else None


def trim(airframe: Airframe, speed: float, heading_deg: float = 0.0,
         air_density: float = RHO_AIR) -> TrimPoint | None:
    return Trimmer(airframe, air_density).best(speed, heading_deg)


def sweep(airframe: Airframe, speeds, heading_deg: float = 0.0,
          air_density: float = RHO_AIR) -> list[TrimPoint | None]:
    tr = Trimmer(airframe, air_density)
    return [tr.best(float(v), heading_deg) for v in speeds]


def heading_curve(airframe: Airframe, speed: float, headings_deg,
                  air_density: float = RHO_AIR) -> list[TrimPoint | None]:
    """Minimum-power trim against the flight direction seen in the body frame."""
    tr = Trimmer(airframe, air_density)
    return [tr.best(speed, float(h)) for h in headings_deg]
