"""State estimator: mocap pose (200 Hz, noisy, delayed) fused with the IMU into p, v, R, omega.

A complementary filter with delay compensation, in plain floats:
- predict at the IMU rate: q <- q (x) exp((gyro - b_g) dt), v <- v + (R (accel - b_a) + g) dt, p <- p + v dt;
- a mocap sample carries its capture time; it is compared with the estimate *at that time* (kept in a short
  history), and the innovation corrects the current state: position and velocity with second-order gains
  (natural frequency ``pos_bandwidth_hz``, damping 0.7), attitude with ``att_gain`` and the gyro and
  accelerometer biases with slow integral gains;
- omega is the bias-corrected gyro.
The estimate is flagged invalid until the first mocap sample and when none has arrived for
``mocap_timeout`` seconds (the supervisor acts on that).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from flight.airframe import GRAVITY


def _turned(qw, qx, qy, qz, hx, hy, hz) -> list[float]:
    """q (x) (1, h) normalised: q turned by the small body-frame rotation vector 2 h."""
    nw = qw - qx * hx - qy * hy - qz * hz
    nx = qx + qw * hx + qy * hz - qz * hy
    ny = qy + qw * hy + qz * hx - qx * hz
    nz = qz + qw * hz + qx * hy - qy * hx
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return [nw * inv, nx * inv, ny * inv, nz * inv]


@dataclass(frozen=True)
class EstimatorParams:
    pos_bandwidth_hz: float = 6.0
    """Natural frequency of the position/velocity correction [Hz]."""
    damping: float = 0.8
    att_gain: float = 8.0
    """Attitude correction rate [1/s]."""
    gyro_bias_gain: float = 0.5
    """[1/s^2]."""
    accel_bias_gain: float = 2.0
    """[1/s^3]."""
    mocap_timeout: float = 0.1
    """Estimate invalid after this long without mocap [s]."""
    history: float = 0.25
    """How far back the estimate is kept for delayed samples [s]; older samples are dropped."""

    def __post_init__(self):
        for k, v in self.__dict__.items():
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"estimator.{k} must be finite and > 0 (got {v})")


class Estimator:
    def __init__(self, params: EstimatorParams | None = None):
        self.prm = params or EstimatorParams()
        w = 2.0 * math.pi * self.prm.pos_bandwidth_hz
        self.l1 = 2.0 * self.prm.damping * w
        self.l2 = w * w
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.q = [1.0, 0.0, 0.0, 0.0]
        self.w = (0.0, 0.0, 0.0)
        self.bg = [0.0, 0.0, 0.0]
        self.ba = [0.0, 0.0, 0.0]
        self.t = 0.0
        self.t_mocap = -math.inf
        self.initialised = False
        self.hist: deque = deque()
        self.pending: deque = deque()
        """Mocap poses that arrived before the IMU stream reached their capture time."""
        self.last_innovation = 0.0
        """Distance of the last fused pose from the estimate at its capture time [m]."""

    @property
    def valid(self) -> bool:
        return self.initialised and (self.t - self.t_mocap) <= self.prm.mocap_timeout

    def predict(self, t: float, gyro, accel) -> None:
        """Propagate to time ``t`` with one IMU sample (body rates [rad/s], specific force [m/s^2])."""
        dt = t - self.t
        self.t = t
        if not self.initialised:
            return
        if dt <= 0.0 or dt > 0.1:
            dt = 0.0
        bg, ba = self.bg, self.ba
        wx, wy, wz = gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2]
        self.w = (wx, wy, wz)
        qw, qx, qy, qz = self.q
        # Specific force to world with the attitude at the start of the step.
        ax, ay, az = accel[0] - ba[0], accel[1] - ba[1], accel[2] - ba[2]
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        awx = (1.0 - 2.0 * (yy + zz)) * ax + 2.0 * (qx * qy - qw * qz) * ay + 2.0 * (qx * qz + qw * qy) * az
        awy = 2.0 * (qx * qy + qw * qz) * ax + (1.0 - 2.0 * (xx + zz)) * ay + 2.0 * (qy * qz - qw * qx) * az
        awz = (2.0 * (qx * qz - qw * qy) * ax + 2.0 * (qy * qz + qw * qx) * ay + (1.0 - 2.0 * (xx + yy)) * az
               - GRAVITY)
        p, v = self.p, self.v
        vx, vy, vz = v
        px = p[0] + (vx + 0.5 * awx * dt) * dt
        py = p[1] + (vy + 0.5 * awy * dt) * dt
        pz = p[2] + (vz + 0.5 * awz * dt) * dt
        p[0], p[1], p[2] = px, py, pz
        v[0], v[1], v[2] = vx + awx * dt, vy + awy * dt, vz + awz * dt
        q = _turned(qw, qx, qy, qz, 0.5 * wx * dt, 0.5 * wy * dt, 0.5 * wz * dt)
        self.q = q
        hist = self.hist
        hist.append((t, px, py, pz, q[0], q[1], q[2], q[3]))
        oldest = t - self.prm.history
        while hist[0][0] < oldest:
            hist.popleft()
        pending = self.pending
        while pending and pending[0][0] <= t + 1e-9:
            self.correct(*pending.popleft())

    def correct(self, t_capture: float, position, q_wxyz) -> float | None:
        """Fuse a mocap pose captured at ``t_capture`` (world ENU position, body->world attitude).

        Returns the innovation (distance from the estimate at the capture time) [m], or None when the pose
        is older than the kept history (too late to use: dropped, not mistaken for a divergence) or newer
        than the IMU propagation (it is held and fused once the IMU stream has caught up: over separate
        links, mocap can overtake a delayed IMU burst).
        """
        if self.initialised and t_capture > self.t + 1e-6:
            self.pending.append((t_capture, tuple(position), tuple(q_wxyz)))
            return None
        if not self.initialised:
            self.p = list(position)
            self.v = [0.0, 0.0, 0.0]
            self.q = list(q_wxyz)
            self.initialised = True
            self.t_mocap = t_capture
            self.hist.clear()
            return 0.0
        dt = t_capture - self.t_mocap if self.t_mocap > -math.inf else 0.005
        dt = min(max(dt, 1e-4), 0.05)
        self.t_mocap = t_capture
        # The estimate at the capture time.
        ref = None
        for h in reversed(self.hist):
            if h[0] <= t_capture + 1e-9:
                ref = h
                break
        if ref is None:
            if self.hist and t_capture < self.hist[0][0]:
                return None  # older than the history: too late
            ref = (self.t, *self.p, *self.q)
        ex, ey, ez = position[0] - ref[1], position[1] - ref[2], position[2] - ref[3]
        k1, k2 = self.l1 * dt, self.l2 * dt
        p, v = self.p, self.v
        p[0] += k1 * ex
        p[1] += k1 * ey
        p[2] += k1 * ez
        v[0] += k2 * ex
        v[1] += k2 * ey
        v[2] += k2 * ez
        # Accelerometer bias (body) from the velocity innovation, rotated into the body frame.
        qw, qx, qy, qz = self.q
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        kb = self.prm.accel_bias_gain * dt
        # R^T e
        bx = (1.0 - 2.0 * (yy + zz)) * ex + 2.0 * (qx * qy + qw * qz) * ey + 2.0 * (qx * qz - qw * qy) * ez
        by = 2.0 * (qx * qy - qw * qz) * ex + (1.0 - 2.0 * (xx + zz)) * ey + 2.0 * (qy * qz + qw * qx) * ez
        bz = 2.0 * (qx * qz + qw * qy) * ex + 2.0 * (qy * qz - qw * qx) * ey + (1.0 - 2.0 * (xx + yy)) * ez
        self.ba[0] -= kb * bx
        self.ba[1] -= kb * by
        self.ba[2] -= kb * bz
        # Attitude: small rotation from the estimate at capture to the measurement, body frame.
        rw, rx, ry, rz = ref[4], ref[5], ref[6], ref[7]
        mw, mx, my, mz = q_wxyz
        # e = ref^-1 (x) meas
        ew = rw * mw + rx * mx + ry * my + rz * mz
        exq = rw * mx - rx * mw - ry * mz + rz * my
        eyq = rw * my + rx * mz - ry * mw - rz * mx
        ezq = rw * mz - rx * my + ry * mx - rz * mw
        if ew < 0.0:
            exq, eyq, ezq = -exq, -eyq, -ezq
        dx, dy, dz = 2.0 * exq, 2.0 * eyq, 2.0 * ezq  # rotation vector (small)
        ka = min(1.0, self.prm.att_gain * dt)
        self.q = _turned(qw, qx, qy, qz, 0.5 * ka * dx, 0.5 * ka * dy, 0.5 * ka * dz)
        kg = self.prm.gyro_bias_gain * dt
        self.bg[0] -= kg * dx
        self.bg[1] -= kg * dy
        self.bg[2] -= kg * dz
        self.last_innovation = math.sqrt(ex * ex + ey * ey + ez * ez)
        return self.last_innovation
