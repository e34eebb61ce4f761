"""A brisk vertical move in lockstep: the autopilot stops where the reference stops (the allocator's lower bound).

Braking a 1 m/s climb of 0.3 m (0.53 g both ways, a reference the planner accepts) the collective falls to a
few newtons. The allocator used to raise it to keep its roll/pitch spread; the extra thrust pushed the vehicle
on up, the controller asked for less, the allocator raised it again: 1.6 m (NACA X-wing) and 2.3 m (quad) past
the end, then the crash detector. Now roll/pitch give way at the lower bound (flight/control/allocation.py)."""

from __future__ import annotations

import pytest

from flight.airframe import get_airframe
from flight.traj import builtins
from flight.traj.feasibility import check
from sim.lab.mission import LockstepMission


@pytest.mark.parametrize("airframe", ["quad", "xwing-naca0015"])
def test_a_brisk_climb_stops_at_its_end(airframe, record_property):
    m = LockstepMission(airframe, seed=0)
    m.airborne()
    here = tuple(m.ap.est.p)
    end = (here[0], here[1], here[2] + 0.3)
    leg = builtins.goto(here, end, 1.0, 0.0)
    report = check(leg, get_airframe(airframe))
    assert not report.violations and report.peak_accel_g > 0.5  # flyable, and brisk
    m.order("load", leg)
    m.order("start")
    z_max, t0 = 0.0, m.t
    while m.t - t0 < 3.0:
        m.tick()
        z_max = max(z_max, m.plant.p[2])
    record_property("overshoot_cm", round(100 * (z_max - end[2]), 2))
    assert z_max - end[2] < 0.03  # measured 0.7-0.8 cm (1.6-2.3 m before)
    assert abs(m.plant.p[2] - end[2]) < 0.03 and m.mode.name == "HOLD"  # holding (measured 1.8-2.0 cm low)
