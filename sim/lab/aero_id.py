"""Identify the wings' lift slope from flight data alone: the ``aero-id`` study (thesis chapter 8).

What the flight process logs is enough: the estimated velocity, attitude and body rates, the rotor speeds and
its aero acceleration estimate a_aero = R (f_T,f / m e_3 - a_B,f) (the term of eq 6.3: what the air does, from
the filtered accelerometer and the filtered rotor thrusts). Nothing of the simulator's polars is used.

The manoeuvre: the wings only show their lift slope in attached flow, with the air along the chord (the thrust
axis). Curved flight and slow cruise meet them across it (alpha 60-90 deg), so the study flies a "yo-yo and
sway": a vertical oscillation (1 m in 3 s, 2.1 m/s at its fastest: air along the chord) with a slower
sideways sway (air across it), which sweeps every wing's angle of attack through about +-15 deg.

The model, per wing i at mid span (arm a_i, normal n_i = z x a_i, chord along body z), from the logged state:
the strip's velocity through the air u = v_B + omega x r_i without its spanwise part, chord and normal parts
v_c, v_n, alpha = atan2(-v_n, v_c), K = 1/2 rho S |u|; lift and drag as sim/aero.py defines them
    F = K CL (v_c n - v_n z) - K CD (v_n n + v_c z),  CL = CL_alpha alpha,  CD = CD0 + k alpha^2.
The regression: the body-x/y components of m a_aero (z is left out: a static thrust map is biased in climb)
against the lift term and the rotor H-force term -c_H sum_i T_i u_edge,i (static-map thrust at the logged speed,
the air's velocity in each tilted disc plane), each regressor passed through the same first-order filter as the
accelerometer so that both sides carry the same lag, and a bias per axis. Samples where any wing is beyond
``alpha_max`` or the air is slow are left out. The two terms are ~0.98 correlated in this manoeuvre (both grow
with the sideways speed, the lift also with |u|): fitted together, sensor noise decides how the force splits
(lift-slope errors -1 to +13 % over seeds 0-3), so by default c_H comes from the airframe file, a rotor property
one measures on a bench; the joint fit and the slope's sensitivity to c_H are reported beside it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from flight.airframe import DEFAULT_AIRFRAME, NU_AIR, RHO_AIR, get_airframe

ALPHA_MAX_DEG = 10.0
"""Samples with a wing beyond this angle of attack are left out (attached flow only) [deg]."""
MIN_SPEED = 1.0
"""... and those where a wing's chord-plane airspeed is below this [m/s]."""


def yoyo(amp_z: float = 1.0, period_z: float = 3.0, amp_y: float = 0.7, period_y: float = 5.3,
         duration: float = 40.0, altitude: float = 2.2, dt: float = 0.2):
    """The identification manoeuvre: z = altitude + amp_z sin(2 pi t / period_z), y a slower sway; both
    ramped in and out over one sway period. Min snap through samples every ``dt``."""
    from flight.traj.minsnap import Constraints
    from flight.traj.planner import PlanOptions, plan_points

    ts = np.arange(0.0, duration + 1e-9, dt)
    ramp = np.clip(np.minimum(ts, duration - ts) / period_y, 0.0, 1.0)
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)
    pts = np.stack([np.zeros_like(ts), ramp * amp_y * np.sin(2 * math.pi * ts / period_y),
                    altitude + ramp * amp_z * np.sin(2 * math.pi * ts / period_z)], axis=1)
    opts = PlanOptions(v_max=6.0, a_max=15.0, yaw="fixed", yaw_deg=0.0)
    return plan_points(pts, np.full(len(ts) - 1, dt), Constraints(), opts, name="aero-id yo-yo",
                       extra_meta={"builtin": "aero-id", "amp_z": amp_z, "amp_y": amp_y})


