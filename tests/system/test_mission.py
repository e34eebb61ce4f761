"""The main job end to end: a real `xwing up`, flown through its REST API with the Python client as a scripted
mission would (arm, take off, hover 60 s, a 1 g circle, land), with zero FC-link losses and zero failsafes.
With ``--slow-host`` (every process on one core beside a busy loop) this is issue 14's slow-machine flight."""

from __future__ import annotations

import time

import pytest
from gcs_rig import GcsRig

from gcs.client import Client

pytestmark = pytest.mark.sitl


def test_arm_takeoff_hover_a_minute_circle_land_with_no_failsafe(tmp_path, record_property):
    rig = GcsRig(tmp_path / "home")
    try:
        rig.wait_vehicle("x1")
        with Client(rig.url, token=rig.operator) as c:
            c.wait_ready("x1", timeout=60)
            c.arm("x1")
            c.takeoff("x1")
            c.wait_mode("x1", "hold", timeout=30)
            t0 = time.monotonic()
            worst = 0.0
            while time.monotonic() - t0 < 60.0:
                worst = max(worst, c.metrics("x1")["position_error"] or 0.0)
                assert c.mode("x1") == "hold", c.events("x1")[-5:]
                time.sleep(0.5)
            c.fly("x1", builtin="circle", params={"accel_g": 1.0, "radius": 1.5, "laps": 1})
            after_circle = c.mode("x1")
            c.land("x1")
            c.wait_mode("x1", "disarmed", timeout=40)
            events = c.events("x1")
            v = c.vehicle("x1")
        texts = [e["text"] for e in events]
        failsafes = [e["text"] for e in events if e.get("topic") == "failsafe"]
        fc_lost = [t for t in texts if "FC link lost" in t]
        print(f"hover 60 s: worst error {100 * worst:.1f} cm; after the circle: {after_circle}; "
              f"tick overruns {v.get('status', {}).get('tick_overruns')}; failsafes {failsafes}")
        record_property("hover_worst_error_m", worst)
        assert after_circle == "hold", texts[-6:]
        assert not failsafes and not fc_lost, (failsafes, fc_lost)
        assert worst < 0.10, worst
    finally:
        rig.close()
