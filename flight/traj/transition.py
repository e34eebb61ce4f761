"""Transitions between hover and wing-borne cruise, planned through the wing model (issue 16).

Below a speed that depends on the airframe (NACA X-wing about 12 m/s, AG25 about 9 m/s) the wing-borne
branch of level flight does not exist, and where it first does, the quad-like branch flies the same speed
30-40 deg less tilted. A reference that simply ramps the speed leaves the controller to jump between the two:
the thrust axis must swing through the stalled angles in between, where the wings' force is not what either
branch expects, and the vehicle gains or loses speed and height while it does.

Here the transition is planned in the tilt instead. The thrust axis follows a target through a critically
damped second-order filter (so it is smooth, with a bounded rate), and the path acceleration is whatever the
wing model says that tilt gives at the present speed with the height held (:meth:`WingModel.along_accel`);
integrating it gives the speed and the position. Every sample is then a flight condition the model can fly at
that instant, through the stalled angles too. Where holding the height would need less than the least
collective (the stalled wings lift more than the weight), the vehicle climbs on that collective and the height
is brought back after. The target is the quad-like branch at the requested acceleration until
:func:`pitch_over_speed`, then the wing-borne branch; a quintic ramp reaches the cruise. The way back brakes on
the wing-borne branch as hard as the least collective allows, to near its fold, then the filter takes the
quad-like branch down to rest.

The result is sampled on a 0.1 s grid and turned into septic Hermite segments (position to jerk continuous at
every knot), so it is a Trajectory like every other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight.airframe import GRAVITY
from flight.control.wingmodel import WingModel, secant_root
from flight.traj.poly import Piecewise

WING_BRANCH_MIN_TILT = math.radians(60.0)
"""A level root above this tilt is the wing-borne branch."""
PITCH_OVER_GAP_DEG = 15.0
"""The pitch-over waits until the wing-borne root lies this far above the middle one [deg]."""
ACCEL = 3.5
"""The path acceleration asked of the quad-like branch, and the cap on braking [m/s^2]."""
TILT_HZ = 3.0
"""The tilt filter's natural frequency [Hz]: a pitch-over or a pitch-back takes about 1.5 / TILT_HZ seconds
(at 2 Hz the NACA X-wing's way up to 14 m/s took 77 m, at 3 Hz 60 m; the AG25's worst error on its way back
from 14 m/s fell from 75 to 12 cm in one seed of four)."""
TILT_HZ_NEAR_START = 2.0
"""The tilt filter's frequency for a cruise less than START_MARGIN above the pitch-over speed [Hz]: there the
wing-borne branch has just begun and the pitch-over comes back down to the cruise; at 3 Hz three seeds of four
of the NACA X-wing at 12 m/s departed, at 2 Hz one."""
START_MARGIN = 1.0
"""[m/s], see TILT_HZ_NEAR_START."""
BRAKE_ACCEL = 3.5
"""The deceleration asked on the way back [m/s^2] (on the wing-borne branch the least collective caps it)."""
BRAKE_SWITCH = "auto"
"""Where the way back leaves the wing-borne branch. "wing": where that branch still exists ``fold_margin``
slower at the braking deceleration (it brakes on its wings at the least collective, under 1 m/s^2 for the
AG25). "quad": at the fastest speed where the quad-like branch exists at the braking deceleration no more than
PITCH_BACK_MAX_DEG below the wing-borne one (the broadside wings then brake) and the pitch-back climbs no more
than HEIGHT_EXCURSION. "auto": "quad" where there is such a speed, else "wing"."""
PITCH_BACK_MAX_DEG = 35.0
"""The largest pitch-back the way back plans [deg]: the NACA X-wing's 38 deg at 14 m/s, flown at 3 Hz, climbed
1.3 m in closed loop; the AG25's 28-32 deg near 11.5 m/s stayed within 15 cm."""
HEIGHT_EXCURSION = 0.10
"""The most a planned pitch-back may climb or sink [m] (issue 16 holds the altitude within 0.2 m)."""