def _lpf(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """The controller's first-order filter, applied along axis 0."""
    from flight.control.controller import lpf_alpha

    a = lpf_alpha(cutoff_hz, dt)
    y = np.empty_like(x)
    acc = x[0].copy()
    for i in range(len(x)):
        acc += a * (x[i] - acc)
        y[i] = acc
    return y


def regressors(af, rec: np.ndarray):
    """Per sample: the regressor matrix rows for the body x and y force, and the worst |alpha| [rad].

    rec columns: t, v (3, world), q (4, wxyz), gyro (3), aero_accel (3, world), krpm (4)."""
    g = af.params.geometry
    v_w, q, w, krpm = rec[:, 1:4], rec[:, 4:8], rec[:, 8:11], rec[:, 14:18]
    R = _rotations(q)
    v_b = np.einsum("nji,nj->ni", R, v_w)  # R^T v: the body's velocity through still air
    r_mid = g.hub_radius + 0.5 * g.wing_length
    area = g.chord * g.wing_length
    ez = np.array([0.0, 0.0, 1.0])
    lift = np.zeros((len(rec), 3))
    worst = np.zeros(len(rec))
    slow = np.zeros(len(rec), bool)
    for m in af.motors:
        a, n = np.array(m.arm), np.array(m.normal)
        r = a * r_mid + ez * af.quarter_chord_z
        u = v_b + np.cross(w, r)
        u = u - np.outer(u @ a, a)
        vc, vn = u @ ez, u @ n
        speed = np.hypot(vc, vn)
        alpha = np.arctan2(-vn, vc)
        k = 0.5 * RHO_AIR * area * speed
        lift += (k * alpha)[:, None] * (np.outer(vc, n) - np.outer(vn, ez))
        worst = np.maximum(worst, np.abs(alpha))
        slow |= speed < MIN_SPEED
    # Rotor H-force per unit c_H: - sum_i T_i u_edge,i, with T_i from the static map at the logged speed and
    # u_edge,i the air's velocity in rotor i's (tilted) disc plane.
    thrust = np.vectorize(af.thrust_map.thrust, otypes=[float])
    h_force = np.zeros((len(rec), 3))
    for i, m in enumerate(af.motors):
        axis = np.array(m.thrust_axis)
        u = v_b + np.cross(w, np.array(m.position))
        u = u - np.outer(u @ axis, axis)
        h_force -= thrust(krpm[:, i])[:, None] * u
    # In the normal direction, at small alpha, lift and the profile drag are the same function of the state
    # (K v_c (CL_alpha + CD0) alpha): only their sum is seen there, and CD0 is 0.3 % of it; the drag shows
    # in the chord direction, which the fit leaves out, so no drag term is regressed.
    # Body drag (C_D A 0.012 m^2: 0.02 N here, 3 % of the lift) is left out: in this manoeuvre it is the same
    # function of the state as the lift (|v| times the sideways speed) and the two cannot be told apart.
    cols = np.stack([lift, h_force], axis=2)  # (n, 3, 2)
    return cols, worst, slow, R


def _rotations(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)


class Design(NamedTuple):
    """The regression's inputs from one log, built once and solved as often as needed."""

    A: np.ndarray
    """Filtered lift and H-force regressors of the samples used, body x rows then body y rows."""
    b: np.ndarray
    """The body-x/y aero force of those samples [N]."""
    bias: np.ndarray
    """A constant per axis (absorbs accelerometer bias)."""
    samples: int
    alpha_range_deg: float | None
    regressor_correlation: float


def design(af, rec: np.ndarray, accel_cutoff_hz: float, dt: float, alpha_max_deg: float = ALPHA_MAX_DEG) -> Design:
    """Regressors (through the accelerometer's filter) and forces of the samples in attached, not slow flow."""
    cols, worst, slow, R = regressors(af, rec)
    f_w = af.mass * rec[:, 11:14]
    f_b = np.einsum("nji,nj->ni", R, f_w)
    X = _lpf(cols.reshape(len(rec), -1), accel_cutoff_hz, dt).reshape(cols.shape)
    use = (worst < math.radians(alpha_max_deg)) & ~slow
    use[: int(2.0 / dt)] = False  # the filters' start-up
    n = int(use.sum())
    A = np.concatenate([X[use, 0, :], X[use, 1, :]])
    b = np.concatenate([f_b[use, 0], f_b[use, 1]])
    bias = np.zeros((len(A), 2))
    bias[:n, 0] = 1.0
    bias[n:, 1] = 1.0
    corr = float(np.corrcoef(A[:, 0], A[:, 1])[0, 1]) if len(A) > 2 else float("nan")
    return Design(A, b, bias, n, float(math.degrees(worst[use].max())) if n else None, corr)


def solve(d: Design, h_force_coeff: float | None = None) -> dict:
    """Least squares on the body-x/y force; returns the coefficients, the samples used, the fit's R^2 and the
    correlation of the lift and H-force regressors. ``h_force_coeff`` [s/m]: the rotors' H-force coefficient,
    known (subtracted) or None (fitted with the lift slope)."""
    if h_force_coeff is None:
        A, b = np.hstack([d.A, d.bias]), d.b
        coef, *_ = np.linalg.lstsq(A, b, rcond=None)
        fit = A @ coef
    else:
        A, b = np.hstack([d.A[:, :1], d.bias]), d.b - h_force_coeff * d.A[:, 1]
        c, *_ = np.linalg.lstsq(A, b, rcond=None)
        fit = A @ c
        coef = np.array([c[0], h_force_coeff, *c[1:]])
    r2 = 1.0 - float(np.sum((b - fit) ** 2) / max(np.sum((b - b.mean()) ** 2), 1e-12))
    names = ("cl_alpha", "h_force", "bias_x", "bias_y")
    return {"coefficients": dict(zip(names, (float(c) for c in coef), strict=True)), "samples": d.samples,
            "r2": r2, "alpha_range_deg": d.alpha_range_deg, "regressor_correlation": d.regressor_correlation}


def true_lift_slope(af, speed: float, secant_to_deg: float | None = None) -> float:
    """The simulator's lift slope (finite-span polar of the airframe's section at the flight's Reynolds
    number), per radian: from +-3 deg, or with ``secant_to_deg`` the least-squares slope of CL = s alpha over
    |alpha| <= that angle (what a linear fit over that range should find; the polar steepens past ~3 deg)."""
    from sim.aero import wing_aspect_ratio
    from sim.polars import section_polar

    wp = af.params.wing
    re = speed * af.params.geometry.chord / NU_AIR
    p = section_polar(wp.airfoil, re, wing_aspect_ratio(af) if wp.finite_span else None, wp.oswald)
    if secant_to_deg is not None:
        a = np.linspace(-secant_to_deg, secant_to_deg, 81)
        cl = np.array([p.at(float(x))[0] for x in a])
        ar = np.radians(a)
        return float(np.sum(cl * ar) / np.sum(ar * ar))
    cl_hi, cl_lo = p.at(3.0)[0], p.at(-3.0)[0]
    return float((cl_hi - cl_lo) / math.radians(6.0))


def aero_id_study(airframe: str = DEFAULT_AIRFRAME, seeds=(0, 1, 2), noise: bool = True,
                  controller: str = "indi", h_force: str = "airframe", **manoeuvre) -> dict:
    """Fly the yo-yo per seed (noisy and clean sensors) and identify the lift slope from each log.

    ``h_force``: "airframe" takes the rotors' H-force coefficient from the airframe file (a property of the
    rotor, from a bench or the literature) and fits the lift slope and the biases; "fit" fits it too. In this
    manoeuvre the lift and H-force regressors are ~0.98 correlated (both grow with the sideways speed), so a
    joint fit lets the noise decide how the force splits between them; every run reports both, and how far a
    20 % error in the coefficient moves the slope."""
    if h_force not in ("airframe", "fit"):
        raise ValueError(f"h_force must be 'airframe' or 'fit' (got {h_force!r})")
    from flight.control.params import controller_params
    from sim.lab.experiment import ExperimentSpec, fly

    af = get_airframe(airframe)
    if af.params.wing is None:
        raise ValueError(f"airframe '{airframe}' has no wings to identify")
    params = controller_params(variant=controller)
    traj = yoyo(**manoeuvre)
    c_h = af.params.rotor.h_force_coeff
    runs = []
    for seed in seeds:
        for noisy in ((True, False) if noise else (False,)):
            rec: list = []
            spec = ExperimentSpec(name="aero-id", airframe=airframe, controller=controller, seed=seed, noise=noisy)
            r = fly(spec, traj, (0.0, traj.duration), "the whole manoeuvre", record=rec)
            data = np.asarray(rec, float)
            d = design(af, data, params.accel_cutoff_hz, 1.0 / params.rate_hz)
            joint = solve(d)
            res = joint if h_force == "fit" else solve(d, c_h)
            off = solve(d, 1.2 * res["coefficients"]["h_force"])
            speeds = np.linalg.norm(data[:, 1:4], axis=1)
            v_med = float(np.median(speeds[speeds > MIN_SPEED]))
            truth = true_lift_slope(af, v_med)
            est = res["coefficients"]["cl_alpha"]
            runs.append({"seed": seed, "noise": noisy, "cl_alpha": est, "truth": truth,
                         "error": est / truth - 1.0, "truth_secant": true_lift_slope(af, v_med, ALPHA_MAX_DEG),
                         "samples": res["samples"], "r2": res["r2"],
                         "alpha_range_deg": res["alpha_range_deg"], "coefficients": res["coefficients"],
                         "h_force": h_force, "regressor_correlation": joint["regressor_correlation"],
                         "joint_fit_error": joint["coefficients"]["cl_alpha"] / truth - 1.0,
                         "joint_fit_h_force": joint["coefficients"]["h_force"],
                         "h_force_20pct_shift": off["coefficients"]["cl_alpha"] / est - 1.0,
                         "rms_position_error": r.rms_position_error})
    noisy = [r["error"] for r in runs if r["noise"]]
    return {"study": "aero-id", "airframe": airframe, "manoeuvre": traj.metadata.get("name"),
            "alpha_max_deg": ALPHA_MAX_DEG, "h_force": h_force, "h_force_coeff": c_h, "runs": runs,
            "max_abs_error_noisy": max(abs(e) for e in noisy) if noisy else None}
