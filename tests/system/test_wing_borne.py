"""Issue 16 in the running system: the AG25 X-wing flies a 12 m/s wing-borne straight through a real `xwing up`
(gcs, sim and flight processes, MAVLink over UDP, Zenoh on loopback) in a simulated hall long enough for it: the
cruise planned by the ground server with ``wing_borne: true``, flown with the controller's ``wing_guidance``
set over REST, and its tracking, wing lift share and power read from the vehicle's own telemetry while it flies."""

from __future__ import annotations

import math
import time

import pytest
from gcs_rig import GcsRig

from gcs.client import Client

pytestmark = pytest.mark.sitl

HALL = "-5,-6,0,170,6,8"
"""A hall 175 m long: the AG25's way up to 12 m/s takes 55 m, the cruise 40 m, the way back 43 m."""
TRIM_POWER = 147.0
"""The plant's minimum-power trim at 12 m/s [W] (tests/lab/test_wing_guidance.py)."""


def test_the_ag25_flies_a_wing_borne_straight_at_12_m_s_through_xwing_up(tmp_path, record_property):
    rig = GcsRig(tmp_path / "home", extra=["--airframe", "xwing-ag25", "--geofence", HALL])
    try:
        rig.wait_vehicle("x1")
        with Client(rig.url, token=rig.operator) as c:
            c.wait_ready("x1", timeout=60)
            c.set_params("x1", controller={"wing_guidance": True})
            c.arm("x1")
            c.takeoff("x1")
            c.wait_mode("x1", "hold", timeout=30)
            up = c.upload("x1", start_here=True, builtin="cruise",
                          params={"speed": 12.0, "distance": 40.0, "wing_borne": True},
                          limits={"v_max": 13.0, "tilt_max_deg": 89.0})
            assert up["report"]["feasible"], up["report"]["violations"]
            c.start("x1")
            c.wait_mode("x1", "tracking", timeout=5.0)
            samples, end = [], time.monotonic() + up["duration"] + 20.0
            while time.monotonic() < end:
                v = c.vehicle("x1")
                if v["mode"] != "tracking":
                    break
                st, tel = v.get("state") or {}, v.get("telemetry") or {}
                samples.append((st.get("traj_time"), st.get("position_error"), st.get("velocity"),
                                tel.get("wing_lift_share"), tel.get("power")))
                time.sleep(0.1)
            mode = c.mode("x1")
            events = c.events("x1")
            c.land("x1")
        failsafes = [e["text"] for e in events if e.get("topic") == "failsafe"]
        assert mode == "hold" and not failsafes, (mode, failsafes, [e["text"] for e in events][-6:])
        # The constant-speed part: the cruise window of the plan (2.3 s of it and more at 12 m/s), by speed.
        cruise = [s for s in samples if s[2] is not None and abs(math.hypot(*s[2][:2]) - 12.0) < 0.3
                  and s[3] is not None]
        assert len(cruise) >= 15, len(cruise)
        rms = math.sqrt(sum(s[1] ** 2 for s in cruise) / len(cruise))
        lift = sum(s[3] for s in cruise) / len(cruise)
        power = sum(s[4] for s in cruise) / len(cruise)
        worst = max(s[1] for s in samples if s[1] is not None)
        print(f"wing-borne 12 m/s through xwing up: {len(cruise)} samples at speed, RMS {100 * rms:.1f} cm, "
              f"lift share {100 * lift:.0f} %, power {power:.0f} W (trim {TRIM_POWER:.0f}), worst {100 * worst:.0f} cm")
        record_property("rms_cm", round(100 * rms, 2))
        record_property("lift_share", round(lift, 3))
        record_property("power_w", round(power, 1))
        record_property("worst_cm", round(100 * worst, 1))
        assert rms <= 0.05  # issue 16's straight-cruise bound
        assert lift >= 0.85
        assert power == pytest.approx(TRIM_POWER, rel=0.20)
        assert worst <= 0.30  # the transitions included
    finally:
        rig.close()
