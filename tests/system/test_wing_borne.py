"""Issue 16 in the running system: the AG25 X-wing flies a 12 m/s wing-borne straight through a real `xwing up`
(gcs, sim and flight processes, MAVLink over UDP, Zenoh on loopback) in a simulated hall long enough for it: the
cruise planned by the ground server with ``wing_borne: true``, flown with the controller's ``wing_guidance``
set over REST. Its tracking, wing lift share and power are read from the vehicle's telemetry while it flies,
and the console (headless Chromium, a viewer's page open through the flight) shows the lift share, power and
energy per metre that the flight log holds."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from gcs_rig import GcsRig
from playwright.sync_api import expect, sync_playwright

from gcs.analyze import read_log
from gcs.client import Client

pytestmark = [pytest.mark.sitl, pytest.mark.browser]

HALL = "-5,-6,0,170,6,8"
"""A hall 175 m long: the AG25's way up to 12 m/s takes 55 m, the cruise 40 m, the way back 43 m."""
TRIM_POWER = 147.0
"""The plant's minimum-power trim at 12 m/s [W] (tests/lab/test_wing_guidance.py)."""
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--no-first-run"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def plotted(page, uid: str) -> list[tuple[float, float]]:
    """(x [UNIX ms: the message's wall stamp], y) of one live-plot trace, gaps left out."""
    xy = page.evaluate("""uid => {
        const gd = document.getElementById("live-figure");
        const tr = gd.data.find(t => t.uid === uid);
        return tr.x.map((x, i) => [x, tr.y[i]]);
    }""", uid)
    return [(x, y) for x, y in xy if y is not None]


