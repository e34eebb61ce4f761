"""The flight controller's own failsafe when its companion (the flight process) goes quiet: level, hold the
heading, descend, disarm on the ground.

A real FC does this by itself (PX4: the offboard-loss action, ``COM_OBL_RC_ACT`` Land or Descend; ArduPilot: the
GCS/companion failsafe to LAND): the companion computer can die or restart, and motors stopped at 1.2 m drop a
2.5 kg vehicle. The FC has no motion capture (that reaches the vehicle through the flight process), so this is
PX4's "Descend": attitude and vertical speed only, the horizontal drift of a level vehicle accepted.

What it reads stands for the FC's own estimator (IMU + barometer): the plant's attitude, body rates and vertical
speed. What it commands goes through the airframe's allocation (thesis 6.18) and thrust map, as the FC's mixer
would. Pure: state in, four motor commands out.
"""

from __future__ import annotations

import math

import numpy as np

from flight.airframe import GRAVITY, Airframe

DESCENT_RATE = 0.5
"""Vertical speed of the descent [m/s] (PX4's MPC_LAND_SPEED default 0.7; slower for a hall)."""
K_VZ = 2.0
"""Vertical-speed gain [1/s]."""
ATT_OMEGA, ATT_ZETA = 8.0, 0.8
"""Attitude loop natural frequency [rad/s] and damping [-]."""
YAW_OMEGA = 3.0
"""Heading loop natural frequency [rad/s] (yaw authority is small)."""
TILT_LIMIT = math.radians(75.0)
"""Beyond this tilt for ``UPSET_TIME`` the FC gives up and disarms (its own attitude-failure check) [rad]."""
UPSET_TIME = 0.5
LANDED_SPEED = 0.15
"""Vertical speed under which the vehicle may be on the ground [m/s]..."""
LANDED_TIME = 0.5
"""... for this long [s] ..."""
DESCENT_MIN = 1.0
"""... once the descent has run this long (at entry a hovering vehicle is still too) [s]."""


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class FcDescend:
    """One engagement of the FC's descent: :meth:`step` per plant step until :attr:`done` (landed or upset)."""

    def __init__(self, airframe: Airframe, q_wxyz, last_commands, voltage: float):
        """``q_wxyz``: the attitude at entry (its heading is held); ``last_commands``: the flight process's
        last, at ``voltage``: under half the weight in all (on the ground, or about to be), the vehicle is landed
        as soon as it is still."""
        self.af = airframe
        tm = airframe.thrust_map
        carried = sum(tm.thrust(tm.krpm_steady(c, voltage)) for c in last_commands)
        idle = carried < 0.5 * airframe.mass * GRAVITY
        self.g_inv = np.linalg.inv(np.array(airframe.allocation_matrix(), float))
        self.J = np.array(airframe.inertia, float)
        self.yaw0 = _yaw(q_wxyz)
        self.idle = idle
        self.t = 0.0
        self._still = 0.0
        self._upset = 0.0
        self.done: str | None = None
        """None while descending; 'landed' or 'upset' when the FC should disarm."""

    def step(self, dt: float, q_wxyz, omega_body, v_up: float, voltage: float) -> tuple[float, ...]:
        self.t += dt
        w, x, y, z = q_wxyz
        # Body z axis in the world (the rotation matrix's third column): its tilt from vertical.
        bz = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        tilt = math.acos(max(-1.0, min(1.0, bz[2])))
        self._upset = self._upset + dt if tilt > TILT_LIMIT else 0.0
        self._still = self._still + dt if abs(v_up) < LANDED_SPEED else 0.0
        if self._upset >= UPSET_TIME:
            self.done = "upset"
        elif self._still >= LANDED_TIME and (self.idle or self.t >= DESCENT_MIN):
            self.done = "landed"
        if self.done:
            return (0.0, 0.0, 0.0, 0.0)
        # Attitude error to level at the held heading, in the body frame: e = 2 sign(qe_w) vec(qe),
        # qe = q_des^-1 (x) q with q_des = (cos(yaw0/2), 0, 0, sin(yaw0/2)).
        cw, sz = math.cos(0.5 * self.yaw0), math.sin(0.5 * self.yaw0)
        ew = cw * w + sz * z
        ex = cw * x + sz * y
        ey = cw * y - sz * x
        ez = cw * z - sz * w
        s = 2.0 if ew >= 0.0 else -2.0
        e = (s * ex, s * ey, s * ez)
        kp = (ATT_OMEGA ** 2, ATT_OMEGA ** 2, YAW_OMEGA ** 2)
        kd = (2 * ATT_ZETA * ATT_OMEGA, 2 * ATT_ZETA * ATT_OMEGA, 2 * ATT_ZETA * YAW_OMEGA)
        alpha = np.array([-kp[i] * e[i] - kd[i] * omega_body[i] for i in range(3)])
        tau = self.J @ alpha
        # Collective along body z for the vertical speed, divided by the tilt's cosine (capped at 60 deg).
        a_up = GRAVITY + K_VZ * (-DESCENT_RATE - v_up)
        thrust = self.af.mass * a_up / max(bz[2], 0.5)
        f = self.g_inv @ np.array([thrust, *tau])
        tm = self.af.thrust_map
        cap = tm.max_thrust(max(voltage, 1e-3))
        return tuple(tm.command_for_thrust(min(max(fi, 0.0), cap), voltage) for fi in f)