class TransitionError(ValueError):
    """The model cannot fly the asked transition (no wing-borne branch at the speed, or a bound broken)."""


@dataclass(frozen=True)
class Profile:
    """A planned transition along a straight path, sampled uniformly (dt): time, distance, speed,
    acceleration, jerk along the path, height above the start and its rate, the model's thrust-axis tilt
    [rad] and collective [N]."""

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    z: np.ndarray
    vz: np.ndarray
    tilt: np.ndarray
    thrust: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def distance(self) -> float:
        return float(self.s[-1])


def _branch(model: WingModel, mass: float, speed: float, along: float, wing: bool) -> float | None:
    roots = model.level_tilts(speed, mass, along=along)
    if wing:
        return roots[-1] if roots and roots[-1] > WING_BRANCH_MIN_TILT else None
    return roots[0] if roots else None


def _pitch_back_speed(model: WingModel, mass: float, top: float, along: float) -> float | None:
    """The fastest speed at or below ``top`` [m/s] where a quad-like root exists at ``along`` within
    PITCH_BACK_MAX_DEG of the wing-borne one, or None."""
    gap = math.radians(PITCH_BACK_MAX_DEG)
    v = top
    while v > 0.5:
        roots = model.level_tilts(v, mass, along=along)
        if roots and roots[0] < WING_BRANCH_MIN_TILT < roots[-1] and roots[-1] - roots[0] <= gap:
            return v
        v -= 0.1
    return None


def _way_back(f: _Filter, cruise_speed: float, th_c: float, fold_margin: float, switch: str) -> None:
    """From steady cruise to rest (``plan`` with ``decelerate``): braking on the wing-borne branch, the
    pitch-back where BRAKE_SWITCH says, then the tilt filter to the quad-like branch and to rest."""
    model, mass, accel, dt = f.model, f.mass, f.accel, f.dt

    def fly(v_sw: float) -> None:
        f.truncate(0)
        f.start(cruise_speed, th_c)
        f.brake(v_sw)
        f.run(f.v[-1], f.th[-1], (f.th[-1] - f.th[-2]) / dt if len(f.th) > 1 else 0.0, True)

    if switch in ("quad", "auto"):
        v_q = _pitch_back_speed(model, mass, cruise_speed, -accel)
        for v_sw in ([] if v_q is None else np.arange(v_q, max(0.5, v_q - 3.0), -0.25)):
            try:
                fly(float(v_sw))
            except TransitionError:
                continue
            if max(abs(z) for z in f.z) <= HEIGHT_EXCURSION:
                return
        if switch == "quad":
            raise TransitionError(f"no pitch-back from {cruise_speed:.1f} m/s within {PITCH_BACK_MAX_DEG:g} deg "
                                  f"that climbs less than {100 * HEIGHT_EXCURSION:.0f} cm")
    # On the wing-borne branch the rotors brake only down to the least collective: as hard as that allows.
    v_sw = cruise_speed
    while v_sw > 0.5 and _branch(model, mass, v_sw - 0.1 - fold_margin, -accel, True) is not None:
        v_sw -= 0.1
    fly(v_sw)


def wing_borne_tilt(model: WingModel, mass: float, speed: float) -> float | None:
    """The model's wing-borne tilt of steady level flight at ``speed`` [rad], None where the branch is absent."""
    return _branch(model, mass, speed, 0.0, True)


def _tilt_for_thrust(model: WingModel, mass: float, speed: float, thrust: float, tilt: float) -> float | None:
    """The tilt near ``tilt`` at which collective ``thrust`` and the air hold the height at ``speed``."""
    def vertical(th):
        return thrust * math.cos(th) + model.level_force(th, speed)[1] - mass * GRAVITY

    return secant_root(vertical, tilt, 0.3, 1e-6, 8)


