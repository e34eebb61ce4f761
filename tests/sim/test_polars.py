"""Section polars agree with the thesis figures (table 8.1, section 5.1.3, figure captions)."""

import numpy as np
import pytest

from sim.polars import PolarError, section_polar


def _attached(key, re):
    p = section_polar(key, re)
    m = np.abs(p.alpha_deg) <= 20.0
    return p, p.alpha_deg[m], p.cl[m], p.cd[m]


def _max_ld(key, re):
    _, a, cl, cd = _attached(key, re)
    ld = cl / cd
    i = int(np.argmax(ld))
    return ld[i], a[i], cl[i], cd[i]


@pytest.mark.parametrize(
    ("key", "re", "ld", "alpha_ld", "cl_max", "alpha_clmax", "cd_min"),
    [
        ("naca0015", 2e5, 46.4, 7.0, 1.05, 13.0, 0.010),
        ("ag25", 2e5, 66.4, 5.0, 1.27, 11.0, 0.008),
        ("naca0015", 1e5, 37.1, 6.0, 0.97, 12.0, 0.015),
        ("ag25", 1e5, 53.0, 5.0, 1.20, 10.0, 0.011),
    ],
)
def test_attached_flow_matches_thesis(key, re, ld, alpha_ld, cl_max, alpha_clmax, cd_min):
    p, a, cl, cd = _attached(key, re)
    got_ld, got_alpha, _, _ = _max_ld(key, re)
    assert got_ld == pytest.approx(ld, rel=0.005)
    assert got_alpha == pytest.approx(alpha_ld, abs=0.5)
    i = int(np.argmax(cl))
    assert cl[i] == pytest.approx(cl_max, abs=0.005)
    assert a[i] == pytest.approx(alpha_clmax, abs=0.5)
    assert cd.min() == pytest.approx(cd_min, abs=0.0005)


def test_naca0015_cruise_values_section_5_1_3_and_table_8_1():
    p = section_polar("naca0015", 2e5)
    cl10, cd10, _ = p.at(10.0)
    assert cl10 == pytest.approx(0.97, abs=0.005)
    assert cd10 == pytest.approx(0.025, abs=0.001)
    cl4, cd4, _ = p.at(4.0)
    cl6, cd6, _ = p.at(6.0)
    assert cl4 / cd4 == pytest.approx(34.3, rel=0.005)
    assert cl6 / cd6 == pytest.approx(43.9, rel=0.005)
    _, _, cl_ld, cd_ld = _max_ld("naca0015", 2e5)
    assert round(float(cl_ld), 2) == 0.81 and round(float(cd_ld), 3) == 0.018


def test_ag25_cruise_values_table_8_1():
    p = section_polar("ag25", 2e5)
    for alpha, ld in ((4.0, 66.2), (6.0, 64.4)):
        cl, cd, _ = p.at(alpha)
        assert cl / cd == pytest.approx(ld, rel=0.005)
    _, _, cl_ld, cd_ld = _max_ld("ag25", 2e5)
    assert round(float(cl_ld), 2) == 0.83 and round(float(cd_ld), 3) == 0.013


def test_full_range_flat_plate_and_symmetry():
    p = section_polar("naca0015", 2e5)
    cl, cd, cm = p.at(np.array([90.0, -90.0, 45.0, 180.0, -180.0]))
    assert cd[0] == pytest.approx(2.0, abs=1e-9) and cl[0] == pytest.approx(0.0, abs=1e-9)
    assert cl[2] == pytest.approx(0.99, abs=1e-9)  # 1.98 sin 45 cos 45
    assert cm[0] < -0.4 and cm[1] > 0.4  # centre of pressure at mid chord broadside
    assert cl[3] == pytest.approx(0.0, abs=1e-9) and cl[4] == pytest.approx(0.0, abs=1e-9)
    a = np.linspace(-180, 180, 1441)
    cl_a, cd_a, cm_a = p.at(a)
    cl_m, cd_m, cm_m = p.at(-a)
    assert np.allclose(cl_a, -cl_m, atol=1e-12) and np.allclose(cd_a, cd_m, atol=1e-12)
    assert np.allclose(cm_a, -cm_m, atol=1e-12)


@pytest.mark.parametrize("key", ["naca0015", "ag25"])
def test_full_range_is_continuous(key):
    p = section_polar(key, 2e5)
    # Every step of 0.25 deg changes the coefficients by less than 0.05: no jumps at the blends.
    for arr in (p.cl, p.cd, p.cm):
        assert np.max(np.abs(np.diff(arr))) < 0.05
    assert np.all(p.cd > 0.0)


def test_finite_span_correction_reduces_lift_slope_and_adds_induced_drag():
    p2 = section_polar("naca0015", 2e5)
    ar = 5.4
    p3 = section_polar("naca0015", 2e5, aspect_ratio=ar, oswald=0.85)
    cl2, _, _ = p2.at(2.0)
    cl3, cd3, _ = p3.at(2.0)
    a0 = cl2 / np.radians(2.0)
    # Lifting line: a = a0 / (1 + a0 / (pi e AR)) within 2 %.
    assert cl3 / np.radians(2.0) == pytest.approx(a0 / (1 + a0 / (np.pi * 0.85 * ar)), rel=0.02)
    cl7, cd7, _ = p3.at(7.0)
    cl7_2d, _, _ = p2.at(7.0)
    a_eff = 7.0 - np.degrees(cl7 / (np.pi * 0.85 * ar))
    _, cd_eff, _ = p2.at(a_eff)
    assert cd7 == pytest.approx(cd_eff + cl7**2 / (np.pi * 0.85 * ar), rel=1e-3)
    assert cl7 < cl7_2d


def test_reynolds_interpolation_between_tables():
    lo, mid, hi = (section_polar("naca0015", re).at(0.0)[1] for re in (1e5, np.sqrt(1e5 * 2e5), 2e5))
    assert mid == pytest.approx(0.5 * (lo + hi), rel=1e-9)  # linear in log Re
    assert section_polar("naca0015", 5e4).at(0.0)[1] == pytest.approx(lo)  # clamped below the data


def test_bad_polar_requests():
    with pytest.raises(PolarError, match="unknown airfoil 'naca2412'"):
        section_polar("naca2412", 2e5)
    with pytest.raises(PolarError, match="Reynolds number must be finite"):
        section_polar("naca0015", float("nan"))
    with pytest.raises(PolarError, match=r"aspect ratio must be in \[0.5, 50\]"):
        section_polar("naca0015", 2e5, aspect_ratio=0.1)
