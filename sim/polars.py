"""Section polars over the full -180..180 deg angle-of-attack range.

Attached flow comes from knot tables (``sim/airfoils/*.toml``) fitted to the XFLR5 figures of thesis table
8.1 and figures 8.4-8.7, interpolated in angle with a monotone cubic (Fritsch-Carlson) and in Reynolds
number linearly in log(Re). Past the last knot the coefficients blend into a flat plate
(CL = CD90 sin a cos a, CD = CD0 + CD90 sin^2 a, centre of pressure moving from the quarter chord to
mid chord at 90 deg and the three-quarter chord at 180 deg). Near 180 deg (trailing edge first) a reversed
section keeps a reduced attached lift slope. An optional lifting-line correction turns the section polar
into a finite wing's (induced angle CL/(pi e AR), induced drag CL^2/(pi e AR), Viterna's CD90 for low AR).

Angles here are in degrees (tables) but :class:`PolarLookup` takes radians for per-step code.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path

import numpy as np

AIRFOIL_DIR = Path(__file__).with_name("airfoils")
ATTACHED_LIMIT_DEG = 20.0
"""Attached tables cover |alpha| <= this [deg]; beyond it the flat-plate blend starts."""
FLAT_PLATE_FROM_DEG = 32.0
"""Fully flat plate from this |alpha| on [deg]."""
REVERSED_LIMIT_DEG = 10.0
"""Reversed-flow attached region |alpha -+ 180| <= this [deg], blended out by REVERSED_BLEND_TO_DEG."""
REVERSED_BLEND_TO_DEG = 22.0
CD90_2D = 1.98
"""Flat-plate normal-force coefficient, infinite span (Hoerner) [-]."""
CD0_FLAT = 0.02
"""Skin-friction drag of the flat-plate model at zero incidence [-]."""
GRID_STEP_DEG = 0.25
ROD_CD = 1.1
"""Drag coefficient of a round rod in cross-flow, subcritical Re (the quad's arms) [-]."""


class PolarError(ValueError):
    """Unknown airfoil or bad polar data."""


@dataclass(frozen=True)
class KnotTable:
    re: float
    alpha_deg: np.ndarray
    cl: np.ndarray
    cd: np.ndarray


@dataclass(frozen=True)
class Section:
    """A 2D section: attached-flow knot tables at several Reynolds numbers."""

    key: str
    name: str
    symmetric: bool
    cm0: float
    tables: tuple[KnotTable, ...]

    @property
    def re_range(self) -> tuple[float, float]:
        return self.tables[0].re, self.tables[-1].re


def available_sections() -> list[str]:
    return sorted([p.stem for p in AIRFOIL_DIR.glob("*.toml")] + ["rod"])


@cache
def load_section(key: str) -> Section:
    """Load a section by key ('naca0015', 'ag25', 'rod')."""
    if key == "rod":
        a = np.array([-180.0, 180.0])
        return Section("rod", "round rod", True, 0.0, (KnotTable(1e4, a, np.zeros(2), np.full(2, ROD_CD)),))
    path = AIRFOIL_DIR / f"{key}.toml"
    if not path.exists():
        raise PolarError(f"unknown airfoil '{key}'; known: {', '.join(available_sections())}")
    data = tomllib.loads(path.read_text())
    tables = []
    for i, entry in enumerate(data["polar"]):
        a = np.asarray(entry["alpha"], float)
        cl = np.asarray(entry["cl"], float)
        cd = np.asarray(entry["cd"], float)
        if not (len(a) == len(cl) == len(cd)) or np.any(np.diff(a) <= 0) or np.any(cd <= 0):
            raise PolarError(f"{path}: polar {i}: alpha must increase and alpha, cl, cd have one length")
        if data["symmetric"]:
            if a[0] != 0.0:
                raise PolarError(f"{path}: polar {i}: a symmetric section's table starts at alpha = 0")
            a = np.concatenate([-a[:0:-1], a])
            cl = np.concatenate([-cl[:0:-1], cl])
            cd = np.concatenate([cd[:0:-1], cd])
        tables.append(KnotTable(float(entry["re"]), a, cl, cd))
    tables.sort(key=lambda t: t.re)
    return Section(key, data["name"], bool(data["symmetric"]), float(data.get("cm", 0.0)), tuple(tables))


def pchip(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """Monotone piecewise-cubic Hermite interpolation (Fritsch-Carlson); xq clipped to [x0, xn]."""
    h = np.diff(x)
    delta = np.diff(y) / h
    d = np.zeros_like(y)
    for k in range(1, len(x) - 1):
        if delta[k - 1] * delta[k] > 0.0:
            w1 = 2.0 * h[k] + h[k - 1]
            w2 = h[k] + 2.0 * h[k - 1]
            d[k] = (w1 + w2) / (w1 / delta[k - 1] + w2 / delta[k])
    d[0], d[-1] = delta[0], delta[-1]
    xq = np.clip(xq, x[0], x[-1])
    k = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, len(x) - 2)
    t = (xq - x[k]) / h[k]
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * y[k] + (t3 - 2 * t2 + t) * h[k] * d[k]
            + (-2 * t3 + 3 * t2) * y[k + 1] + (t3 - t2) * h[k] * d[k + 1])


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Polar:
    """Full-range coefficients on a uniform grid of angle of attack [deg]."""

    alpha_deg: np.ndarray
    cl: np.ndarray
    cd: np.ndarray
    cm: np.ndarray
    re: float
    aspect_ratio: float | None

    def at(self, alpha_deg):
        """(CL, CD, CM) at angle(s) of attack [deg], wrapped into -180..180."""
        a = (np.asarray(alpha_deg, float) + 180.0) % 360.0 - 180.0
        return (np.interp(a, self.alpha_deg, self.cl), np.interp(a, self.alpha_deg, self.cd),
                np.interp(a, self.alpha_deg, self.cm))


