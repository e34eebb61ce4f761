"""Controller parameters: gains, filter cut-offs, switches; typed, bounded, validated (pydantic)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

VARIANTS = ("indi", "ndi", "indi-noaero", "ndi-aero")
"""indi: the thesis stack (INDI moments + aero feedforward); ndi: nominal NDI moments, no aero feedforward
(thesis 8.5 baseline); indi-noaero: INDI without the feedforward; ndi-aero: the feedforward without INDI."""


class ControllerParamsError(ValueError):
    """A bad controller parameter; the message names it and its limit."""


class ControllerParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    variant: Literal["indi", "ndi", "indi-noaero", "ndi-aero"] = Field("indi", description="controller structure")
    rate_hz: float = Field(500.0, ge=50.0, le=4000.0, description="inner-loop rate (the IMU rate) [Hz]")
    # Outer loop (eq 6.2), per axis x, y, z.
    kp_xy: float = Field(24.0, ge=0.0, le=400.0, description="position gain, horizontal [1/s^2]")
    kp_z: float = Field(30.0, ge=0.0, le=400.0, description="position gain, vertical [1/s^2]")
    kv_xy: float = Field(9.0, ge=0.0, le=60.0, description="velocity gain, horizontal [1/s]")
    kv_z: float = Field(10.0, ge=0.0, le=60.0, description="velocity gain, vertical [1/s]")
    # Attitude (eq 6.6-6.8) and rate (6.9).
    katt_xy: float = Field(14.0, ge=0.0, le=100.0, description="tilt gain [1/s]")
    katt_z: float = Field(
        1.0, ge=0.0, le=100.0, description="yaw gain [1/s] (low: the X-wing has little yaw authority, see docs)"
    )
    krate_xy: float = Field(40.0, ge=0.0, le=500.0, description="roll/pitch rate gain [1/s]")
    krate_z: float = Field(4.0, ge=0.0, le=500.0, description="yaw rate gain [1/s]")
    rate_feedforward: bool = Field(
        True, description="add body rates and angular accelerations from the reference's jerk and yaw rate"
    )
    # Filters (first-order low-pass, thesis 6.5).
    indi_cutoff_hz: float = Field(30.0, ge=1.0, le=200.0, description="LPF of gyro and rotor thrusts (the SAME) [Hz]")
    accel_cutoff_hz: float = Field(8.0, ge=0.5, le=100.0, description="LPF of the accelerometer for 6.3 [Hz]")
    indi_sync_ticks: int = Field(
        2, ge=0, le=20, description="delay of the gyro path to match the ESC telemetry delay [ticks]"
    )
    indi_yaw: bool = Field(
        False, description="yaw moment by INDI too; False: from the NDI request as thesis 6.15 (yaw oscillations)"
    )
    # Switches.
    indi_min_height: float = Field(0.5, ge=0.0, le=10.0, description="NDI below this height (6.3.2) [m]")
    aero_min_height: float = Field(0.5, ge=0.0, le=10.0, description="aero feedforward above this height [m]")
    heading_speed: float = Field(0.2, ge=0.0, le=5.0, description="heading from velocity above this speed [m/s]")
    heading_from_velocity: bool = Field(
        True, description="6.4's coordinated-turn heading when moving; False: always the reference yaw"
    )
    degeneracy_deg: float = Field(5.0, ge=0.1, le=45.0, description="anti-degeneracy angle (6.4) [deg]")
    aero_accel_limit: float = Field(30.0, ge=0.0, le=100.0, description="clamp of the aero feedforward [m/s^2]")
    aero_lateral_hz: float = Field(
        0.3, ge=0.0, le=100.0,
        description="LPF of the aero feedforward across the path in straight flight [Hz] (0: off, the thesis's 6.3)",
    )
    aero_longitudinal_hz: float = Field(
        1.0, ge=0.0, le=100.0,
        description="LPF of the aero feedforward along the path and vertically in fast flight [Hz] (0: off, 6.3)",
    )
    aero_lateral_speed: float = Field(
        4.0, gt=0.0, le=50.0,
        description="reference speed from which the slow aero filters apply in full (none below half of it) [m/s]",
    )
    aero_turn_accel: float = Field(
        24.5, ge=9.81, le=100.0,
        description="reference lateral acceleration from which the aero feedforward is unfiltered (slowed "
                    "in full 1 g below it) [m/s^2]",
    )
    tilt_max_deg: float = Field(85.0, ge=10.0, le=89.0, description="commanded tilt limit [deg]")
    wing_guidance: bool = Field(
        False, description=("incremental guidance through the controller's wing model in place of the aero"
                            " feedforward 6.3: flies the wing-borne branch and the transitions planned to it"
                            " (docs/controller.md)"),
    )
    guidance_tilt_max_deg: float = Field(
        89.0, ge=10.0, le=89.0,
        description="the guidance's tilt limit [deg] (the AG25 cruises at 87 deg at 14 m/s)",
    )
    guidance_relax: float = Field(
        0.3, gt=0.0, le=1.0,
        description=("share of the guidance's attitude step taken per tick [-] (0.1: the pitch-over departs;"
                     " 0.5: the AG25 braking at 12 m/s oscillates at 3 Hz)"),
    )
    guidance_branch_weight: float = Field(
        30.0, ge=0.0, le=1000.0,
        description=("pull of the guidance's pitch step towards the wing model's tilt for the reference (the"
                     " planned one where the trajectory has it) [m/s^2 per rad]; 0: none"),
    )
    guidance_damping: float = Field(
        0.5, ge=0.0, le=10.0, description="cost of an attitude step in the guidance's least squares [m/s^2 per rad]"
    )
    # Actuators.
    thrust_min: float = Field(0.3, ge=0.0, le=10.0, description="lowest motor thrust in flight [N]")
    thrust_max_fraction: float = Field(1.0, ge=0.3, le=1.0, description="usable share of max thrust [-]")


def controller_params(**kw) -> ControllerParams:
    """Build parameters, turning pydantic's error into one that names the field and limit."""
    try:
        return ControllerParams(**kw)
    except ValidationError as err:
        msgs = [f"controller parameter '{'.'.join(map(str, e['loc']))}': {e['msg']} (got {e.get('input')!r})"
                for e in err.errors()]
        raise ControllerParamsError("\n".join(msgs)) from None
