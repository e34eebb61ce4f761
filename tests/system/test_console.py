"""The operator console in a real browser (Debian's chromium through Playwright) against a real `xwing up`
(gcs + sim + flight processes, the viser 3D view behind /viser): the whole mission through the page's own
buttons, and the read-only console without a token.

Screenshots of every stage go to tests/artifacts/console-*.png.
"""

from __future__ import annotations

import re
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from browser_kit import decode_png, distinct_colours
from gcs_rig import GcsRig
from playwright.sync_api import Page, expect

pytestmark = [pytest.mark.sitl, pytest.mark.browser]

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
VIEWPORT = {"width": 1600, "height": 1500}
"""Taller than the page: a full-page screenshot then needs no resize, which would make every plot and the 3D
view re-render at once (a CPU burst the real-time sim and flight processes feel on a small machine)."""
VIEW3D_MIN_COLOURS = 200
"""Distinct colours the whole 3D iframe must show: a blank or loading page has a handful."""
CANVAS_MIN_COLOURS = 24
"""Distinct colours in the iframe's lower-left quarter, which only the WebGL canvas covers (viser's panels sit
top-left and right): an anti-aliased ground grid gives many more, an empty canvas one."""


def test_png_decoder_counts_colours():
    def png(rows: list[bytes], w: int, h: int) -> bytes:
        def chunk(kind, data):
            return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b""))

    # 2x4 RGB, one row per filter: none, sub, paeth, average (each stores differences to its neighbours).
    img = png([b"\x00" + bytes([10, 20, 30, 10, 20, 30]), b"\x01" + bytes([1, 2, 3, 4, 4, 4]),
               b"\x04" + bytes([0, 0, 0, 5, 5, 5]), b"\x03" + bytes([2, 2, 2, 0, 0, 0])], 2, 4)
    px = decode_png(img)
    assert px.shape == (4, 2, 3)
    assert px[1].tolist() == [[1, 2, 3], [5, 6, 7]]
    # Paeth predicts from the pixel above in both places here (left + above - above-left is nearest to it).
    assert px[2].tolist() == [[1, 2, 3], [10, 11, 12]]
    # Average: floor((left + above) / 2).
    assert px[3].tolist() == [[2, 3, 3], [6, 7, 7]]
    assert distinct_colours(px) == 6


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    _T0[0] = time.monotonic()
    r = GcsRig(tmp_path_factory.mktemp("console"), scene=True)
    try:
        r.wait_vehicle("x1")
        print(f"xwing up ready in {time.monotonic() - _T0[0]:.1f} s")
        yield r
    finally:
        r.close()


def shot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"console-{name}.png"), full_page=True)
    print(f"console-{name}.png at {time.monotonic() - _T0[0]:.1f} s")


_T0 = [time.monotonic()]


def rest_mode(rig: GcsRig) -> str:
    with rig.http() as c:
        return c.get("/api/vehicles/x1").json()["mode"]


def wait_mode(page: Page, mode: str, timeout: float) -> None:
    """Until the status strip shows ``mode``; on a timeout the message names the latest events."""
    try:
        expect(page.locator("#st-mode")).to_have_text(mode, timeout=timeout * 1000)
    except AssertionError:
        events = page.locator("#event-log li").all_inner_texts()[:8]
        raise AssertionError(f"mode {page.inner_text('#st-mode')!r}, not {mode!r} within {timeout:g} s; "
                             f"latest events: {events}") from None


def trace(page: Page, uid: str) -> dict:
    """One trace of the live figure (uid ``<plot>-<index>``): its buffered x (UNIX ms) and y, the x of the
    points last drawn (those up to its newest drawn point) and the drawn window's end, read from the canvas
    (web/plots.js keeps its traces in ``data`` and what it drew in ``view``)."""
    return page.evaluate("""uid => {
        const gd = document.getElementById("live-figure");
        const tr = gd.data.find(t => t.uid === uid);
        const until = gd.view.drawnUntil[uid] ?? -Infinity;
        return {x: Array.from(tr.x), y: Array.from(tr.y),
                drawn: tr.x.filter((x, i) => x <= until && tr.y[i] !== null),
                range_end: gd.view.rangeEnd};
    }""", uid)


