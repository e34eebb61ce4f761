"""LiPo battery: open-circuit voltage against state of charge, internal resistance, sag under load."""

from __future__ import annotations

import math
from bisect import bisect_right

# Per-cell open-circuit voltage of a LiPo at rest against state of charge (0..1) [V];
# a typical discharge curve (flat 3.7-3.9 V plateau, steep knee below 10 %).
SOC_POINTS = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
OCV_POINTS = (3.27, 3.61, 3.69, 3.71, 3.73, 3.77, 3.79, 3.82, 3.87, 3.93, 4.03, 4.20)


def cell_ocv(soc: float) -> float:
    """Open-circuit cell voltage at state of charge ``soc`` (clamped to [0, 1]) [V]."""
    if soc <= 0.0:
        return OCV_POINTS[0]
    if soc >= 1.0:
        return OCV_POINTS[-1]
    i = bisect_right(SOC_POINTS, soc) - 1
    s0, s1 = SOC_POINTS[i], SOC_POINTS[i + 1]
    return OCV_POINTS[i] + (soc - s0) / (s1 - s0) * (OCV_POINTS[i + 1] - OCV_POINTS[i])


_OCV_TABLE = None


def _ocv_table() -> list[float]:
    global _OCV_TABLE
    if _OCV_TABLE is None:
        _OCV_TABLE = [cell_ocv(i / 1000.0) for i in range(1001)] + [OCV_POINTS[-1]]
    return _OCV_TABLE


class Battery:
    """State: state of charge; per step, the load power gives current, terminal voltage and drain."""

    def __init__(self, cells: int, capacity_mah: float, resistance: float, soc: float = 1.0):
        self.cells = cells
        self.capacity_c = capacity_mah * 3.6  # coulombs
        self.resistance = resistance
        self.soc = soc
        self._tab = _ocv_table()
        self.current = 0.0
        """Last current [A]."""
        self.voltage = cells * cell_ocv(soc)
        """Last terminal voltage [V]."""
        self.drain_extra = 0.0
        """Extra current drawn (a fault: a leaking or damaged pack) [A]."""
        self.used_coulombs = 0.0

    def ocv(self) -> float:
        """Open-circuit voltage [V] (table on a 0.1 % grid of state of charge, linear in between)."""
        x = self.soc * 1000.0
        if x <= 0.0:
            return self.cells * OCV_POINTS[0]
        i = int(x)
        if i >= 1000:
            return self.cells * OCV_POINTS[-1]
        tab = self._tab
        return self.cells * (tab[i] + (x - i) * (tab[i + 1] - tab[i]))

    def step(self, power: float, dt: float) -> float:
        """Draw ``power`` [W] for ``dt`` [s]; returns the terminal voltage [V]."""
        e = self.ocv()
        r = self.resistance
        if r > 0.0:
            disc = e * e - 4.0 * r * power
            i = (e - math.sqrt(disc)) / (2.0 * r) if disc > 0.0 else e / (2.0 * r)
        else:
            i = power / e
        i += self.drain_extra
        v = e - i * r
        self.current = i
        self.voltage = v
        dq = i * dt
        self.used_coulombs += dq
        soc = self.soc - dq / self.capacity_c
        self.soc = soc if soc > 0.0 else 0.0
        return v