def pitch_over_speed(model: WingModel, mass: float, gap_deg: float = PITCH_OVER_GAP_DEG) -> float:
    """The speed for the pitch-over [m/s]: the slowest where the wing-borne tilt of level flight lies ``gap_deg``
    above the unstable middle root (near the branch's fold the two meet, and between them the wings' force
    falls as the tilt grows: the guidance's pitch derivative changes sign there), or where the quad-like
    branch ends, whichever comes first."""
    v = wing_borne_speed(model, mass)
    while v < 40.0:
        roots = model.level_tilts(v, mass)
        if len(roots) < 3 or roots[-1] - roots[-2] >= math.radians(gap_deg):
            return v
        v += 0.05
    return v


def wing_borne_speed(model: WingModel, mass: float) -> float:
    """The slowest steady level flight on the model's wing-borne branch [m/s] (0.05 m/s steps)."""
    v = 1.0
    while v < 40.0:
        if wing_borne_tilt(model, mass, v) is not None:
            return v
        v += 0.05
    raise TransitionError("the wing model has no wing-borne branch below 40 m/s")


def plan(model: WingModel, mass: float, cruise_speed: float, decelerate: bool = False, accel: float = ACCEL,
         settle_rate: float = 1.5, tilt_hz: float | None = None, fold_margin: float = 1.0, thrust_min: float = 1.5,
         dt: float = 0.01, max_time: float = 60.0, brake_switch: str | None = None,
         pitch_over: float | None = None) -> Profile:
    """Hover to ``cruise_speed`` (or, with ``decelerate``, from it back to rest) on a straight path.

    Accelerating: the tilt filter from rest, the quad-like branch at ``accel`` [m/s^2], over onto the
    wing-borne branch at :func:`pitch_over_speed`; once the tilt has settled there, a quintic speed ramp to the
    cruise. Decelerating: braking on the wing-borne branch (:meth:`_Filter.brake`) down to where
    ``brake_switch`` (default BRAKE_SWITCH) leaves it, then the tilt filter back to the quad-like branch and to
    rest, the asked deceleration ``settle_rate`` [1/s] times the speed near the end. ``tilt_hz``: the tilt
    filter's natural frequency [Hz] (default TILT_HZ; a pitch-over takes about 1.5 / tilt_hz seconds). The
    ramp that ends the way up is tried shortest first and raises TransitionError where none keeps within the
    acceleration cap (it never returns a runaway profile). ``pitch_over``: :func:`pitch_over_speed`, when the
    caller already has it (a scan of the model's roots over speed). ``thrust_min``: the least collective the
    plan asks [N]; where level flight at the tilt would need less (the wings past their trim angle lift more
    than the weight) the vehicle climbs, and the height is brought back after."""
    tilt_hz = TILT_HZ if tilt_hz is None else tilt_hz
    brake_switch = BRAKE_SWITCH if brake_switch is None else brake_switch
    th_c = wing_borne_tilt(model, mass, cruise_speed)
    if th_c is None:
        raise TransitionError(f"cruise_speed {cruise_speed:.1f} m/s: the wing model has no wing-borne branch there")
    f = _Filter(model, mass, cruise_speed, accel, settle_rate, tilt_hz, thrust_min, dt, max_time)
    if not decelerate:
        f.run(0.0, 0.0, 0.0, False, pitch_over_speed(model, mass) if pitch_over is None else pitch_over)
        a_end = (f.v[-1] - f.v[-2]) / dt
        # The jerk over the last 50 ms: one step's second difference carries the filter's rounding, and the
        # ramp's quintic scales it with its duration squared.
        j_end = (a_end - (f.v[-6] - f.v[-7]) / dt) / (5.0 * dt)
        n = len(f.t)
        # Shortest first; a ramp that starts at the cap with the filter's jerk must overshoot it, so each
        # length is tried with the jerk and then from zero jerk (a step in jerk the septic knots smooth over).
        tries = [(stretch, j) for stretch in (1.0, 1.5, 2.0, 3.0, 4.0) for j in (j_end, 0.0)]
        for k, (stretch, j) in enumerate(tries):
            try:
                f.ramp(a_end, j, cruise_speed, min_time=stretch * 2.0 / HEIGHT_RATE)
                break
            except TransitionError:
                f.truncate(n)
                if k == len(tries) - 1:
                    raise
    else:
        _way_back(f, cruise_speed, th_c, fold_margin, brake_switch)
    t, v = np.array(f.t), np.array(f.v)
    a = np.gradient(v, t)
    j = np.gradient(a, t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return Profile(t, s, v, a, j, np.array(f.z), np.array(f.vz), np.array(f.th), np.array(f.thrust))


HEIGHT_RATE = 2.0
"""[rad/s]: a height lost or gained in the pitch-over comes back critically damped at this rate."""


class _Filter:
    """The planner's integration: time, speed, height and tilt lists, appended by each phase."""

    def __init__(self, model, mass, cruise_speed, accel, settle_rate, tilt_hz, thrust_min, dt, max_time):
        self.model, self.mass, self.cruise, self.accel = model, mass, cruise_speed, accel
        self.settle, self.w, self.t_min, self.dt, self.max_time = (settle_rate, 2.0 * math.pi * tilt_hz,
                                                                    thrust_min, dt, max_time)
        self.t, self.v, self.z, self.vz, self.th, self.thrust = [], [], [], [], [], []

    def start(self, v: float, th: float) -> None:
        self._push(0.0, v, 0.0, 0.0, th, self.model.thrust_for(th, v, self.mass))

    def _push(self, t, v, z, vz, th, thrust):
        self.t.append(t)
        self.v.append(v)
        self.z.append(z)
        self.vz.append(vz)
        self.th.append(th)
        self.thrust.append(thrust)

    def _forces(self, th: float, v: float, up: float) -> tuple[float, float, float]:
        """(along, up, thrust) at tilt ``th`` and speed ``v``: the height's asked ``up`` where the collective it
        needs is at least the planner's least, else the least collective and what it gives."""
        m, model = self.mass, self.model
        along = model.along_accel(th, v, m, up)
        thrust = model.thrust_for(th, v, m, along, up)
        if thrust >= self.t_min:
            return along, up, thrust
        wx, wz = model.level_force(th, v)
        return (self.t_min * math.sin(th) + wx) / m, (self.t_min * math.cos(th) + wz) / m - GRAVITY, self.t_min

    def run(self, v, th, thd, decelerate, switch_speed=0.0):
        """The tilt through the critically damped filter towards the branch's root at the asked acceleration;
        the path acceleration what the model gives at each tilt. Ends settled on the wing-borne branch
        (accelerating) or at rest, at the starting height."""
        model, mass, dt, w = self.model, self.mass, self.dt, self.w
        accel, settle = self.accel, self.settle
        t0 = self.t[-1] if self.t else 0.0
        z = self.z[-1] if self.z else 0.0
        vz = self.vz[-1] if self.vz else 0.0
        if not self.t:
            self.start(v, th)
        wing = False
        target = th
        if decelerate:
            target = _branch(model, mass, v, -min(accel, settle * v), False)
            if target is None:
                raise TransitionError(f"no quad-like branch at {v:.1f} m/s to slow down on")
        t = 0.0
        step = 0
        while t < self.max_time:
            check = step % 10 == 0  # the branches' existence scanned every 0.1 s, the target continued between
            step += 1
            up_des = -HEIGHT_RATE * HEIGHT_RATE * z - 2.0 * HEIGHT_RATE * vz
            if not decelerate:
                # Towards the cruise, or past it to the pitch-over where that is faster.
                aim = self.cruise if wing else max(self.cruise, switch_speed + 0.2)
                a_des = min(accel, settle * (aim - v))
                if not wing and check and v >= switch_speed:
                    tw = _branch(model, mass, v, a_des, True)
                    if tw is not None:
                        wing, target = True, tw
            else:
                a_des = -min(accel, settle * v)
            vv = max(v, 0.0)
            tgt = model.tilt_near(target, vv, mass, along=a_des, up=up_des)
            if tgt is None:
                tgt = _branch(model, mass, vv, a_des, wing)
            if tgt is not None:
                # The target's own rate, fed forward (on the wing-borne branch a degree of lag is 2-3 m/s^2),
                # except across a jump between branches.
                tgt_rate = (tgt - target) / dt if abs(tgt - target) < 0.01 else 0.0
                target = tgt
            else:
                tgt_rate = 0.0
            # Critically damped: th'' = w^2 (target - th) + 2 w (target' - th')
            thdd = w * w * (target - th) + 2.0 * w * (tgt_rate - thd)
            thd += thdd * dt
            th += thd * dt
            a, az, thrust = self._forces(th, vv, up_des)
            v += a * dt
            vz += az * dt
            z += vz * dt
            t += dt
            self._push(t0 + t, v, z, vz, th, thrust)
            if decelerate:
                if v < 0.01 and abs(a) < 0.02 and abs(thd) < 0.01 and abs(z) < 0.002 and abs(vz) < 0.005:
                    return
            elif wing and abs(th - target) < math.radians(0.2) and abs(thd - tgt_rate) < math.radians(0.5):
                return  # the height comes back on the ramp
        raise TransitionError(f"transition at {self.cruise:.1f} m/s did not settle in {self.max_time:.0f} s")

    def brake(self, v_end: float, lag: float = 0.3) -> None:
        """Slow down on the wing-borne branch to ``v_end``: the asked deceleration ``accel`` where the collective
        stays above the planner's least with 10 % to spare, else what that collective gives, reached through a
        first-order lag ``lag`` [s] (a continuous acceleration); level."""
        model, mass, dt = self.model, self.mass, self.dt
        v, x, t = self.v[-1], self.th[-1], self.t[-1]
        a = 0.0
        t_b = 1.1 * self.t_min
        while v > v_end:
            # The deceleration the least collective gives at this speed, level: the tilt where it balances
            # the weight.
            th_b = _tilt_for_thrust(model, mass, v, t_b, x)
            a_b = -self.accel
            if th_b is not None:
                a_b = max(a_b, (t_b * math.sin(th_b) + model.level_force(th_b, v)[0]) / mass)
            a += (a_b - a) * dt / lag
            x2 = model.tilt_near(x, v, mass, along=a)
            if x2 is None:
                raise TransitionError(f"braking on the wing-borne branch: it ends at {v:.1f} m/s, {a:+.1f} m/s^2")
            x = x2
            v += a * dt
            t += dt
            if t - self.t[0] > self.max_time:
                raise TransitionError(f"braking from {self.cruise:.1f} m/s did not end in {self.max_time:.0f} s")
            self._push(t, v, 0.0, 0.0, x, model.thrust_for(x, v, mass, a))

    def truncate(self, n: int) -> None:
        for lst in (self.t, self.v, self.z, self.vz, self.th, self.thrust):
            del lst[n:]

    def ramp(self, a0, j0, v1, min_time=0.5):
        """A quintic speed ramp from the last sample (a0, j0) to steady flight at v1, no shorter than
        ``min_time`` and as short as keeps |a| within max(accel, |a0|), the tilt continued along the wing-borne
        branch (which must exist throughout, at no less than the planner's least collective), the pitch-over's
        height brought back on the way."""
        model, mass, dt = self.model, self.mass, self.dt
        v0, th0, t0 = self.v[-1], self.th[-1], self.t[-1]
        a_cap = max(self.accel, abs(a0)) + 1e-6
        T = max(min_time, 1.875 * abs(v1 - v0) / a_cap)
        M = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                      [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]], float)
        for _ in range(200):
            # v(tau) = sum c_k tau^k, tau = t / T: value, first and second derivative at both ends.
            c = np.linalg.solve(M, [v0, a0 * T, j0 * T * T, v1, 0.0, 0.0])
            tau = np.linspace(0.0, 1.0, max(2, int(round(T / dt)) + 1))
            v = np.polyval(c[::-1], tau)
            a = np.polyval(np.polyder(c[::-1]), tau) / T
            if np.max(np.abs(a)) <= a_cap:
                break
            T *= 1.05
            if T > self.max_time:
                break
        if np.max(np.abs(a)) > a_cap:
            raise TransitionError(f"no ramp from {v0:.1f} to {v1:.1f} m/s within {a_cap:.1f} m/s^2 "
                                  f"(it starts at {a0:+.1f} m/s^2, {j0:+.1f} m/s^3)")
        x = th0
        z, vz = self.z[-1], self.vz[-1]
        for ti, vi, ai in zip(tau[1:] * T, v[1:], a[1:], strict=True):
            vi, ai = float(vi), float(ai)
            up = -HEIGHT_RATE * HEIGHT_RATE * z - 2.0 * HEIGHT_RATE * vz  # the pitch-over's height back
            x = model.tilt_near(x, vi, mass, along=ai, up=up)
            if x is None:
                raise TransitionError(f"the wing-borne branch ends at {vi:.1f} m/s, {ai:+.1f} m/s^2 on the ramp")
            thrust = model.thrust_for(x, vi, mass, ai, up)
            if thrust < self.t_min:
                raise TransitionError(f"the ramp through {vi:.1f} m/s at {ai:+.1f} m/s^2 needs {thrust:.1f} N, "
                                      f"below the least collective {self.t_min:.1f} N")
            vz += up * dt
            z += vz * dt
            self._push(t0 + ti, vi, z, vz, x, thrust)
        if abs(z) > 0.005 or abs(vz) > 0.01:
            raise TransitionError(f"the ramp to {v1:.1f} m/s is too short to bring the height back ({100 * z:.1f} cm)")


