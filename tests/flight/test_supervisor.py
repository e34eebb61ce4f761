"""Supervisor: arming checks and every failsafe against its threshold, with a fake clock."""

import math

import pytest

from flight.supervisor import Action, Mode, Supervisor, SupervisorInputs, SupervisorParams


def inputs(t, **kw):
    """A healthy vehicle on the ground at time t; override any field."""
    base = dict(fc_heartbeat_t=t, imu_t=t, rpm_t=t, estimate_valid=True, estimate_t=t, position=(0.0, 0.0, 0.2),
                velocity=(0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0), innovation=0.001, battery_voltage=24.6, cells=6,
                gcs_heartbeat_t=t, inside_geofence=True, trajectory_loaded=False, trajectory_valid=False,
                controller_finite=True, reference_done=False)
    base.update(kw)
    return SupervisorInputs(**base)


def airborne(sup, t=0.0):
    """Arm, take off and reach hold at 1.5 m."""
    assert sup.command(t, "arm", inputs(t)).accepted
    assert sup.command(t, "takeoff", inputs(t)).accepted
    sup.update(t + 0.1, inputs(t + 0.1, position=(0, 0, 1.5), reference_done=True))
    assert sup.mode == Mode.HOLD
    return t + 0.1


def run_until(sup, t0, make, limit, dt=0.002):
    """Step the supervisor with inputs make(t) until the mode changes; return the time it took."""
    start = sup.mode
    t = t0
    while t < t0 + limit:
        t += dt
        sup.update(t, make(t))
        if sup.mode != start:
            return t - t0
    return math.inf


def test_arming_refused_with_every_failing_reason_mocap_missing_and_battery_low():
    sup = Supervisor()
    t = 10.0
    r = sup.command(t, "arm", inputs(t, estimate_valid=False, estimate_t=None, battery_voltage=6 * 3.55))
    assert not r.accepted and sup.mode == Mode.DISARMED
    assert any(f.startswith("estimate:") for f in r.failing)
    assert any(f.startswith("battery: 3.55 V per cell, below the arming minimum 3.70 V") for f in r.failing)
    assert len(r.failing) == 2
    everything = inputs(t, fc_heartbeat_t=None, imu_t=None, rpm_t=None, estimate_valid=False, battery_voltage=20.0,
                        inside_geofence=False, position=(0, 0, 1.0), velocity=(1, 0, 0), gcs_heartbeat_t=None,
                        trajectory_loaded=True)
    r = sup.command(t, "arm", everything)
    names = [f.split(":")[0] for f in r.failing]
    assert names == ["fc_link", "imu", "rpm", "estimate", "battery", "geofence", "ground", "still", "gcs", "trajectory"]
    assert sup.command(t, "arm", inputs(t)).accepted and sup.mode == Mode.ARMED


def test_gcs_heartbeat_lost_holds_within_half_a_second_then_lands_after_5_s():
    sup = Supervisor()
    t = airborne(sup)
    last = t
    dt_hold = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.5), gcs_heartbeat_t=last), 2.0)
    assert sup.mode == Mode.FAILSAFE_HOLD
    assert dt_hold <= 0.5 + 0.005
    dt_land = run_until(sup, t + dt_hold, lambda tt: inputs(tt, position=(0, 0, 1.5), gcs_heartbeat_t=last), 10.0)
    assert sup.mode == Mode.FAILSAFE_LAND
    assert dt_hold + dt_land == pytest.approx(0.5 + 5.0, abs=0.01)


def test_estimate_lost_lands_blind():
    sup = Supervisor()
    t = airborne(sup)
    lost = t
    dt = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.5), estimate_t=lost), 1.0)
    assert sup.mode == Mode.FAILSAFE_LAND and dt == pytest.approx(SupervisorParams().estimate_timeout, abs=0.005)
    assert sup.action() == Action.BLIND_DESCENT


def test_estimate_diverging_lands():
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.002, inputs(t + 0.002, position=(0, 0, 1.5), innovation=0.8))
    assert sup.mode == Mode.FAILSAFE_LAND and "estimate_lost" in sup.latched