def fly(c: Client) -> tuple[list, dict, str, list]:
    """Arm, take off, the wing-borne cruise, until the vehicle holds again: (REST samples while tracking, the
    upload's reply, the mode at the end, the events)."""
    c.set_params("x1", controller={"wing_guidance": True})
    c.arm("x1")
    c.takeoff("x1")
    c.wait_mode("x1", "hold", timeout=30)
    up = c.upload("x1", start_here=True, builtin="cruise", params={"speed": 12.0, "distance": 40.0, "wing_borne": True},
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
        samples.append((st.get("position_error"), st.get("velocity"), tel.get("wing_lift_share"), tel.get("power"),
                        tel.get("wall")))
        time.sleep(0.1)
    return samples, up, c.mode("x1"), c.events("x1")


def test_the_ag25_flies_a_wing_borne_straight_at_12_m_s_through_xwing_up_and_the_console_shows_it(
        tmp_path, record_property):
    rig = GcsRig(tmp_path / "home", extra=["--airframe", "xwing-ag25", "--geofence", HALL])
    try:
        rig.wait_vehicle("x1")
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = browser.new_context(viewport={"width": 1600, "height": 1500})
            context.add_init_script("localStorage.setItem('xwing.view3d', 'off')")  # plots only: spare the sim
            page = context.new_page()
            page.goto(f"{rig.url}/?token={rig.viewer}", wait_until="domcontentloaded", timeout=90_000)
            expect(page.locator("#vehicle-select")).to_have_value("x1", timeout=30_000)
            expect(page.locator("#conn-state")).to_have_text("live", timeout=40_000)
            with Client(rig.url, token=rig.operator) as c:
                c.wait_ready("x1", timeout=60)
                samples, up, mode, events = fly(c)
                # What the page plotted of the flight (its 30 s window holds all of it), before the landing.
                lift_shown, power_shown = plotted(page, "lift-0"), plotted(page, "power-0")
                epm_shown = plotted(page, "epm-0")
                ARTIFACTS.mkdir(exist_ok=True)
                page.screenshot(path=str(ARTIFACTS / "wing-borne-console.png"), full_page=True)
                context.close()
                browser.close()
                c.land("x1")
                c.wait_mode("x1", "disarmed", timeout=40)
        failsafes = [e["text"] for e in events if e.get("topic") == "failsafe"]
        assert mode == "hold" and not failsafes, (mode, failsafes, [e["text"] for e in events][-6:])

        # The flight, from the vehicle's telemetry over REST: the constant-speed part, by speed.
        cruise = [s for s in samples if s[1] is not None and abs(math.hypot(*s[1][:2]) - 12.0) < 0.3
                  and s[2] is not None]
        assert len(cruise) >= 15, len(cruise)
        rms = math.sqrt(sum(s[0] ** 2 for s in cruise) / len(cruise))
        lift = sum(s[2] for s in cruise) / len(cruise)
        power = sum(s[3] for s in cruise) / len(cruise)
        worst = max(s[0] for s in samples if s[0] is not None)
        print(f"wing-borne 12 m/s through xwing up: {len(cruise)} samples at speed, RMS {100 * rms:.1f} cm, "
              f"lift share {100 * lift:.0f} %, power {power:.0f} W (trim {TRIM_POWER:.0f}), worst {100 * worst:.0f} cm")
        for k, val in (("rms_cm", 100 * rms), ("lift_share", lift), ("power_w", power), ("worst_cm", 100 * worst)):
            record_property(k, round(val, 3))
        assert rms <= 0.05  # issue 16's straight-cruise bound
        assert lift >= 0.85
        assert power == pytest.approx(TRIM_POWER, rel=0.20)
        assert worst <= 0.30  # the transitions included

        # The console against the flight log, over the cruise (the wall stamps of the REST samples at speed).
        w0, w1 = 1000 * min(s[4] for s in cruise), 1000 * max(s[4] for s in cruise)
        end = time.monotonic() + 15
        logs = []
        while time.monotonic() < end and not logs:
            logs = sorted((tmp_path / "home" / "logs").glob("x1-*.mcap"))
            time.sleep(0.5)
        time.sleep(2.0)  # the recorder's tail, then the file is closed
        log = read_log(logs[-1])
        tel = {round(1000 * m["wall"]): m for m in log.stream("telemetry")}
        for name, shown, field, scale in (("lift share", lift_shown, "wing_lift_share", 100.0),
                                          ("power", power_shown, "power", 1.0)):
            window = [(x, y) for x, y in shown if w0 <= x <= w1]
            matched = [(y, scale * tel[round(x)][field]) for x, y in window if round(x) in tel]
            assert len(window) >= 15 and len(matched) >= 0.8 * len(window), (name, len(window), len(matched))
            shown_mean = sum(y for y, _ in matched) / len(matched)
            logged_mean = sum(v for _, v in matched) / len(matched)
            print(f"console {name} over the cruise: {len(matched)} samples, shown {shown_mean:.2f}, "
                  f"logged {logged_mean:.2f}")
            assert shown_mean == pytest.approx(logged_mean, rel=0.05)
            assert max(abs(y - v) for y, v in matched) <= 1e-6 * max(1.0, abs(logged_mean))  # the same messages
        # Energy per metre since arming at the end of the cruise: the page's own sum against the log's.
        states = log.stream("state")
        statuses = log.stream("status")
        t_arm = min(s["wall"] for s in statuses if s.get("armed"))
        track = [s for s in states if s["wall"] >= t_arm and s["wall"] * 1000 <= w1]
        dist = sum(math.dist(a["position"], b["position"]) for a, b in zip(track, track[1:], strict=False))
        tels = [m for m in log.stream("telemetry") if m["wall"] >= t_arm and m["wall"] * 1000 <= w1]
        epm_log = (tels[-1]["energy"] - tels[0]["energy"]) / dist
        epm_page = [y for x, y in epm_shown if x <= w1][-1]
        print(f"energy per metre since arming at the cruise's end: console {epm_page:.2f} J/m, log {epm_log:.2f} J/m "
              f"({dist:.0f} m flown)")
        record_property("epm_console", round(epm_page, 2))
        record_property("epm_log", round(epm_log, 2))
        assert epm_page == pytest.approx(epm_log, rel=0.05)
    finally:
        rig.close()
