"""The motor/propeller map of thesis figures 8.1-8.2, shared by the simulator and the controller.

Thrust against rotor speed (k in thousands of RPM): T = a k^2 + b k + c, clipped at zero below the
positive root. Speed against normalised command u in [0, 1] at the reference battery voltage:
k = a_u u + b_u. Away from the reference voltage the speed scales with the voltage (a motor's speed
at a given duty cycle is close to proportional to the applied voltage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ThrustMap:
    a: float
    """Quadratic coefficient [N/kRPM^2]."""
    b: float
    """Linear coefficient [N/kRPM]."""
    c: float
    """Constant [N]."""
    rpm_slope: float
    """kRPM per unit command at v_ref [kRPM]."""
    rpm_offset: float
    """kRPM at zero command at v_ref [kRPM]."""
    v_ref: float
    """Battery voltage at which the RPM map holds [V]."""

    @classmethod
    def from_params(cls, rotor) -> ThrustMap:
        a, b, c = rotor.thrust_map
        s, o = rotor.rpm_map
        return cls(a, b, c, s, o, rotor.v_ref)

    @property
    def krpm_zero_thrust(self) -> float:
        """Speed below which the map gives no thrust [kRPM]."""
        disc = self.b * self.b - 4.0 * self.a * self.c
        return max(0.0, (-self.b + math.sqrt(max(disc, 0.0))) / (2.0 * self.a))

    def thrust(self, krpm: float) -> float:
        """Static thrust at speed ``krpm`` [N], never negative."""
        if krpm <= self.krpm_zero_thrust:
            return 0.0
        return (self.a * krpm + self.b) * krpm + self.c

    def krpm_for_thrust(self, thrust: float) -> float:
        """Inverse of :meth:`thrust` (thesis 6.17) [kRPM]; thrust <= 0 maps to the zero-thrust speed."""
        if thrust <= 0.0:
            return self.krpm_zero_thrust
        disc = self.b * self.b - 4.0 * self.a * (self.c - thrust)
        return (-self.b + math.sqrt(disc)) / (2.0 * self.a)

    def krpm_steady(self, command: float, voltage: float) -> float:
        """Steady speed for a command in [0, 1] at battery voltage ``voltage`` [kRPM]."""
        return (self.rpm_slope * command + self.rpm_offset) * (voltage / self.v_ref)

    def command_for_krpm(self, krpm: float, voltage: float) -> float:
        """Command that settles at ``krpm`` at ``voltage``, unclipped [-]."""
        return (krpm * self.v_ref / voltage - self.rpm_offset) / self.rpm_slope

    def command_for_thrust(self, thrust: float, voltage: float) -> float:
        """Command in [0, 1] for a thrust at a voltage, clipped to the command range [-]."""
        u = self.command_for_krpm(self.krpm_for_thrust(thrust), voltage)
        return min(1.0, max(0.0, u))

    def max_thrust(self, voltage: float) -> float:
        """Thrust at full command at ``voltage`` [N]."""
        return self.thrust(self.krpm_steady(1.0, voltage))
