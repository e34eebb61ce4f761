"""Sensors: IMU (noise, bias random walk, motor vibration), ESC telemetry with delay, mocap pose.

Each noise source draws from its own seeded stream, so one effect switched on or off leaves the others'
samples unchanged, and the same seed gives the same samples bit for bit.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass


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


@dataclass(frozen=True)
class ImuSample:
    t: float
    """Sample time [s]."""
    accel: tuple[float, float, float]
    """Specific force, body FLU [m/s^2] (reads +9.81 on z at rest)."""
    gyro: tuple[float, float, float]
    """Angular rate, body FLU [rad/s]."""


@dataclass(frozen=True)
class EscSample:
    t: float
    """Time the values were measured (before the delay) [s]."""
    rpm: tuple[float, float, float, float]
    """Motor speeds, motors 1..4 [rev/min]."""
    voltage: float
    """Battery voltage [V]."""
    current: float
    """Battery current [A]."""


@dataclass(frozen=True)
class MocapSample:
    t: float
    """Time the pose was captured (before the latency) [s]."""
    position: tuple[float, float, float]
    """World ENU [m]."""
    q_wxyz: tuple[float, float, float, float]
    """Body-to-world attitude."""


class Sensors:
    def __init__(self, params: SensorParams, seed: int, hover_krpm: float):
        self.p = params
        self.rng_imu = random.Random(seed * 7919 + 1)
        self.rng_bias = random.Random(seed * 7919 + 2)
        self.rng_esc = random.Random(seed * 7919 + 3)
        self.rng_mocap = random.Random(seed * 7919 + 4)
        self.accel_bias = [0.0, 0.0, 0.0]
        self.gyro_bias = [0.0, 0.0, 0.0]
        self.inv_hover_k2 = 1.0 / (hover_krpm * hover_krpm)
        self.esc_queue: deque[EscSample] = deque()
        self.mocap_queue: deque[MocapSample] = deque()
        self.mocap_period = 1.0 / params.mocap_rate
        self.next_mocap = 0.0
        self.mocap_lost = False
        """Fault: no mocap samples while set."""
        self.imu: ImuSample | None = None
        self.esc: EscSample | None = None
        self.mocap: MocapSample | None = None
        self.mocap_new = False
        """True for the step on which a new mocap sample arrived."""

    def sample_imu(self, t, dt, accel, gyro, krpm, angles) -> None:
        """IMU from true specific force and rates; vibration from each motor's speed and phase."""
        p = self.p
        if not p.noise:
            self.imu = ImuSample(t, accel, gyro)
            return
        g = self.rng_imu.gauss
        gb = self.rng_bias.gauss
        sa = p.accel_bias_walk * math.sqrt(dt)
        sg = p.gyro_bias_walk * math.sqrt(dt)
        ab, gbias = self.accel_bias, self.gyro_bias
        for i in range(3):
            ab[i] += sa * gb(0.0, 1.0)
            gbias[i] += sg * gb(0.0, 1.0)
        vx = vy = vz = 0.0
        cos, sin = math.cos, math.sin
        for k, ang in zip(krpm, angles, strict=True):
            amp = k * k * self.inv_hover_k2
            c, s = cos(ang), sin(ang)
            vx += amp * c
            vy += amp * s
            vz += amp * (c * s)
        av, gv = p.accel_vibration, p.gyro_vibration
        an, gn = p.accel_noise, p.gyro_noise
        self.imu = ImuSample(
            t,
            (accel[0] + ab[0] + av * vx + an * g(0.0, 1.0),
             accel[1] + ab[1] + av * vy + an * g(0.0, 1.0),
             accel[2] + ab[2] + av * vz + an * g(0.0, 1.0)),
            (gyro[0] + gbias[0] + gv * vy + gn * g(0.0, 1.0),
             gyro[1] + gbias[1] + gv * vx + gn * g(0.0, 1.0),
             gyro[2] + gbias[2] + gn * g(0.0, 1.0)),
        )

    def sample_esc(self, t, krpm, voltage, current) -> None:
        p = self.p
        if p.noise:
            g = self.rng_esc.gauss
            rpm = tuple(max(0.0, 1000.0 * k + p.esc_rpm_noise * g(0.0, 1.0)) for k in krpm)
            voltage += p.esc_voltage_noise * g(0.0, 1.0)
            current += p.esc_current_noise * g(0.0, 1.0)
        else:
            rpm = tuple(1000.0 * k for k in krpm)
        q = self.esc_queue
        q.append(EscSample(t, rpm, voltage, current))  # type: ignore[arg-type]
        while q and q[0].t <= t - p.esc_delay + 1e-9:
            self.esc = q.popleft()

    def sample_mocap(self, t, position, q_wxyz) -> None:
        """Capture a pose when one is due; deliver captured poses once their latency has passed."""
        p = self.p
        self.mocap_new = False
        if t + 1e-9 >= self.next_mocap:
            self.next_mocap += self.mocap_period
            rng = self.rng_mocap
            lost = self.mocap_lost or (p.mocap_dropout > 0.0 and rng.random() < p.mocap_dropout)
            if not lost:
                if p.noise:
                    g = rng.gauss
                    sp, sa = p.mocap_position_noise, 0.5 * p.mocap_attitude_noise
                    pos = (position[0] + sp * g(0.0, 1.0), position[1] + sp * g(0.0, 1.0),
                           position[2] + sp * g(0.0, 1.0))
                    w, x, y, z = q_wxyz
                    ex, ey, ez = sa * g(0.0, 1.0), sa * g(0.0, 1.0), sa * g(0.0, 1.0)
                    # q (x) (1, e): a small body-frame attitude error.
                    qn = (w - x * ex - y * ey - z * ez, x + w * ex + y * ez - z * ey,
                          y + w * ey + z * ex - x * ez, z + w * ez + x * ey - y * ex)
                    n = 1.0 / math.sqrt(sum(c * c for c in qn))
                    quat = (qn[0] * n, qn[1] * n, qn[2] * n, qn[3] * n)
                else:
                    pos, quat = tuple(position), tuple(q_wxyz)
                self.mocap_queue.append(MocapSample(t, pos, quat))  # type: ignore[arg-type]
        q = self.mocap_queue
        while q and q[0].t <= t - p.mocap_latency + 1e-9:
            self.mocap = q.popleft()
            self.mocap_new = True