_HERMITE7: np.ndarray | None = None


def _hermite7() -> np.ndarray:
    """Inverse of the map from a septic's coefficients (tau in [0, 1]) to its value and first three
    derivatives at tau = 0 and 1."""
    global _HERMITE7
    if _HERMITE7 is None:
        M = np.zeros((8, 8))
        for d in range(4):
            for j in range(d, 8):
                f = math.factorial(j) / math.factorial(j - d)
                M[d, j] = f if j == d else 0.0
                M[4 + d, j] = f
        _HERMITE7 = np.linalg.inv(M)
    return _HERMITE7


def hermite_segments(t: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray) -> Piecewise:
    """Septic Hermite segments through knots (times t (n,), p, v, a, j (n, 3)): C3 at every knot."""
    T = np.diff(t)
    H = _hermite7()
    c = np.zeros((len(T), 8, 3))
    for i, Ti in enumerate(T):
        rhs = np.stack([p[i], Ti * v[i], Ti ** 2 * a[i], Ti ** 3 * j[i],
                        p[i + 1], Ti * v[i + 1], Ti ** 2 * a[i + 1], Ti ** 3 * j[i + 1]])
        c[i] = H @ rhs
    return Piecewise(T, c)


def hermite3(t: np.ndarray, x: np.ndarray, xd: np.ndarray) -> Piecewise:
    """Cubic Hermite segments of one axis through knots (values x, rates xd at times t)."""
    T = np.diff(t)
    c = np.zeros((len(T), 4, 1))
    x0, x1, d0, d1 = x[:-1], x[1:], xd[:-1] * T, xd[1:] * T
    c[:, 0, 0] = x0
    c[:, 1, 0] = d0
    c[:, 2, 0] = 3 * (x1 - x0) - 2 * d0 - d1
    c[:, 3, 0] = 2 * (x0 - x1) + d0 + d1
    return Piecewise(T, c)