@pytest.mark.parametrize(("cell", "latch"), [(3.45, "battery_low"), (3.25, "battery_critical")])
def test_battery_low_and_critical_land_after_the_filter_time(cell, latch):
    sup = Supervisor()
    t = airborne(sup)
    dt = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.5), battery_voltage=6 * cell), 3.0)
    assert sup.mode == Mode.FAILSAFE_LAND and latch in sup.latched
    assert dt == pytest.approx(SupervisorParams().battery_filter_time, abs=0.005)


def test_geofence_breach_holds_then_lands():
    sup = Supervisor()
    t = airborne(sup)
    dt_hold = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.5), inside_geofence=False), 1.0)
    assert sup.mode == Mode.FAILSAFE_HOLD and dt_hold <= 0.0021
    dt_land = run_until(sup, t + dt_hold, lambda tt: inputs(tt, position=(0, 0, 1.5), inside_geofence=False), 5.0)
    assert sup.mode == Mode.FAILSAFE_LAND and dt_land == pytest.approx(2.0, abs=0.005)


def test_fc_link_lost_is_an_event_and_a_landing():
    sup = Supervisor()
    t = airborne(sup)
    last = t
    dt = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.5), fc_heartbeat_t=last, imu_t=last), 2.0)
    assert sup.mode == Mode.FAILSAFE_LAND and dt == pytest.approx(0.5, abs=0.005)
    assert any(kind == "failsafe" and "FC link lost" in text for _, kind, text in sup.drain_events())


def test_non_finite_output_lands_in_the_air_and_stops_on_the_ground():
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.002, inputs(t + 0.002, position=(0, 0, 1.5), controller_finite=False))
    assert sup.mode == Mode.FAILSAFE_LAND
    ground = Supervisor()
    ground.command(0.0, "arm", inputs(0.0))
    ground.update(0.002, inputs(0.002, controller_finite=False))
    assert ground.mode == Mode.KILLED and ground.action() == Action.OFF


def test_most_severe_wins_and_severity_never_drops():
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.6, inputs(t + 0.6, position=(0, 0, 1.5), gcs_heartbeat_t=t, estimate_t=t))
    assert sup.mode == Mode.FAILSAFE_LAND  # estimate lost (land) beats gcs lost (hold)
    sup.update(t + 0.7, inputs(t + 0.7, position=(0, 0, 1.5)))  # everything healthy again
    assert sup.mode == Mode.FAILSAFE_LAND  # still landing
    assert not sup.command(t + 0.7, "start", inputs(t + 0.7)).accepted


def test_kill_is_final_until_disarm_and_reset():
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "kill", inputs(t)).accepted and sup.mode == Mode.KILLED and sup.action() == Action.OFF
    sup.update(t + 1.0, inputs(t + 1.0))
    assert sup.mode == Mode.KILLED
    assert not sup.command(t + 1.0, "arm", inputs(t + 1.0)).accepted
    assert not sup.command(t + 1.0, "reset", inputs(t + 1.0)).accepted  # disarm first
    assert sup.command(t + 1.0, "disarm", inputs(t + 1.0)).accepted
    r = sup.command(t + 1.0, "arm", inputs(t + 1.0))
    assert not r.accepted and any("killed" in f for f in r.failing)
    assert sup.command(t + 1.0, "reset", inputs(t + 1.0)).accepted
    assert sup.command(t + 1.0, "arm", inputs(t + 1.0)).accepted


def test_normal_flight_cycle_and_command_rules():
    sup = Supervisor()
    t = airborne(sup)
    r = sup.command(t, "start", inputs(t, position=(0, 0, 1.5)))
    assert not r.accepted and "no validated trajectory" in r.reason
    ok = inputs(t, position=(0, 0, 1.5), trajectory_loaded=True, trajectory_valid=True)
    assert sup.command(t, "start", ok).accepted and sup.mode == Mode.TRACKING
    ok5 = inputs(t + 5, position=(0, 0, 1.5), trajectory_loaded=True, trajectory_valid=True)
    sup.update(t + 5, ok5._replace(reference_done=True))
    assert sup.mode == Mode.HOLD
    assert not sup.command(t + 5, "disarm", ok5).accepted  # airborne
    assert sup.command(t + 5, "land", ok5).accepted and sup.mode == Mode.LANDING
    sup.update(t + 8, inputs(t + 8, reference_done=True))
    assert sup.mode == Mode.DISARMED
    assert not sup.command(t + 8, "fly", inputs(t + 8)).accepted
    events = [text for _, kind, text in sup.drain_events() if kind == "mode"]
    assert events[0].startswith("disarmed -> armed") and events[-1].endswith("landed")