def _attached(section: Section, re: float, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attached CL, CD at ``re`` on ``alpha`` (held at the table edges outside it)."""
    tabs = section.tables
    if len(tabs) == 1 or re <= tabs[0].re:
        lo = hi = tabs[0]
    elif re >= tabs[-1].re:
        lo = hi = tabs[-1]
    else:
        i = max(k for k in range(len(tabs)) if tabs[k].re <= re)
        lo, hi = tabs[i], tabs[min(i + 1, len(tabs) - 1)]
    cl_lo, cd_lo = pchip(lo.alpha_deg, lo.cl, alpha), pchip(lo.alpha_deg, lo.cd, alpha)
    if hi is lo:
        return cl_lo, cd_lo
    w = (math.log(re) - math.log(lo.re)) / (math.log(hi.re) - math.log(lo.re))
    cl_hi, cd_hi = pchip(hi.alpha_deg, hi.cl, alpha), pchip(hi.alpha_deg, hi.cd, alpha)
    return (1 - w) * cl_lo + w * cl_hi, (1 - w) * cd_lo + w * cd_hi


def section_polar(key: str, re: float, aspect_ratio: float | None = None, oswald: float = 0.85) -> Polar:
    """The full-range polar of section ``key`` at Reynolds number ``re``.

    With ``aspect_ratio`` the lifting-line finite-wing correction is applied (see module docstring).
    """
    if not (math.isfinite(re) and re > 0):
        raise PolarError(f"Reynolds number must be finite and > 0 (got {re})")
    if aspect_ratio is not None and not (0.5 <= aspect_ratio <= 50.0):
        raise PolarError(f"aspect ratio must be in [0.5, 50] (got {aspect_ratio})")
    section = load_section(key)
    n = int(round(360.0 / GRID_STEP_DEG)) + 1
    alpha = np.linspace(-180.0, 180.0, n)
    rad = np.radians(alpha)
    if key == "rod":
        return Polar(alpha, np.zeros(n), np.full(n, ROD_CD), np.zeros(n), re, aspect_ratio)
    cd90 = CD90_2D if aspect_ratio is None else min(CD90_2D, 1.11 + 0.018 * aspect_ratio)
    s, c = np.sin(rad), np.cos(rad)
    cl_fp = cd90 * s * c
    cd_fp = CD0_FLAT + cd90 * s * s
    x_cp = 0.5 - 0.25 * c
    cm_fp = -(x_cp - 0.25) * cd90 * s

    a_att = np.clip(alpha, -ATTACHED_LIMIT_DEG, ATTACHED_LIMIT_DEG)
    cl_att, cd_att = _attached(section, re, a_att)
    cm_att = np.full(n, section.cm0)
    w_att = 1.0 - _smoothstep((np.abs(alpha) - ATTACHED_LIMIT_DEG) / (FLAT_PLATE_FROM_DEG - ATTACHED_LIMIT_DEG))

    # Reversed flow: beta = alpha -+ 180, the section flies trailing edge first.
    beta = np.where(alpha >= 0.0, alpha - 180.0, alpha + 180.0)
    b_att = np.clip(beta, -ATTACHED_LIMIT_DEG, ATTACHED_LIMIT_DEG)
    cl_b, cd_b = _attached(section, re, b_att)
    cl_bm, cd_bm = _attached(section, re, -b_att)
    cl_rev = 0.7 * 0.5 * (cl_b - cl_bm)  # odd part: camber does not help backwards
    cd_rev = 1.5 * 0.5 * (cd_b + cd_bm)
    cm_rev = 0.5 * cl_rev
    w_rev = 1.0 - _smoothstep((np.abs(beta) - REVERSED_LIMIT_DEG) / (REVERSED_BLEND_TO_DEG - REVERSED_LIMIT_DEG))

    cl = w_att * cl_att + w_rev * cl_rev + (1.0 - w_att - w_rev) * cl_fp
    cd = w_att * cd_att + w_rev * cd_rev + (1.0 - w_att - w_rev) * cd_fp
    cm = w_att * cm_att + w_rev * cm_rev + (1.0 - w_att - w_rev) * cm_fp
    if aspect_ratio is not None:
        k = 1.0 / (math.pi * oswald * aspect_ratio)
        cl3 = cl.copy()
        for _ in range(60):
            a_eff = (alpha - np.degrees(k * cl3) + 180.0) % 360.0 - 180.0
            cl3 = 0.5 * cl3 + 0.5 * np.interp(a_eff, alpha, cl)
        a_eff = (alpha - np.degrees(k * cl3) + 180.0) % 360.0 - 180.0
        cd = np.interp(a_eff, alpha, cd) + k * cl3 * cl3
        cm = np.interp(a_eff, alpha, cm)
        cl = cl3
    return Polar(alpha, cl, cd, cm, re, aspect_ratio)


class PolarLookup:
    """Per-step polar lookup: tables at log-spaced Reynolds bins.

    ``tables[bin, i]`` is the row (cl, dcl, cd, dcd, cm, dcm) of grid point i on a uniform grid starting at -pi
    with step ``step_rad`` (float64, shape bins x points x 6); the compiled strip sums index it directly (see
    sim/aero.py).
    """

    def __init__(self, key: str, aspect_ratio: float | None, oswald: float, bins: int = 25):
        section = load_section(key)
        re_lo, re_hi = section.re_range
        self.step_rad = math.radians(GRID_STEP_DEG)
        self.inv_step = 1.0 / self.step_rad
        if re_hi <= re_lo:
            bins = 1
        self.log_re_lo = math.log(re_lo)
        self.inv_log_step = (bins - 1) / (math.log(re_hi) - math.log(re_lo)) if bins > 1 else 0.0
        self.bins = bins
        tables = []
        for b in range(bins):
            re = math.exp(self.log_re_lo + (b / self.inv_log_step if bins > 1 else 0.0))
            p = section_polar(key, re, aspect_ratio, oswald)
            # Per grid point (cl, dcl, cd, dcd, cm, dcm): value and step to the next point, so per-step code
            # interpolates with one list index; a last guard row makes index n - 1 safe too.
            cl, cd, cm = p.cl.tolist(), p.cd.tolist(), p.cm.tolist()
            rows = [(cl[i], cl[i + 1] - cl[i], cd[i], cd[i + 1] - cd[i], cm[i], cm[i + 1] - cm[i])
                    for i in range(len(cl) - 1)]
            rows.append((cl[-1], 0.0, cd[-1], 0.0, cm[-1], 0.0))
            tables.append(rows)
        self.tables = np.array(tables, dtype=np.float64)
        # Squared chord-plane speed at each bin boundary, for bisect in per-step code: bin_for_speed2.
        self.re_edges = [math.exp(self.log_re_lo + (b + 0.5) / self.inv_log_step) for b in range(bins - 1)] \
            if bins > 1 else []

    def edges_speed2(self, re_per_speed: float) -> list[float]:
        """Bin boundaries as squared speed for a chord: bisect_right(edges, v^2) is the bin index."""
        return [(re / re_per_speed) ** 2 for re in self.re_edges]

    def bin_for(self, re: float) -> int:
        """Index of the Reynolds bin nearest ``re`` (clamped to the tables' range)."""
        if re <= 0.0 or self.bins == 1:
            return 0
        b = int((math.log(re) - self.log_re_lo) * self.inv_log_step + 0.5)
        return 0 if b < 0 else (self.bins - 1 if b >= self.bins else b)


@lru_cache(maxsize=32)
def polar_lookup(key: str, aspect_ratio: float | None, oswald: float) -> PolarLookup:
    """Shared, read-only lookup tables (building them takes tens of milliseconds)."""
    return PolarLookup(key, aspect_ratio, oswald)
