"""Sensors: IMU (noise, bias random walk, motor vibration), ESC telemetry with delay, mocap pose.

Each noise source draws from its own seeded stream, so one effect switched on or off leaves the others'
samples unchanged, and the same seed gives the same samples bit for bit. Samples are NamedTuples: immutable
like frozen dataclasses but cheap enough to build a thousand times a second.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from sim.noise import normal_stream, uniform_stream

WALK_EVERY = 10
"""IMU samples per bias random-walk update."""


@dataclass(frozen=True)
class SensorParams:
    noise: bool = True
    """Master switch for every noise, bias and vibration term."""
    accel_noise: float = 0.03
    """Accelerometer white noise per sample [m/s^2]."""
    gyro_noise: float = 0.003
    """Gyro white noise per sample [rad/s]."""
    accel_bias_walk: float = 0.002
    """Accelerometer bias random walk [m/s^2 / sqrt(s)]."""
    gyro_bias_walk: float = 0.0002
    """Gyro bias random walk [rad/s / sqrt(s)]."""
    accel_vibration: float = 0.6
    """Accelerometer vibration amplitude per motor at hover speed [m/s^2] (scales with speed^2)."""
    gyro_vibration: float = 0.02
    """Gyro vibration amplitude per motor at hover speed [rad/s]."""
    esc_delay: float = 0.004
    """ESC telemetry latency [s]."""
    esc_rpm_noise: float = 20.0
    """RPM noise [rev/min]."""
    esc_voltage_noise: float = 0.02
    """Voltage noise [V]."""
    esc_current_noise: float = 0.1
    """Current noise [A]."""
    mocap_rate: float = 200.0
    """Motion-capture rate [Hz]."""
    mocap_latency: float = 0.004
    """Motion-capture latency [s]."""
    mocap_position_noise: float = 0.0005
    """Position noise per axis [m]."""
    mocap_attitude_noise: float = 0.002
    """Attitude noise per axis [rad]."""
    mocap_dropout: float = 0.0
    """Probability that a mocap sample is lost [-]."""

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if isinstance(value, bool):
                continue
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"sensors.{name} must be finite and >= 0 (got {value})")
        if not (1.0 <= self.mocap_rate <= 1000.0):
            raise ValueError(f"sensors.mocap_rate must be in [1, 1000] Hz (got {self.mocap_rate})")
        if self.mocap_dropout > 1.0:
            raise ValueError(f"sensors.mocap_dropout must be in [0, 1] (got {self.mocap_dropout})")


class ImuSample(NamedTuple):
    t: float
    """Sample time [s]."""
    accel: tuple[float, float, float]
    """Specific force, body FLU [m/s^2] (reads +9.81 on z at rest)."""
    gyro: tuple[float, float, float]
    """Angular rate, body FLU [rad/s]."""


class EscSample(NamedTuple):
    t: float
    """Time the values were measured (before the delay) [s]."""
    rpm: tuple[float, float, float, float]
    """Motor speeds, motors 1..4 [rev/min]."""
    voltage: float
    """Battery voltage [V]."""
    current: float
    """Battery current [A]."""


class MocapSample(NamedTuple):
    t: float
    """Time the pose was captured (before the latency) [s]."""
    position: tuple[float, float, float]
    """World ENU [m]."""
    q_wxyz: tuple[float, float, float, float]
    """Body-to-world attitude."""


class Sensors:
    def __init__(self, params: SensorParams, seed: int, hover_krpm: float):
        self.p = params
        self.n_imu = normal_stream(seed * 7919 + 1)
        self.n_bias = normal_stream(seed * 7919 + 2)
        self.n_esc = normal_stream(seed * 7919 + 3)
        self.n_mocap = normal_stream(seed * 7919 + 4)
        self.u_mocap = uniform_stream(seed * 7919 + 5)
        self.accel_bias = [0.0, 0.0, 0.0]
        self.gyro_bias = [0.0, 0.0, 0.0]
        self._walk_dt = -1.0
        self._walk = (0.0, 0.0)
        self._walk_n = 0
        self.inv_hover_k2 = 1.0 / (hover_krpm * hover_krpm)
        self._imu_gains = (params.accel_vibration, params.gyro_vibration, params.accel_noise, params.gyro_noise)
        self.esc_queue: deque[EscSample] = deque()
        self.mocap_queue: deque[MocapSample] = deque()
        self.mocap_period = 1.0 / params.mocap_rate
        self.mocap_latency = params.mocap_latency
        self.next_mocap = 0.0
        """Time of the next pose capture [s]."""
        self.mocap_oldest = math.inf
        """Capture time of the oldest pose still in flight (inf: none) [s]; with :attr:`next_mocap`, it tells
        the plant whether :meth:`sample_mocap` has anything to do this step."""
        self.mocap_lost = False
        """Fault: no mocap samples while set."""
        self.mocap_offset = (0.0, 0.0, 0.0)
        """Fault: a position offset on every mocap sample (a bumped marker, a recalibrated room) [m]."""
        self.imu: ImuSample | None = None
        self.esc: EscSample | None = None
        self.mocap: MocapSample | None = None
        self.mocap_new = False
        """True for the step on which a new mocap sample arrived."""

    def sample_imu(self, t, dt, accel, gyro, krpm, angles) -> None:
        """IMU from true specific force and rates; vibration from each motor's speed and phase."""
        p = self.p
        if not p.noise:
            self.imu = ImuSample(t, accel, (gyro[0], gyro[1], gyro[2]))
            return
        g = self.n_imu
        gb = self.n_bias
        # Bias random walk, advanced every WALK_EVERY samples with the variance of that many steps (the
        # biases drift over seconds; their 10 ms granularity is invisible, and it saves five draws in six).
        ab, gbias = self.accel_bias, self.gyro_bias
        self._walk_n += 1
        if self._walk_n >= WALK_EVERY:
            self._walk_n = 0
            if dt != self._walk_dt:
                self._walk_dt = dt
                self._walk = (p.accel_bias_walk * math.sqrt(dt * WALK_EVERY),
                              p.gyro_bias_walk * math.sqrt(dt * WALK_EVERY))
            sa, sg = self._walk
            ab[0] += sa * gb()
            ab[1] += sa * gb()
            ab[2] += sa * gb()
            gbias[0] += sg * gb()
            gbias[1] += sg * gb()
            gbias[2] += sg * gb()
        # Vibration: each motor shakes at its own phase, with an amplitude growing as its speed squared.
        cos, sin = math.cos, math.sin
        inv = self.inv_hover_k2
        k0, k1, k2, k3 = krpm
        p0, p1, p2, p3 = angles
        a0, a1, a2, a3 = k0 * k0 * inv, k1 * k1 * inv, k2 * k2 * inv, k3 * k3 * inv
        c0, c1, c2, c3 = cos(p0), cos(p1), cos(p2), cos(p3)
        s0, s1, s2, s3 = sin(p0), sin(p1), sin(p2), sin(p3)
        vx = a0 * c0 + a1 * c1 + a2 * c2 + a3 * c3
        vy = a0 * s0 + a1 * s1 + a2 * s2 + a3 * s3
        vz = a0 * (c0 * s0) + a1 * (c1 * s1) + a2 * (c2 * s2) + a3 * (c3 * s3)
        av, gv, an, gn = self._imu_gains
        self.imu = ImuSample(
            t,
            (accel[0] + ab[0] + av * vx + an * g(),
             accel[1] + ab[1] + av * vy + an * g(),
             accel[2] + ab[2] + av * vz + an * g()),
            (gyro[0] + gbias[0] + gv * vy + gn * g(),
             gyro[1] + gbias[1] + gv * vx + gn * g(),
             gyro[2] + gbias[2] + gn * g()),
        )

    def sample_esc(self, t, krpm, voltage, current) -> None:
        p = self.p
        k0, k1, k2, k3 = krpm
        if p.noise:
            g = self.n_esc
            sr = p.esc_rpm_noise
            r0, r1, r2, r3 = (1000.0 * k0 + sr * g(), 1000.0 * k1 + sr * g(), 1000.0 * k2 + sr * g(),
                              1000.0 * k3 + sr * g())
            rpm = (r0 if r0 > 0.0 else 0.0, r1 if r1 > 0.0 else 0.0, r2 if r2 > 0.0 else 0.0,
                   r3 if r3 > 0.0 else 0.0)
            voltage += p.esc_voltage_noise * g()
            current += p.esc_current_noise * g()
        else:
            rpm = (1000.0 * k0, 1000.0 * k1, 1000.0 * k2, 1000.0 * k3)
        q = self.esc_queue
        q.append(EscSample(t, rpm, voltage, current))  # type: ignore[arg-type]
        due = t - p.esc_delay + 1e-9
        while q[0].t <= due:
            self.esc = q.popleft()
            if not q:
                break

    def sample_mocap(self, t, position, q_wxyz) -> None:
        """Capture a pose when one is due; deliver captured poses once their latency has passed."""
        p = self.p
        self.mocap_new = False
        if t + 1e-9 >= self.next_mocap:
            self.next_mocap += self.mocap_period
            lost = self.mocap_lost or (p.mocap_dropout > 0.0 and self.u_mocap() < p.mocap_dropout)
            if not lost:
                if p.noise:
                    g = self.n_mocap
                    sp, sa = p.mocap_position_noise, 0.5 * p.mocap_attitude_noise
                    pos = (position[0] + sp * g(), position[1] + sp * g(), position[2] + sp * g())
                    w, x, y, z = q_wxyz
                    ex, ey, ez = sa * g(), sa * g(), sa * g()
                    # q (x) (1, e): a small body-frame attitude error.
                    qn = (w - x * ex - y * ey - z * ez, x + w * ex + y * ez - z * ey,
                          y + w * ey + z * ex - x * ez, z + w * ez + x * ey - y * ex)
                    n = 1.0 / math.sqrt(sum(c * c for c in qn))
                    quat = (qn[0] * n, qn[1] * n, qn[2] * n, qn[3] * n)
                else:
                    pos, quat = tuple(position), tuple(q_wxyz)
                off = self.mocap_offset
                if off[0] or off[1] or off[2]:
                    pos = (pos[0] + off[0], pos[1] + off[1], pos[2] + off[2])
                self.mocap_queue.append(MocapSample(t, pos, quat))  # type: ignore[arg-type]
        q = self.mocap_queue
        while q and q[0].t <= t - p.mocap_latency + 1e-9:
            self.mocap = q.popleft()
            self.mocap_new = True
        self.mocap_oldest = q[0].t if q else math.inf