def wait_3d_rendered(page: Page, name: str, timeout: float = 90.0) -> tuple[int, int]:
    """Until the viser iframe shows a rendered scene: (distinct colours of the iframe, of its canvas quarter)."""
    frame = page.locator("#view3d")
    page.frame_locator("#view3d").locator("canvas").first.wait_for(timeout=timeout * 1000)
    end = time.monotonic() + timeout
    counts = (0, 0)
    while time.monotonic() < end:
        # A page screenshot clipped to the frame: an element screenshot (and playwright's scrolling) first waits
        # for the element to stand still over two animation frames, which a page busy with software WebGL on a
        # slow machine took longer than a minute to grant (CI, 2026-12-16) though the frame never moves.
        # The box comes from the same evaluation as the scroll: playwright's bounding_box waited 30 s on the
        # same busy page and timed out (CI, 2026-12-17); one evaluation is one turn of the page's main thread.
        box = frame.evaluate("""el => { el.scrollIntoView({block: "center"}); const r = el.getBoundingClientRect();
                                      return {x: r.x, y: r.y, width: r.width, height: r.height}; }""",
                             timeout=60_000)
        assert box["width"] > 0 and box["height"] > 0, f"the 3D view's frame has no box (hidden?): {box}"
        png = page.screenshot(clip=box, timeout=60_000)
        px = decode_png(png)
        h, w, _ = px.shape
        counts = (distinct_colours(px), distinct_colours(px[h // 2:, : w // 2]))
        if counts[0] >= VIEW3D_MIN_COLOURS and counts[1] >= CANVAS_MIN_COLOURS:
            ARTIFACTS.mkdir(exist_ok=True)
            (ARTIFACTS / f"console-{name}.png").write_bytes(png)
            return counts
        time.sleep(1.0)
    raise AssertionError(f"3D view blank after {timeout} s: {counts[0]} colours, canvas quarter {counts[1]}")


OPEN = {"wait_until": "domcontentloaded", "timeout": 90_000}
"""How the tests open the console: the page is usable once its DOM is there; the load event also waits for the
3D view's iframe, which Chromium's software WebGL on a slow 2-core machine took more than 30 s to finish
(issue 18); every test then waits for what it needs."""


# ---- the mission -----------------------------------------------------------------------------------------
def open_as_operator(page: Page, rig: GcsRig) -> None:
    """The operator's token opens a live console (then leaves the address bar), the 3D view renders and is
    paused, and the vehicle is ready to arm."""
    page.goto(f"{rig.url}/?token={rig.operator}", **OPEN)
    expect(page.locator("#role")).to_have_text("operator", timeout=10_000)
    assert "token" not in page.url, page.url  # stripped from the address bar, kept in the tab
    assert page.evaluate("sessionStorage.getItem('xwing.token')") == rig.operator
    expect(page.locator("#readonly-note")).to_be_hidden()
    expect(page.locator("#conn-state")).to_have_text("live", timeout=40_000)

    t = time.monotonic()
    colours, canvas_colours = wait_3d_rendered(page, "3d")
    print(f"3D view: {colours} distinct colours, {canvas_colours} in the canvas quarter, "
          f"after {time.monotonic() - t:.1f} s")
    shot(page, "01-open")
    # Without a GPU the 3D view renders in software and takes most of a core; on a shared 2-core machine
    # that delays the real-time sim and flight processes enough to make the hover swing by 0.5-1.9 m
    # (measured). The operator's pause is what a laptop without a GPU would use; the view comes back at
    # the end to show the flown trail and the planned path.
    page.uncheck("#view3d-toggle")
    expect(page.locator("#view3d")).to_have_attribute("src", "about:blank")
    expect(page.locator("#view3d-paused")).to_be_visible()

    expect(page.locator("#readiness")).to_have_text("ready", timeout=30_000)
    expect(page.locator("#arming-failures li")).to_have_count(0)


def refuse_start_while_disarmed(page: Page) -> None:
    """A start while disarmed is refused: the refusal is shown in the message area and in the event log."""
    page.click("#btn-start")
    expect(page.locator("#message")).to_have_class(re.compile(r"\berror\b"))
    expect(page.locator("#message")).to_contain_text("start refused (HTTP 409)")
    expect(page.locator("#event-log li.error").first).to_contain_text("start refused (HTTP 409)")
    shot(page, "02-ready-refusal")


def arm_by_holding_the_button(page: Page, rig: GcsRig) -> None:
    """A plain click does not arm: the hold-to-confirm needs 1 s; a 1.3 s hold arms, and the airframe is locked."""
    page.click("#btn-arm")
    expect(page.locator("#message")).to_contain_text("hold the button for 1 s")
    time.sleep(1.5)
    assert rest_mode(rig) == "disarmed"
    expect(page.locator("#st-mode")).to_have_text("disarmed")
    page.click("#btn-arm", delay=1300)  # mouse down, 1.3 s, mouse up
    wait_mode(page, "armed", 5)
    assert rest_mode(rig) == "armed"
    expect(page.locator("#btn-airframe")).to_be_disabled()  # switching airframes only when disarmed
    shot(page, "03-armed")


def take_off(page: Page, rig: GcsRig) -> None:
    """Take-off ends in hold; hovering, the branch cell says so beside the trim's hover power, and the power plot
    draws that trim power beside the measured one, which agrees with it within 5 %."""
    page.click("#btn-takeoff")
    wait_mode(page, "hold", 20)
    with rig.http() as c:
        hover = c.get("/api/airframes/xwing-naca0015/trim").json()["points"][0]["power"]
    expect(page.locator("#st-branch")).to_contain_text("hover · trim", timeout=5_000)
    cell = page.locator("#st-branch").inner_text()
    shown = re.search(r"trim (\d+) W \(hover\)", cell)
    assert shown and abs(float(shown.group(1)) - hover) <= 0.05 * hover, (cell, hover)
    time.sleep(1.0)
    trim_line = [y for y in trace(page, "power-1")["y"][-10:] if y is not None]
    measured = [y for y in trace(page, "power-0")["y"][-10:] if y is not None]
    assert trim_line and all(abs(y - hover) <= 0.05 * hover for y in trim_line), (trim_line, hover)
    assert measured and abs(float(np.mean(measured)) - hover) <= 0.05 * hover, (measured, hover)
    shot(page, "04-hold")


def check_the_circle_plan(page: Page) -> None:
    """A 3 g circle is infeasible with the default 20 % thrust margin (the motors' limit named, the need as by
    hand) and feasible with 5 %."""
    page.select_option("#builtin-select", "circle")
    page.fill("#param-accel_g", "3")
    page.fill("#param-radius", "2.5")
    page.fill("#param-laps", "1")
    page.check("#start-here")
    expect(page.locator("#thrust-margin")).to_have_value("0.2")
    page.click("#btn-check")
    expect(page.locator("#plan-feasible")).to_have_text("infeasible", timeout=10_000)
    violation = page.locator("#plan-violations li").first
    expect(violation).to_contain_text("thrust per motor (share of max)")
    # The need at 3 g with a 20 % margin: 1.05 of the motors' maximum (1.052 by hand), limit 1.
    m = re.search(r"worst ([0-9.]+) at t = ([0-9.]+) s \(limit 1\)", violation.inner_text())
    assert m and abs(float(m.group(1)) - 1.05) <= 0.015, violation.inner_text()
    expect(page.locator("#preview-xy .scatterlayer .trace")).not_to_have_count(0)
    shot(page, "05-infeasible")

    page.fill("#thrust-margin", "0.05")
    page.click("#btn-check")
    expect(page.locator("#plan-feasible")).to_have_text("feasible", timeout=10_000)
    expect(page.locator("#plan-violations")).to_have_count(0)
    expect(page.locator("#plan-report")).to_contain_text(re.compile(r"peak acceleration\s*3\.00 g"))
    shot(page, "06-feasible")


def upload_and_start(page: Page) -> float:
    """The circle is uploaded and started: tracking. Returns when, on the page's clock (UNIX ms)."""
    page.click("#btn-upload")
    expect(page.locator("#message")).to_contain_text("uploaded circle", timeout=10_000)
    expect(page.locator("#st-traj")).to_have_text("circle", timeout=5_000)
    page.click("#btn-start")
    wait_mode(page, "tracking", 5)
    return page.evaluate("Date.now()")


def check_the_live_plots_keep_up(page: Page) -> None:
    """The live plots keep up: over 2 s the drawn position-error trace gains points (a sample every 75 ms or
    more of the 25 Hz stream: ~25 expected), its window moves on, the page's own redraw rate (redraws in its
    last 2 s) is at least 10 Hz, and the buffer never holds more than 30 s."""
    before = trace(page, "poserr-0")
    time.sleep(2.0)
    after = trace(page, "poserr-0")
    new = [x for x in after["drawn"] if x > before["drawn"][-1]]
    assert len(new) >= 16, (len(before["drawn"]), len(after["drawn"]), len(new))
    rate = float(page.inner_text("#live-rate").split()[0])
    assert rate >= 10.0, rate
    assert after["range_end"] - before["range_end"] >= 1500, (before["range_end"], after["range_end"])
    assert after["x"][-1] - after["x"][0] <= 30_000
    shot(page, "07-tracking")


def check_the_flown_circle(page: Page, rig: GcsRig, t_start: float) -> None:
    """Back in hold after the circle: the plotted position error, energy per metre and wing lift share of the
    flight from ``t_start`` (UNIX ms)."""
    wait_mode(page, "hold", 30)
    t_end = page.evaluate("Date.now()")
    err = trace(page, "poserr-0")
    flown = [y for x, y in zip(err["x"], err["y"], strict=True) if t_start <= x <= t_end and y is not None]
    rms = float(np.sqrt(np.mean(np.square(flown))))
    print(f"circle in the browser test: {len(flown)} samples over {(t_end - t_start) / 1e3:.1f} s, "
          f"position error RMS {100 * rms:.1f} cm, max {100 * max(flown):.1f} cm")
    # Real time on a shared 2-core machine next to a browser: looser than lockstep's 4 cm RMS.
    assert len(flown) > 50 and rms < 0.10 and max(flown) < 0.25, (len(flown), rms, max(flown))
    # Energy per metre once 1 m is flown: the circle is ~15 m at up to 3 kW, so a few hundred J/m.
    epm = [y for y in trace(page, "epm-0")["y"] if y is not None]
    assert epm and 100 < epm[-1] < 2000, epm[-5:]
    # Wing lift share: plotted when the vehicle estimates it, a gap (never a made-up 0) when it sends null.
    lift = trace(page, "lift-0")["y"]
    with rig.http() as c:
        sent = c.get("/api/vehicles/x1").json()["telemetry"]["wing_lift_share"]
    assert lift and (all(y is None for y in lift) if sent is None else any(y is not None for y in lift))
    shot(page, "08-after-circle")


def land_and_release(page: Page, rig: GcsRig) -> None:
    """Landing disarms, the flight's log is listed, control is released, and the 3D view comes back."""
    page.click("#btn-land")
    wait_mode(page, "disarmed", 30)
    assert rest_mode(rig) == "disarmed"
    expect(page.locator("#event-log li")).not_to_have_count(0)
    # The flight's log is listed (the recorder closes it 1 s after disarm; the list refreshes every 5 s).
    listed = page.locator("#log-list li.flight a", has_text=".mcap")
    expect(listed).to_have_count(1, timeout=12_000)
    assert listed.get_attribute("href").startswith("/api/logs/x1-")
    page.click("#btn-release")
    expect(page.locator("#message")).to_contain_text("released control of x1")
    expect(page.locator("#st-control")).to_have_text("free", timeout=5_000)
    page.check("#view3d-toggle")
    wait_3d_rendered(page, "3d-after")
    shot(page, "09-landed")


def test_console_flies_the_mission(rig, browser):
    """The whole mission through the page's own buttons, as an operator: open, refuse, arm, take off, plan, fly
    the circle, land; no script error on the page."""
    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        open_as_operator(page, rig)
        refuse_start_while_disarmed(page)
        arm_by_holding_the_button(page, rig)
        take_off(page, rig)
        check_the_circle_plan(page)
        t_start = upload_and_start(page)
        check_the_live_plots_keep_up(page)
        check_the_flown_circle(page, rig, t_start)
        land_and_release(page, rig)
        assert not errors, errors
    finally:
        context.close()


def test_console_is_read_only_without_the_operator_token(rig, browser):
    context = browser.new_context(viewport=VIEWPORT)
    # This case is about the buttons: start with the 3D view paused (the operator's saved choice) to spare
    # the machine two software-rendered scene loads.
    context.add_init_script("localStorage.setItem('xwing.view3d', 'off')")
    try:
        page = context.new_page()
        page.goto(rig.url, **OPEN)
        expect(page.locator("#role")).to_have_text("read-only (no token)", timeout=10_000)
        expect(page.locator("#readonly-note")).to_have_text("read-only")
        expect(page.locator("#readonly-note")).to_be_visible()
        expect(page.locator("#vehicle-select")).to_have_value("x1", timeout=10_000)
        for button in ("#btn-arm", "#btn-kill", "#btn-takeoff", "#btn-upload", "#btn-start", "#btn-airframe"):
            expect(page.locator(button)).to_be_disabled()
        expect(page.locator("#btn-check")).to_be_enabled()  # planning changes nothing: open to anyone
        wait_mode(page, rest_mode(rig), 10)  # from the REST snapshot: no stream without a token

        # A waypoint file, read in the page and checked by the gcs; a malformed one is refused with the reason.
        survey = b"name: survey\nv_max: 3.0\na_max: 5.0\nwaypoints:\n  - {position: [0, 0, 1]}\n" \
                 b"  - {position: [4, 0, 1.5], velocity: [2, 0, 0]}\n  - {position: [4, 4, 1.5]}\n"
        page.set_input_files("#traj-file", files=[{"name": "survey.yaml", "mimeType": "text/yaml", "buffer": survey}])
        expect(page.locator("#traj-source-file")).to_be_checked()
        page.click("#btn-check")
        expect(page.locator("#plan-feasible")).to_have_text("feasible", timeout=10_000)
        expect(page.locator("#plan-report")).to_contain_text("survey")
        page.set_input_files("#traj-file", files=[{"name": "bad.csv", "mimeType": "text/csv", "buffer": b"x,y\n1,2\n"}])
        expect(page.locator("#traj-file-info")).to_contain_text("bad.csv: csv")
        page.click("#btn-check")
        expect(page.locator("#message")).to_contain_text("check refused (HTTP 422)")
        expect(page.locator("#event-log li.error").first).to_contain_text("check refused (HTTP 422)")
        # Replay needs a token too (its session drives the shared 3D view), like the live stream.
        replay_buttons = page.locator("[data-testid=replay-btn]")
        for i in range(replay_buttons.count()):
            expect(replay_buttons.nth(i)).to_be_disabled()
        shot(page, "10-readonly")

        # The viewer token: still read-only, but with the live stream.
        page.goto(f"{rig.url}/?token={rig.viewer}", **OPEN)
        expect(page.locator("#role")).to_have_text("read-only (viewer token)", timeout=10_000)
        expect(page.locator("#btn-arm")).to_be_disabled()
        expect(page.locator("#conn-state")).to_have_text("live", timeout=40_000)
    finally:
        context.close()


# ---- replay of the flown flight ------------------------------------------------------------------------------
def flight_log(rig: GcsRig) -> str:
    """The newest flight log: the mission's, or a short take-off and landing flown here when this test runs alone."""
    def newest():
        with rig.http() as c:
            logs = sorted((e for e in c.get("/api/logs").json() if e["name"].endswith(".mcap")),
                          key=lambda e: e["modified"])
        return logs[-1]["name"] if logs else None

    name = newest()
    if name is not None:
        return name
    with rig.http(rig.operator, "replay-test") as c:
        rig.wait_vehicle("x1")
        for verb, mode, timeout in (("arm", "armed", 5), ("takeoff", "hold", 20), ("land", "disarmed", 30)):
            assert c.post(f"/api/vehicles/x1/{verb}").status_code == 200, verb
            end = time.monotonic() + timeout
            while time.monotonic() < end and c.get("/api/vehicles/x1").json()["mode"] != mode:
                time.sleep(0.2)
            if mode == "hold":
                time.sleep(5.0)  # a log long enough to replay 6 s of it from the take-off
        c.delete("/api/vehicles/x1/control")
    end = time.monotonic() + 10
    while time.monotonic() < end and newest() is None:
        time.sleep(0.5)
    time.sleep(2.0)  # the recorder's 1 s tail, then the file is closed
    return newest()


def replay_reading(page: Page) -> dict:
    """The replay bar's clock and pose as the page shows them, when the gcs sent them (``sent``, UNIX s), when the
    page got them (``received``, UNIX s) and when they were read here (``wall``, monotonic s)."""
    r = page.evaluate("""() => {
        const t = document.getElementById("replay-time").dataset, p = document.getElementById("replay-pose").dataset;
        return {t: Number(t.t), playing: t.playing === "true", x: Number(p.x), y: Number(p.y), z: Number(p.z),
                received: Number(t.receivedMs) / 1000, sent: Number(t.sentMs) / 1000,
                mode: document.getElementById("replay-mode").textContent};
    }""")
    r["wall"] = time.monotonic()
    return r


def seek(page: Page, t: float) -> None:
    """What a drag of the seek slider ends with: its value, then input and change events."""
    page.evaluate("""t => {
        const s = document.getElementById("replay-seek");
        s.value = String(t);
        s.dispatchEvent(new Event("input", {bubbles: true}));
        s.dispatchEvent(new Event("change", {bubbles: true}));
    }""", t)


def wait_replay_time(page: Page, t: float, tol: float, timeout: float = 5.0) -> dict:
    end = time.monotonic() + timeout
    r = replay_reading(page)
    while time.monotonic() < end:
        r = replay_reading(page)
        if abs(r["t"] - t) <= tol:
            return r
        time.sleep(0.05)
    raise AssertionError(f"replay readout {r['t']:.3f} s, not {t:.3f} +- {tol} s within {timeout} s")


def logged_position(states: list[dict], t: float) -> np.ndarray:
    ts = np.array([s["t"] for s in states])
    p = np.array([s["p"] for s in states])
    return np.array([np.interp(t, ts, p[:, k]) for k in range(3)])


def ghost(rig: GcsRig) -> dict:
    with rig.http() as c:
        sessions = c.get("/api/replay").json()
    assert len(sessions) == 1, sessions
    return sessions[0]


def open_the_replay(page: Page, rig: GcsRig, name: str, log: dict) -> tuple[float, float]:
    """A viewer opens the console and replays the log ``name``: the replay bar and flag show, the plots are the
    replay's, the duration is the log's, the clock stands at 0 and the gcs holds this page's session.
    Returns (when the page was opened, UNIX ms; the replay's duration, s)."""
    opened_ms = time.time() * 1000
    page.goto(f"{rig.url}/?token={rig.viewer}", **OPEN)  # a viewer may replay: it moves no vehicle
    expect(page.locator("#role")).to_have_text("read-only (viewer token)", timeout=10_000)
    button = page.locator(f"[data-testid=replay-btn][data-log='{name}']")
    expect(button).to_be_enabled(timeout=10_000)
    button.click()
    expect(page.locator("#replay-bar")).to_be_visible()
    expect(page.locator("#replay-flag")).to_be_visible()
    expect(page.locator("#replay-flag")).to_contain_text("REPLAY")
    expect(page.locator("#plots-title")).to_have_text("Replay")
    expect(page.locator("#replay-time")).to_have_attribute("data-duration", re.compile(r"^\d"), timeout=5_000)
    duration = float(page.get_attribute("#replay-time", "data-duration"))
    assert duration == pytest.approx(log["duration"], abs=1e-3) and duration > 10, duration
    wait_replay_time(page, 0.0, 1e-9)
    assert ghost(rig)["console"].startswith("web-")
    return opened_ms, duration


def play_at_2x_from(page: Page, rig: GcsRig, target: float) -> tuple[list[dict], list]:
    """Seek to ``target`` [s] (the readout jumps there), then play at 2x for 4 s: the page's readings and the
    scene's ghost positions, every 0.2 s."""
    seek(page, target)
    r0 = wait_replay_time(page, target, 0.2)
    print(f"seek to {target:.2f} s: readout {r0['t']:.3f} s")
    page.select_option("#replay-speed", "2")
    page.click("#btn-replay-play")
    expect(page.locator("#replay-time")).to_have_attribute("data-playing", "true", timeout=3_000)
    first = replay_reading(page)
    readings, scene = [first], [ghost(rig)["scene"]["position"]]
    while time.monotonic() - first["wall"] < 4.0:
        time.sleep(0.2)
        readings.append(replay_reading(page))
        scene.append(ghost(rig)["scene"]["position"])
    return readings, scene


def check_the_played_stretch(readings: list[dict], scene: list, log: dict, modes: dict, duration: float) -> None:
    """What was played at 2x: its rate on the gcs's clock and this test's, the page's lag, the distance moved by
    the page's pose and the scene's ghost, the pose against the log, and the modes shown."""
    first, last = readings[0], readings[-1]
    # The gcs's clock against its own send stamps (what "2x" means), and against this test's clock: one late
    # frame does not decide it. How late the page shows a frame is its own measure (the page's main thread
    # is shared with the plots; on a slow host it gets frames late, never a wrong one).
    rate_gcs = float(np.polyfit([r["sent"] for r in readings], [r["t"] for r in readings], 1)[0])
    rate = float(np.polyfit([r["wall"] for r in readings], [r["t"] for r in readings], 1)[0])
    lag = np.array([r["received"] - r["sent"] for r in readings])
    pts = np.array([[r["x"], r["y"], r["z"]] for r in readings])
    path = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    spread = float(np.max(np.linalg.norm(pts - pts[0], axis=1)))
    scene_spread = float(np.max(np.linalg.norm(np.array(scene) - scene[0], axis=1)))
    worst = max(float(np.linalg.norm(logged_position(log["states"], r["t"]) - [r["x"], r["y"], r["z"]]))
                for r in readings)
    print(f"replay at 2x: {last['t'] - first['t']:.2f} s of log in {last['wall'] - first['wall']:.2f} s, "
          f"{len(readings)} readings, slope {rate_gcs:.3f}x on the gcs's clock ({rate:.3f}x on this test's); "
          f"page lag behind the gcs p50 {1000 * np.median(lag):.0f} ms, max {1000 * lag.max():.0f} ms; "
          f"the page's pose went {path:.2f} m (at most {spread:.2f} m from the start), the scene's "
          f"ghost {scene_spread:.2f} m; page pose vs log at the page's t: worst {100 * worst:.1f} cm")
    assert rate_gcs == pytest.approx(2.0, abs=0.05) and rate == pytest.approx(2.0, abs=0.25), (
        [(round(r["wall"] - first["wall"], 2), r["t"], r["playing"]) for r in readings], duration)
    assert np.median(lag) <= 0.5 and lag.max() <= 1.5, lag
    # From just before the move, 8 s of log: the climb to 1.2 m at least (the circle, after the mission).
    assert spread >= 0.8 and scene_spread >= 0.8, (spread, scene_spread, scene)
    assert worst <= 0.05, worst  # and it is the logged flight, at the time the page shows
    if "tracking" in modes:
        assert "tracking" in {r["mode"] for r in readings}, [r["mode"] for r in readings]


def pause_the_replay(page: Page, rig: GcsRig) -> None:
    """Pause: the clock stops, in the page and on the gcs."""
    page.click("#btn-replay-play")
    expect(page.locator("#replay-time")).to_have_attribute("data-playing", "false", timeout=3_000)
    p1, g1 = replay_reading(page), ghost(rig)
    time.sleep(1.0)
    p2, g2 = replay_reading(page), ghost(rig)
    print(f"paused: readout {p1['t']:.3f} -> {p2['t']:.3f} s over 1 s")
    assert abs(p2["t"] - p1["t"]) <= 0.05 and g2["t"] == g1["t"] and not g2["playing"]


def check_the_replayed_plots(page: Page, log: dict, duration: float, opened_ms: float) -> float:
    """The plots show the log, stamped with its own times (before this page was opened), not the live stream.
    Returns the log's start (UNIX ms)."""
    alt = trace(page, "altitude-0")
    assert len(alt["x"]) >= 20, len(alt["x"])
    t0_ms = log["t0"] * 1000
    assert all(t0_ms - 1 <= x <= t0_ms + 1000 * duration + 1 for x in alt["x"]), (alt["x"][:3], t0_ms)
    assert alt["x"][-1] < opened_ms
    z_log = logged_position(log["states"], (alt["x"][-1] - t0_ms) / 1000)[2]
    assert alt["y"][-1] == pytest.approx(z_log, abs=0.02), (alt["y"][-1], z_log)
    assert trace(page, "thrust-0")["x"], "no replayed thrust"
    shot(page, "11-replay")
    return t0_ms


def seek_back_while_paused(page: Page, rig: GcsRig, t0_ms: float) -> None:
    """Seek backwards while paused: the readout, the scene and the plots' window follow."""
    seek(page, 2.0)
    wait_replay_time(page, 2.0, 0.2)
    time.sleep(0.3)
    assert ghost(rig)["t"] == pytest.approx(2.0, abs=1e-6)
    assert max(trace(page, "altitude-0")["x"]) <= t0_ms + 2000 + 1


def back_to_live(page: Page, rig: GcsRig) -> None:
    """Back to live: the replay bar and flag go, the plots are live again, and the gcs ends the session."""
    page.click("#btn-replay-live")
    expect(page.locator("#replay-bar")).to_be_hidden()
    expect(page.locator("#replay-flag")).to_be_hidden()
    expect(page.locator("#plots-title")).to_have_text("Live")
    end = time.monotonic() + 5
    while time.monotonic() < end:
        with rig.http() as c:
            if not c.get("/api/replay").json():
                break
        time.sleep(0.1)
    with rig.http() as c:
        assert c.get("/api/replay").json() == []  # the session ended and its ghost left the scene


def test_console_replays_the_flown_flight(rig, browser):
    """The flown flight's log replayed in the page: open, seek, play at 2x, pause, the replayed plots, seek back,
    the 3D view, back to live; no script error on the page."""
    name = flight_log(rig)
    assert name, "no flight log"
    with rig.http() as c:
        log = c.get(f"/api/logs/{name}/replay", params={"rate": 200}).json()
    modes = {m["mode"]: m["t"] for m in reversed(log["modes"])}  # the first time of each mode
    t_move = modes.get("tracking", modes.get("takeoff"))
    assert t_move is not None, log["modes"]
    context = browser.new_context(viewport=VIEWPORT)
    # The measurements want a responsive page: the 3D view (software WebGL) comes on at the end for the picture.
    context.add_init_script("localStorage.setItem('xwing.view3d', 'off')")
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        opened_ms, duration = open_the_replay(page, rig, name, log)
        # Seek to just before the vehicle starts to move, and play from there.
        readings, scene = play_at_2x_from(page, rig, max(0.0, t_move - 0.5))
        check_the_played_stretch(readings, scene, log, modes, duration)
        # The status strip still shows the live vehicle (on the ground), not the replayed one.
        expect(page.locator("#st-mode")).to_have_text(rest_mode(rig))
        pause_the_replay(page, rig)
        t0_ms = check_the_replayed_plots(page, log, duration, opened_ms)
        seek_back_while_paused(page, rig, t0_ms)

        page.check("#view3d-toggle")
        seek(page, t_move + 1.0)
        wait_3d_rendered(page, "3d-replay")
        shot(page, "12-replay-3d")

        back_to_live(page, rig)
        assert not errors, errors
    finally:
        context.close()
