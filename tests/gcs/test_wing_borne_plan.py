"""A wing-borne cruise planned through the ground server's planning (gcs/mission.py): ``wing_borne: true`` on the
cruise built-in plans the transitions through the airframe's wing model (flight/traj/transition.py), the planned
tilt survives a move to the vehicle, and the feasibility check judges it as the wings fly it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.mission import MissionError, PlanRequest, build, builtin_catalog, translated

LONG_HALL = (-5.0, -5.0, 0.0, 200.0, 5.0, 10.0)
WING_LIMITS = {"v_max": 15.0, "tilt_max_deg": 89.0}


def plan(airframe: str, speed: float, fence=LONG_HALL, **extra):
    params = {"speed": speed, "distance": 40.0, "wing_borne": True, **extra}
    return build(PlanRequest(builtin="cruise", params=params, airframe=airframe, limits=WING_LIMITS, geofence=fence))


def test_a_wing_borne_cruise_carries_its_tilt_and_is_feasible_in_a_long_hall():
    traj, report, _ = plan("xwing-ag25", 12.0)
    assert traj.tilt is not None and traj.metadata["planner"].startswith("xwing wing-borne")
    w0, w1 = traj.metadata["cruise_window"]
    tilt = np.degrees(traj.tilt.sample(np.linspace(w0, w1, 20))[0, :, 0])
    assert np.all(np.abs(tilt - 85.1) < 0.5), tilt  # the model's wing-borne root at 12 m/s
    d = report.as_dict()
    assert d["feasible"], d["violations"]
    # the planned tilt is the attitude judged, and its rate the pitch rate (flatness said 21 deg and 16 rad/s)
    assert 85.0 < d["peak_tilt_deg"] < 89.0 and d["peak_body_rate"] < 6.0, d
    moved = translated(traj, (3.0, -1.0, 1.2))
    assert moved.tilt is not None and np.allclose(moved.tilt.coeffs, traj.tilt.coeffs)


def test_its_stopping_distance_is_the_planned_way_back_not_a_quads():
    # The AG25 brakes from 12 m/s over 43 m; a hall ending 20 m after the cruise's end is too short for that.
    traj, report, _ = plan("xwing-ag25", 12.0)
    end_x = float(traj.position.sample([traj.metadata["cruise_window"][1]])[0, 0, 0])
    _, short, _ = plan("xwing-ag25", 12.0, fence=(-5.0, -5.0, 0.0, end_x + 20.0, 5.0, 10.0))
    bad = [v for v in short.as_dict()["violations"] if v["check"].startswith("geofence")]
    assert bad and "way back" in bad[0]["check"] and bad[0]["worst"] < -10.0, short.as_dict()["violations"]


@pytest.mark.parametrize(("airframe", "speed", "field", "words"), [
    ("quad", 12.0, {}, ["wing_borne", "'quad'", "no wing"]),
    ("xwing-ag25", 6.0, {}, ["speed 6", "no wing-borne branch", "8.1 m/s"]),
    ("xwing-ag25", 12.0, {"wing_borne": "yes"}, ["wing_borne must be true or false", "'yes'"]),
    ("xwing-ag25", 12.0, {"wing_model": 1.0}, ["wing_model is not a request parameter"]),
])
def test_a_cruise_that_cannot_be_wing_borne_is_refused_naming_why(airframe, speed, field, words):
    with pytest.raises(MissionError) as err:
        plan(airframe, speed, **field)
    for w in words:
        assert w in str(err.value), str(err.value)


def test_the_catalog_offers_the_switch_not_the_model():
    p = builtin_catalog()["cruise"]["params"]
    assert p.get("wing_borne") is False and "wing_model" not in p
    assert math.isclose(p["speed"], 8.0)