def test_gcs_back_lets_the_operator_leave_failsafe_hold():
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.6, inputs(t + 0.6, position=(0, 0, 1.5), gcs_heartbeat_t=t))
    assert sup.mode == Mode.FAILSAFE_HOLD
    assert not sup.command(t + 0.6, "hold", inputs(t + 0.6, position=(0, 0, 1.5), gcs_heartbeat_t=t)).accepted
    assert sup.command(t + 0.7, "hold", inputs(t + 0.7, position=(0, 0, 1.5))).accepted and sup.mode == Mode.HOLD


def test_bad_supervisor_parameter_is_refused():
    with pytest.raises(ValueError, match="gcs_timeout"):
        SupervisorParams(gcs_timeout=0.0)


def test_a_landing_lands_on_when_the_gcs_link_is_lost():
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "land", inputs(t, position=(0, 0, 1.5))).accepted and sup.mode == Mode.LANDING
    # gcs silent for 3 s (hold would come after 0.5 s): still landing, the event is recorded.
    dt = run_until(sup, t, lambda tt: inputs(tt, position=(0, 0, 1.0), gcs_heartbeat_t=t), 3.0)
    assert dt == math.inf and sup.mode == Mode.LANDING
    assert any("gcs heartbeat lost" in text for _, kind, text in sup.drain_events() if kind == "failsafe")
    # A graver failsafe still takes over: the estimate lost -> the blind descent.
    sup.update(t + 3.1, inputs(t + 3.1, position=(0, 0, 1.0), gcs_heartbeat_t=t, estimate_valid=False))
    assert sup.mode == Mode.FAILSAFE_LAND


def test_attitude_error_beyond_45_deg_for_a_quarter_second_is_a_crash_that_disarms_and_latches():
    sup = Supervisor()
    t = airborne(sup)
    # 40 deg of error (twice the worst of the documented experiments) for a second: no crash.
    assert run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5), tilt_error=math.radians(40)), 1.0) == math.inf
    took = run_until(sup, t + 1.0, lambda s: inputs(s, position=(0, 0, 1.5), tilt_error=math.radians(70)), 2.0)
    assert took == pytest.approx(0.25, abs=0.005) and sup.mode == Mode.DISARMED and "crash" in sup.latched
    assert any("crash: thrust axis 70 deg" in e[2] for e in sup.events)
    # Latched through a disarm; only reset clears it.
    assert "crash" in sup.arming_failures(t + 5, inputs(t + 5))[0]
    assert sup.command(t + 5, "reset", inputs(t + 5)).accepted and not sup.arming_failures(t + 5, inputs(t + 5))


def test_a_tumble_that_swings_through_the_limit_adds_up_and_a_recovery_clears():
    def err(period_bad: float, period_good: float):
        def f(s, t0):
            phase = (s - t0) % (period_bad + period_good)
            return math.radians(90 if phase < period_bad else 20)
        return f

    # 0.15 s beyond, 0.15 s within, over and over (a tumbling vehicle): 0.1125 s net after the first swing, the
    # 0.25 s reached 0.1375 s into the second, at 0.4375 s.
    sup = Supervisor()
    t = airborne(sup)
    f = err(0.15, 0.15)
    took = run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5), tilt_error=f(s, t)), 2.0)
    assert took == pytest.approx(0.4375, abs=0.005) and "crash" in sup.latched
    # 0.2 s beyond (a hard gust), then a second within, then 0.2 s beyond again: recovered, no crash.
    sup = Supervisor()
    t = airborne(sup)
    f = err(0.2, 1.0)
    assert run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5), tilt_error=f(s, t)), 2.4) == math.inf


