"""The incremental guidance's arithmetic (flight/control/controller.py, ``wing_guidance``): its hand-written 3x3
solve against numpy's, and its reference tilt without a scan in the loop."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from flight.airframe import get_airframe
from flight.control import controller as C
from flight.control.params import ControllerParams
from flight.control.wingmodel import WingModel


def test_the_symmetric_solve_matches_numpys_on_the_guidances_conditioning():
    rng = random.Random(3)
    worst = 0.0
    for _ in range(500):
        A = np.array([[rng.uniform(-3, 3) for _ in range(3)] for _ in range(3)])
        M = A.T @ A + np.diag([1e-4, rng.uniform(0.0, 1.0), rng.uniform(0.0, 5.0)])  # as the guidance builds it
        r = np.array([rng.uniform(-10, 10) for _ in range(3)])
        want = np.linalg.solve(M, r)
        got = C._solve_sym3(M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2], *r)
        worst = max(worst, float(np.max(np.abs(np.array(got) - want)) / (1.0 + np.max(np.abs(want)))))
    assert worst < 1e-8, worst


@pytest.fixture
def guided():
    af = get_airframe("xwing-ag25")
    return C.Controller(af, ControllerParams(wing_guidance=True)), WingModel(af)


def test_an_unplanned_reference_takes_the_root_nearest_the_vehicles_tilt_and_never_scans(guided, monkeypatch):
    ctrl, wing = guided
    roots = wing.level_tilts(10.0, ctrl.mass)  # quad-like, middle, wing-borne; computed here, off the loop
    assert len(roots) == 3 and roots[-1] > math.radians(60.0), roots
    monkeypatch.setattr(WingModel, "level_tilts", lambda *a, **k: pytest.fail("a scan in the control loop"))
    for root in (roots[0], roots[-1]):
        ctrl.reset()
        near = root + math.radians(3.0)  # the vehicle 3 deg off the branch
        th = ctrl._reference_tilt(10.0, 10.0, 0.0, 0.0, 0.0, 0.0, math.cos(near))
        assert th == pytest.approx(root, abs=1e-4)
        # and continued from there the next tick, whatever the vehicle's tilt then
        assert ctrl._reference_tilt(10.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0) == pytest.approx(root, abs=1e-4)


def test_far_from_every_root_there_is_no_reference_tilt_that_tick(guided):
    ctrl, wing = guided
    roots = wing.level_tilts(10.0, ctrl.mass)
    assert min(roots) > math.radians(45.0), roots  # the vehicle upright, 35 deg and more from every root
    ctrl.reset()
    assert ctrl._reference_tilt(10.0, 10.0, 0.0, 0.0, 0.0, 0.0, math.cos(math.radians(10.0))) is None
    assert ctrl._th_ref is None  # nothing stale continued the next tick