def knots(profile: Profile, step: float = 0.1) -> np.ndarray:
    """Indices of ``profile`` samples about ``step`` seconds apart, first and last included."""
    dt = float(profile.t[1] - profile.t[0])
    k = max(1, int(round(step / dt)))
    idx = list(range(0, len(profile.t), k))
    if idx[-1] != len(profile.t) - 1:
        if len(profile.t) - 1 - idx[-1] < k // 2 and len(idx) > 1:
            idx[-1] = len(profile.t) - 1
        else:
            idx.append(len(profile.t) - 1)
    return np.array(idx)



def wing_cruise(model: WingModel, mass: float, speed: float, distance: float, altitude: float = 2.0,
                start=(0.0, 0.0), accel: float = ACCEL, yaw: str = "follow"):
    """Hover, the planned transition onto the wing-borne branch, ``distance`` metres at ``speed`` along +x, the
    planned transition back, hover: a Trajectory with the planned tilt, ``cruise_window`` and both
    transitions in its metadata."""
    from flight.traj.planner import PlanOptions, _yaw_law
    from flight.traj.trajectory import Trajectory

    v_po = pitch_over_speed(model, mass)
    hz = TILT_HZ if speed >= v_po + START_MARGIN else TILT_HZ_NEAR_START
    up = plan(model, mass, speed, accel=accel, tilt_hz=hz, pitch_over=v_po)
    down = plan(model, mass, speed, decelerate=True, accel=BRAKE_ACCEL, tilt_hz=hz)
    th_c = wing_borne_tilt(model, mass, speed)
    T_cruise = distance / speed
    k = np.linspace(0.0, 1.0, max(2, int(math.ceil(T_cruise / 0.5)) + 1))
    cols = {n: [] for n in ("t", "x", "vx", "ax", "jx", "z", "vz", "az", "jz", "th", "thd")}
    t0 = x0 = 0.0
    for prof in (up, None, down):
        if prof is None:
            part = {"t": k * T_cruise, "x": k * distance, "vx": np.full_like(k, speed), "th": np.full_like(k, th_c)}
            for n in ("ax", "jx", "z", "vz", "az", "jz", "thd"):
                part[n] = np.zeros_like(k)
        else:
            ix = knots(prof)
            az = np.gradient(prof.vz, prof.t)
            part = {"t": prof.t[ix], "x": prof.s[ix], "vx": prof.v[ix].copy(), "ax": prof.a[ix].copy(),
                    "jx": prof.j[ix].copy(), "z": prof.z[ix], "vz": prof.vz[ix], "az": az[ix],
                    "jz": np.gradient(az, prof.t)[ix], "th": prof.tilt[ix],
                    "thd": np.gradient(prof.tilt, prof.t)[ix]}
            # The ends exactly at rest and exactly in steady cruise (the filter's tail is within 0.01 m/s).
            for i in (0, -1):
                part["vx"][i] = 0.0 if abs(part["vx"][i]) < 0.5 * speed else speed
                part["ax"][i] = part["jx"][i] = 0.0
        sl = slice(1, None) if cols["t"] else slice(None)
        for n, arr in part.items():
            arr = np.asarray(arr, float)
            if n == "t":
                arr = arr + t0
            elif n == "x":
                arr = arr + x0
            cols[n].append(arr[sl])
        t0 += float(part["t"][-1])
        x0 += float(part["x"][-1])
    c = {n: np.concatenate(v) for n, v in cols.items()}
    t = c["t"]
    n = len(t)

    def vec(x, z):
        out = np.zeros((n, 3))
        out[:, 0], out[:, 2] = x, z
        return out

    p = vec(c["x"] + start[0], c["z"] + altitude)
    p[:, 1] = start[1]
    position = hermite_segments(t, p, vec(c["vx"], c["vz"]), vec(c["ax"], c["az"]), vec(c["jx"], c["jz"]))
    tilt = hermite3(t, c["th"], c["thd"])
    peak = float(max(abs(up.a).max(), abs(down.a).max()))
    opts = PlanOptions(v_max=speed, a_max=peak, yaw=yaw)
    meta = {"name": "cruise", "builtin": "cruise", "speed": speed, "distance": distance,
            "planner": "xwing wing-borne transition (tilt filter through the wing model)",
            "start": [float(start[0]), float(start[1]), float(altitude)], "yaw": yaw,
            "cruise_window": [up.duration, up.duration + T_cruise],
            "transition": {"up_distance": up.distance, "up_duration": up.duration,
                           "down_distance": down.distance, "down_duration": down.duration,
                           "peak_accel": peak,
                           "height_excursion": float(max(abs(up.z).max(), abs(down.z).max()))}}
    return Trajectory(position, _yaw_law(None, position, opts, yaw), meta, tilt)
