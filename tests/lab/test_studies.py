"""The thesis's experiments as reports: the thrust-map fits recover the airframe's map, real bench CSVs are
fitted or refused clearly, and the HTML reports render in headless Chromium with no console error."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from sim.lab.studies import StudyError, read_bench_csv, thrust_map_study

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--no-first-run"]


def test_thrust_map_recovers_the_true_map():
    res = thrust_map_study(seed=3)
    tr = res["truth"]
    one = res["runs"]["1_powered"]["fit"]
    q = one["thrust_vs_krpm"]
    assert q["r2"] >= 0.99
    assert q["a"] == pytest.approx(tr["a"], rel=0.01) and q["c"] == pytest.approx(tr["c"], abs=0.02)
    assert q["b"] == pytest.approx(tr["b"], abs=0.01)
    assert one["max_thrust_curve_error_share"] < 0.002  # the fitted curve within 0.2 % of full thrust
    # The speed map at the reference voltage: the airframe's slope and offset to 0.5 %.
    at_ref = one["krpm_vs_command_at_v_ref"]
    assert at_ref["r2"] >= 0.99
    assert at_ref["slope"] == pytest.approx(tr["slope"], rel=0.005)
    assert at_ref["offset"] == pytest.approx(tr["offset"], rel=0.005)
    # Four motors sag the pack more: lower speeds at the same command, a lower raw slope.
    four = res["runs"]["4_powered"]
    assert four["fit"]["krpm_vs_command"]["slope"] < one["krpm_vs_command"]["slope"] - 1.0
    assert min(four["data"]["voltage"]) < min(res["runs"]["1_powered"]["data"]["voltage"]) - 1.0


def test_bench_csv_is_fitted_and_bad_files_refused(tmp_path):
    rng = np.random.default_rng(0)
    u = np.linspace(0.1, 1.0, 12)
    k = 19.26 * u + 3.65
    t = 0.0515 * k * k - 0.0902 * k - 0.996 + rng.normal(0, 0.05, len(k))
    good = tmp_path / "bench.csv"
    good.write_text("command,rpm,thrust\n" + "".join(f"{a},{1000 * b},{c}\n" for a, b, c in zip(u, k, t, strict=True)))
    res = thrust_map_study(seed=0, bench_csv=str(good))
    q = res["user_bench"]["fit"]["thrust_vs_krpm"]
    assert q["r2"] > 0.99 and q["a"] == pytest.approx(0.0515, rel=0.05)
    assert res["user_bench"]["fit"]["krpm_vs_command"]["slope"] == pytest.approx(19.26, rel=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("cmd,thrust\n0.1,1\n")
    with pytest.raises(StudyError, match="needs columns command, rpm"):
        read_bench_csv(bad)
    bad.write_text("command,rpm,thrust\n0.1,4000,x\n")
    with pytest.raises(StudyError, match="line 2: not a number"):
        read_bench_csv(bad)
    r = subprocess.run([sys.executable, "-m", "xwing", "experiments", "thrust-map", "--out", str(tmp_path / "o"),
                        "--bench-csv", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "line 2" in r.stderr


@pytest.mark.browser
@pytest.mark.slow
def test_reports_render_in_chromium_without_errors(tmp_path):
    from playwright.sync_api import sync_playwright

    out = tmp_path / "reports"
    r = subprocess.run([sys.executable, "-m", "xwing", "experiments", "all", "--out", str(out), "--json",
                        "--speeds", "4,8"], capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["agility"]["indi_error_cut"] >= 0.70
    eff = {(r["airframe"], r["speed"]): r for r in res["efficiency"]["rows"]}
    assert len(eff) == 6
    for key in (("xwing-naca0015", 4.0), ("xwing-naca0015", 8.0), ("quad", 4.0), ("quad", 8.0)):
        e = eff[key]
        # Closed loop on the hall's racetrack (turns included) against straight steady trim: within 15 %.
        assert not e["departed"] and e["rms_position_error"] < 0.05, (key, e)
        assert e["mean_power"] == pytest.approx(e["trim_power"], rel=0.15), (key, e)
    # Below the wing-borne speed the wings are weight and drag: the quad needs less power (63-69 % by trim).
    assert eff[("quad", 8.0)]["mean_power"] < 0.75 * eff[("xwing-naca0015", 8.0)]["mean_power"]
    # ... though they carry a share of it at 8 m/s, as trim says (12 %).
    assert eff[("xwing-naca0015", 8.0)]["wing_lift_share"] == pytest.approx(0.124, abs=0.04)
    base = {(r["trajectory"], r["wings"], r["controller"]): r["error"] for r in res["baseline"]["rows"]}
    for wings in ("wings", "no wings"):  # section 8.5: INDI ahead of NDI, with and without wings
        assert base[("3 g circle r 2.5 m", wings, "indi")] < 0.5 * base[("3 g circle r 2.5 m", wings, "ndi")]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        for name in ("index", *res):
            page.goto((out / f"{name}.html").as_uri())
            if name == "index":
                assert page.locator("a").count() == 2 * len(res)
                continue
            page.wait_for_selector(".js-plotly-plot .main-svg", timeout=20000)
            plot = page.locator(".js-plotly-plot").first
            png = plot.screenshot()
            (tmp_path / f"{name}.png").write_bytes(png)
            pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
            colours = len(np.unique(pixels, axis=0))
            assert colours > 50, (name, colours)  # axes, grid, markers and lines in several colours
            n_traces = page.evaluate("document.querySelector('.js-plotly-plot').data.length")
            assert n_traces >= 1
        browser.close()
    assert not errors, errors


@pytest.mark.slow
def test_aero_id_recovers_the_lift_slope_from_noisy_flight_data():
    from sim.lab.aero_id import aero_id_study

    res = aero_id_study(seeds=(0, 1, 2))
    assert len(res["runs"]) == 6
    for r in res["runs"]:
        # The yo-yo was flown (not a departure), in attached flow, with enough samples.
        assert r["rms_position_error"] < 0.05 and r["samples"] > 800 and r["alpha_range_deg"] <= 10.0, r
        # Measured (seeds 0-7): noisy +4.3 to +7.1 %, clean +5.8 % against the +-3 deg slope; the clean fit
        # finds the polar's secant slope over the +-10 deg it sees (the polar steepens past 3 deg) to 1-2 %.
        assert abs(r["error"]) < (0.10 if r["noise"] else 0.07), r
        if not r["noise"]:
            assert abs(r["cl_alpha"] / r["truth_secant"] - 1.0) < 0.02, r
        # Why c_H comes from the airframe: the lift and H-force regressors are this correlated in the yo-yo.
        assert r["regressor_correlation"] > 0.95 and r["h_force"] == "airframe"
        assert -0.06 < r["h_force_20pct_shift"] < -0.02, r  # measured -3.6 to -3.8 % per +20 % of c_H
    truth = res["runs"][0]["truth"]
    assert 3.0 < truth < 5.5  # the finite-span polar's slope [1/rad] (2 pi / (1 + 2 / AR) territory)
    with pytest.raises(ValueError, match="h_force must be 'airframe' or 'fit'"):
        aero_id_study(seeds=(0,), h_force="guess")