def test_upside_down_is_a_crash_even_where_the_controller_asks_for_it():
    sup = Supervisor()
    t = airborne(sup)
    took = run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5), tilt=math.radians(150), tilt_error=0.0), 2.0)
    assert took == pytest.approx(0.25, abs=0.005) and sup.mode == Mode.DISARMED
    # Wing-borne flight (thrust axis 88 deg from vertical, on command) is not a crash.
    sup = Supervisor()
    t = airborne(sup)
    assert run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5), tilt=math.radians(88), tilt_error=0.05),
                     5.0) == math.inf


def test_impact_then_still_on_the_ground_is_a_crash_but_a_touchdown_while_landing_is_not():
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.01, inputs(t + 0.01, position=(0, 0, 0.5), velocity=(0, 0, -3), specific_force=300.0))
    sup.update(t + 0.5, inputs(t + 0.5, position=(0, 0, 0.2)))
    assert sup.mode == Mode.DISARMED and "crash" in sup.latched
    # A touch of the floor at walking pace is no impact.
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.01, inputs(t + 0.01, position=(0, 0, 0.3), velocity=(0, 0, -0.5), specific_force=150.0))
    sup.update(t + 0.5, inputs(t + 0.5, position=(0, 0, 0.2)))
    assert sup.mode == Mode.HOLD
    # An impact with the vehicle flying on (a gust, a bump on a net) is not a crash after the window.
    sup = Supervisor()
    t = airborne(sup)
    sup.update(t + 0.01, inputs(t + 0.01, position=(0, 0, 1.5), velocity=(3, 0, 0), specific_force=300.0))
    assert run_until(sup, t + 0.01, lambda s: inputs(s, position=(0, 0, 1.5)), 3.0) == math.inf
    # Landing: the touchdown spike is expected.
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "land", inputs(t, position=(0, 0, 1.5))).accepted
    sup.update(t + 0.01, inputs(t + 0.01, position=(0, 0, 0.2), specific_force=300.0))
    sup.update(t + 0.02, inputs(t + 0.02, position=(0, 0, 0.2), reference_done=True))
    assert sup.mode == Mode.DISARMED and "crash" not in sup.latched


def test_a_landing_that_makes_no_progress_disarms():
    # On the ground but never settling (motors up, rocking): 3 s once its descent reference has ended.
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "land", inputs(t, position=(0, 0, 1.5))).accepted
    took = run_until(sup, t, lambda s: inputs(s, position=(0, 0, 0.2), omega=(1.0, 0, 0), reference_done=True),
                     10.0, dt=0.01)
    assert took == pytest.approx(3.0, abs=0.02) and sup.mode == Mode.DISARMED
    # Down early while the reference still runs (its FC clock slowed by a starved host): no timeout meanwhile;
    # then 3 s after the reference's end.
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "land", inputs(t, position=(0, 0, 1.5))).accepted
    took = run_until(sup, t, lambda s: inputs(s, position=(0, 0, 0.2), omega=(1.0, 0, 0),
                                              reference_done=s >= t + 5.0), 20.0, dt=0.01)
    assert took == pytest.approx(8.0, abs=0.02) and sup.mode == Mode.DISARMED
    # In the air, no 5 cm of descent: 10 s.
    sup = Supervisor()
    t = airborne(sup)
    assert sup.command(t, "land", inputs(t, position=(0, 0, 1.5))).accepted
    took = run_until(sup, t, lambda s: inputs(s, position=(0, 0, 1.5 - 0.001 * (s - t))), 20.0, dt=0.01)
    assert took == pytest.approx(10.0, abs=0.02)
    assert any("no progress" in e[2] for e in sup.events)


def test_a_takeoff_that_never_left_the_ground_disarms_instead_of_reporting_complete():
    sup = Supervisor()
    assert sup.command(0.0, "arm", inputs(0.0)).accepted and sup.command(0.0, "takeoff", inputs(0.0)).accepted
    sup.update(5.0, inputs(5.0, reference_done=True))  # the reference ended at 1 m; the vehicle is at 0.2 m
    assert sup.mode == Mode.DISARMED
    assert not any("takeoff complete" in e[2] for e in sup.events)
