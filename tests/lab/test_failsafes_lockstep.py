"""The failsafes in lockstep: the autopilot the flight process runs (flight/autopilot.py) against the plant, with
arming, takeoff, the modes and the supervisor in the loop (sim/lab/mission.py), the same faults, thresholds and
extent as the real-time SITL tests of tests/system/test_sitl.py, on the plant's clock: each takes a fraction of
its real-time twin's wall time (the landing after a failsafe is the mocap-loss test's and the first test's)."""

from __future__ import annotations

import math
import time

import pytest

from flight.autopilot import SUPERVISE_PERIOD
from flight.supervisor import Mode, SupervisorParams
from flight.traj import builtins
from flight.traj.feasibility import Geofence
from sim.lab.mission import LockstepMission

LATE = SUPERVISE_PERIOD + 0.004
"""How late a failsafe may act after its timeout: one supervisor period and two 500 Hz ticks [s]."""


@pytest.fixture
def mission(record_property):
    t0 = time.perf_counter()
    m = LockstepMission(seed=1)
    m.airborne()
    yield m
    wall = time.perf_counter() - t0
    record_property("sim_seconds", round(m.t, 3))
    record_property("wall_seconds", round(wall, 3))
    record_property("realtime_factor", round(m.t / wall, 2))


def texts(m: LockstepMission, word: str) -> list[str]:
    return [text for _, _, text in m.events if word in text]


def test_takeoff_holds_at_a_metre_and_lands_on_the_spot(mission):
    m = mission
    p = m.plant.p
    assert abs(p[2] - (m.plant.rest_height + 1.0)) < 0.1 and math.hypot(p[0], p[1]) < 0.05, p
    assert m.command("land").accepted
    assert m.until(lambda: m.mode == Mode.DISARMED, 15.0), m.events[-3:]
    assert m.on_ground() and math.hypot(m.plant.p[0], m.plant.p[1]) < 0.1
    assert not [e for e in m.events if e[1] == "failsafe"]


def test_gcs_heartbeat_loss_holds_within_half_a_second_then_lands_after_5_s(mission):
    m = mission
    m.gcs_lost = True
    last_beat = m.ap.gcs_t
    assert m.until(lambda: m.mode == Mode.FAILSAFE_HOLD, 2.0)
    assert m.first(Mode.FAILSAFE_HOLD) - last_beat <= 0.5 + LATE  # the 0.5 s timeout
    assert m.until(lambda: m.mode == Mode.FAILSAFE_LAND, 7.0)
    assert m.first(Mode.FAILSAFE_LAND) - last_beat == pytest.approx(5.5 + LATE / 2, abs=LATE / 2)


def test_gcs_back_before_the_landing_stays_in_hold(mission):
    m = mission
    m.gcs_lost = True
    assert m.until(lambda: m.mode == Mode.FAILSAFE_HOLD, 2.0)
    m.run_for(1.0)
    m.gcs_lost = False
    m.run_for(6.0)
    assert m.mode == Mode.FAILSAFE_HOLD and m.first(Mode.FAILSAFE_LAND) is None  # latched: the operator decides
    assert abs(m.plant.p[2] - (m.plant.rest_height + 1.0)) < 0.15


def test_mocap_loss_lands_blind_and_disarms_on_the_floor(mission):
    m = mission
    last = m.ap.mocap_t
    m.mocap_lost = True
    assert m.until(lambda: m.mode == Mode.FAILSAFE_LAND, 1.0)
    assert 0.25 <= m.first(Mode.FAILSAFE_LAND) - last <= 0.25 + LATE  # the 250 ms estimate timeout
    assert m.until(lambda: m.mode == Mode.DISARMED, 20.0), m.events[-3:]
    assert m.on_ground()
    assert math.hypot(m.plant.p[0], m.plant.p[1]) < 1.0  # a blind descent on the IMU drifts, but not far


@pytest.mark.parametrize(("drain", "latch", "below"), [(60.0, "battery_low", 3.5), (180.0, "battery_critical", 3.3)])
def test_battery_low_and_critical_in_flight_land(drain, latch, below):
    m = LockstepMission(seed=2, battery_soc=0.22)
    m.airborne()
    m.battery_drain = drain  # a failing pack: the voltage sags
    assert m.until(lambda: m.mode == Mode.FAILSAFE_LAND, 10.0), m.ap.sup.latched
    assert latch in m.ap.sup.latched
    word = latch.split("_")[1]
    (text,) = texts(m, f"battery {word} (")[:1]
    cell = float(text.split(f"battery {word} (")[1].split(" V/cell")[0])
    assert cell < below  # below its threshold, after the 1 s filter


def test_geofence_breach_holds_then_lands_after_2_s():
    m = LockstepMission(seed=3, geofence=Geofence.box(-1.0, -1.0, 0.0, 1.0, 1.0, 3.0))
    m.airborne()
    p = m.plant.p
    line = builtins.line(start=tuple(m.ap.est.p), end=(p[0] + 2.0, p[1], p[2]), v_max=1.0, a_max=1.0)
    assert m.command("load", line).accepted and m.command("start").accepted
    assert m.until(lambda: m.mode == Mode.FAILSAFE_HOLD, 10.0), m.mode
    assert m.ap.est.p[0] > 1.0  # outside: the breach, not something else
    assert m.until(lambda: m.mode == Mode.FAILSAFE_LAND, 5.0)
    assert m.first(Mode.FAILSAFE_LAND) - m.first(Mode.FAILSAFE_HOLD) == pytest.approx(2.0, abs=0.005)


def test_fc_link_loss_lands_and_the_motors_stop(mission):
    m = mission
    m.fc_link_lost = True
    last = m.ap.imu_t
    assert m.until(lambda: m.mode == Mode.FAILSAFE_LAND, 1.0)
    assert m.first(Mode.FAILSAFE_LAND) - last <= 0.5 + 0.005
    assert texts(m, "FC link lost")
    assert m.until(m.on_ground, 3.0)  # nothing reaches the motors: it falls


def test_a_motor_fault_that_flips_the_vehicle_cuts_the_motors_and_disarms(mission):
    m = mission
    m.motor_loss(1, 1.0)
    t0 = m.t
    assert m.until(lambda: m.mode in (Mode.KILLED, Mode.DISARMED), 3.0), m.events[-3:]
    assert m.t - t0 < 1.0 and texts(m, "crash")
    assert m.fc_commands == (0.0, 0.0, 0.0, 0.0) and not m.fc_armed


def test_arming_is_refused_with_its_reasons_and_nothing_spins():
    m = LockstepMission(seed=4, battery_soc=0.02, supervisor=SupervisorParams())
    m.mocap_lost = True
    m.run_for(0.5)
    r = m.command("arm")
    assert not r.accepted
    reasons = " ".join(r.failing)
    assert "battery" in reasons and "estimate" in reasons, r.failing
    m.run_for(0.5)
    assert not m.fc_armed and m.plant.rotors.krpm == pytest.approx((0.0,) * 4)
