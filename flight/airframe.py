"""Airframe parameters: typed, bounded, validated on load, and the geometry derived from them.

An airframe is a TOML file (``flight/airframes/<name>.toml``). Every field has a type, a unit, a range and a
default; a file with a bad value is refused with the field and the limit named (:class:`AirframeError`).
:func:`derive` turns the parameters into the quantities the simulator and the controller use: arm and motor
positions in Betaflight Quad X order, thrust directions with the tangential motor tilt, the centre of
gravity and the inertia tensor from the component masses (docs/airframes.md explains the derivation).

Frames: body FLU, origin at the centre of gravity, z along the mean thrust axis (the wing chord).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flight.thrust_map import ThrustMap

AIRFRAME_DIR = Path(__file__).with_name("airframes")
GRAVITY = 9.81
"""Gravitational acceleration [m/s^2] (world ENU gravity is (0, 0, -GRAVITY))."""
RHO_AIR = 1.17
"""Default air density [kg/m^3]: an indoor flight hall at about 20-25 degC and a few hundred metres of
altitude (1.15-1.18; the thesis's estimates use ISA sea level, 1.225). The thrust map and the hover figure of
merit hold at this density (they were measured in the lab the vehicle flies in); a plant at another density
scales them (docs/model.md)."""
RHO_SEA_LEVEL = 1.225
"""ISA sea-level air density [kg/m^3] (thesis section 5.1.3)."""
MU_AIR = 1.7404e-5
"""Dynamic viscosity of air [Pa s]: the thesis's kinematic viscosity 1.4207e-5 m^2/s (eq 5.1) times the
sea-level density; the kinematic viscosity at another density is MU_AIR / rho."""
NU_AIR = MU_AIR / RHO_AIR
"""Kinematic viscosity of air at the default density [m^2/s]."""
AIR_DENSITY_LIMITS = (0.5, 1.5)
"""Air densities the simulator accepts [kg/m^3] (PlantConfig, ``--air-density``)."""

# Betaflight Quad X: (name, sign of body x, sign of body y, spin) for motors 1..4.
# spin +1: clockwise seen from above (the prop's reaction torque on the body is +z).
MOTOR_LAYOUT = (
    ("rear-right", -1.0, -1.0, +1.0),
    ("front-right", +1.0, -1.0, -1.0),
    ("rear-left", -1.0, +1.0, -1.0),
    ("front-left", +1.0, +1.0, +1.0),
)


class AirframeError(ValueError):
    """A bad airframe file or name; the message names the field and the limit."""


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class MassParams(_Strict):
    hub: float = Field(0.666, ge=0.05, le=10.0, description="centre frame, cores, FC/ESC stack, companion [kg]")
    battery: float = Field(0.75, ge=0.0, le=5.0, description="flight and companion batteries [kg]")
    motor: float = Field(0.095, ge=0.005, le=1.0, description="each motor with prop, mount and foot [kg]")
    wing: float = Field(0.176, ge=0.0, le=2.0, description="each wing (shell and spars) or arm [kg]")


class GeometryParams(_Strict):
    dihedral_deg: float = Field(
        45.0, ge=5.0, le=85.0,
        description="angle of each arm from the body y axis; the wings' dihedral seen in wing-borne flight [deg]",
    )
    hub_radius: float = Field(0.10, ge=0.0, le=0.5, description="radius of the wing roots [m]")
    wing_length: float = Field(0.45, ge=0.05, le=2.0, description="span of each wing along its arm [m]")
    chord: float = Field(0.25, ge=0.005, le=1.0, description="wing chord, parallel to the thrust axis [m]")
    motor_gap: float = Field(0.03, ge=0.0, le=0.3, description="prop plane above the leading edge [m]")
    motor_tilt_deg: float = Field(5.0, ge=0.0, le=20.0, description="tangential motor tilt for yaw [deg]")
    hub_size: tuple[float, float, float] = Field(
        (0.16, 0.16, 0.08), description="hub box (x, y, z) for its inertia [m]"
    )
    battery_size: tuple[float, float, float] = Field(
        (0.15, 0.07, 0.05), description="battery box (x, y, z) for its inertia [m]"
    )
    cg_at_quarter_chord: bool = Field(
        True, description="place hub and battery so the CG lies at the wings' quarter chord (thesis 7.1.1)"
    )


class WingParams(_Strict):
    airfoil: Literal["naca0015", "ag25", "rod"] = Field("naca0015", description="section polar")
    strips: int = Field(3, ge=1, le=32, description="spanwise Gauss-Legendre strips per wing [-]")
    finite_span: bool = Field(
        True, description="lifting-line correction with the aspect ratio of a pair of opposite wings"
    )
    oswald: float = Field(0.85, ge=0.3, le=1.0, description="span efficiency for the finite-span correction [-]")
    interference: bool = Field(
        True, description=("the two wing pairs' mutual induced drag (a Trefftz-plane calculation at the"
                           " dihedral; none at +-45 deg) in the finite-span correction"),
    )


class RotorParams(_Strict):
    thrust_map: tuple[float, float, float] = Field(
        (0.0515, -0.0902, -0.996), description="T = a k^2 + b k + c with k in thousands of RPM [N]"
    )
    rpm_map: tuple[float, float] = Field((19.26, 3.65), description="k = a u + b at v_ref, u in [0, 1] [kRPM]")
    v_ref: float = Field(23.0, ge=5.0, le=60.0, description="battery voltage at which rpm_map holds [V]")
    time_constant: float = Field(0.033, ge=0.002, le=0.5, description="first-order motor speed lag [s]")
    prop_diameter: float = Field(0.1778, ge=0.02, le=1.0, description="propeller diameter (7 in) [m]")
    figure_of_merit: float = Field(0.60, ge=0.2, le=0.9, description="hover figure of merit [-]")
    motor_kv: float = Field(1100.0, ge=50.0, le=10000.0, description="motor speed constant [RPM/V]")
    motor_resistance: float = Field(0.08, ge=0.0, le=5.0, description="motor winding resistance [ohm]")
    motor_no_load_current: float = Field(
        1.2, ge=0.0, le=20.0,
        description="motor current spinning without load at 10 V, the datasheets' figure (iron and friction) [A]",
    )
    esc_efficiency: float = Field(0.96, ge=0.5, le=1.0, description="ESC output over input power under load [-]")
    esc_fixed_power: float = Field(
        0.5, ge=0.0, le=20.0, description="each ESC's switching and gate-drive loss while its motor spins [W]"
    )
    h_force_coeff: float = Field(
        0.008, ge=0.0, le=0.1, description="rotor H-force per thrust per edgewise speed [1/(m/s)]"
    )
    rotor_inertia: float = Field(2.5e-5, ge=0.0, le=1e-2, description="prop and bell about the shaft [kg m^2]")
    zero_thrust_advance_ratio: float = Field(
        0.60, ge=0.0, le=2.0,
        description=("advance ratio J = V/(n D) at which axial inflow cancels the thrust (the pitch speed of the"
                     " blade-element inflow law); 0: static map only [-]"),
    )


class BodyParams(_Strict):
    drag_area: float = Field(
        0.012, ge=0.0, le=1.0, description="C_D * A of hub and motors for air along body x and y (the side) [m^2]"
    )
    axial_drag_area: float = Field(
        0.025, ge=0.0, le=1.0,
        description="C_D * A for air along body z: the hub's face and the batteries, met in wing-borne flight [m^2]",
    )


class BatteryParams(_Strict):
    cells: int = Field(6, ge=1, le=14, description="cells in series [-]")
    capacity_mah: float = Field(2800.0, ge=100.0, le=50000.0, description="capacity [mAh]")
    internal_resistance: float = Field(0.018, ge=0.0, le=1.0, description="pack and wiring resistance [ohm]")
    avionics_power: float = Field(4.0, ge=0.0, le=100.0, description="FC, ESC and receiver draw [W]")


class AirframeParams(_Strict):
    name: str = Field(..., min_length=1, max_length=64, description="airframe name")
    description: str = Field("", max_length=400, description="one line for humans")
    mass: MassParams = MassParams()
    geometry: GeometryParams = GeometryParams()
    wing: WingParams | None = Field(WingParams(), description="None: no lifting surfaces")
    rotor: RotorParams = RotorParams()
    body: BodyParams = BodyParams()
    battery: BatteryParams = BatteryParams()


def _format_validation(source: str, err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        field = ".".join(str(p) for p in e["loc"]) or "(file)"
        lines.append(f"{source}: field '{field}': {e['msg']} (got {e.get('input')!r})")
    return "\n".join(lines)


DEFAULT_AIRFRAME = "xwing-naca0015"
"""The airframe every command, process and request assumes when none is named: the thesis's X-wing."""


def available_airframes() -> list[str]:
    """Names of the airframes that ship with xwing."""
    return sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml"))


_REPLACED = {
    ("rotor", "motor_esc_efficiency"): ("rotor.motor_kv, rotor.motor_resistance, rotor.motor_no_load_current,"
                                        " rotor.esc_efficiency and rotor.esc_fixed_power (a loss model whose"
                                        " efficiency falls at light load; docs/model.md)"),
}
"""Fields of older airframe files and what replaced them, for a clear refusal."""


def parse_airframe(data: dict, source: str = "airframe") -> AirframeParams:
    """Validate a dict (from TOML or JSON); raise :class:`AirframeError` naming every bad field."""
    if isinstance(data, dict) and data.get("wing") == {}:
        data = {**data, "wing": None}
    if isinstance(data, dict):
        for (section, key), instead in _REPLACED.items():
            if isinstance(data.get(section), dict) and key in data[section]:
                raise AirframeError(f"{source}: field '{section}.{key}' is no longer used: set {instead} instead")
    try:
        params = AirframeParams.model_validate(data)
    except ValidationError as err:
        raise AirframeError(_format_validation(source, err)) from None
    _check_physics(params, source)
    return params


def load_airframe(name_or_path: str | Path) -> AirframeParams:
    """Load a shipped airframe by name or any airframe TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = AIRFRAME_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise AirframeError(
                f"unknown airframe '{name_or_path}'; known: {', '.join(available_airframes())}"
            )
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise AirframeError(f"{path}: cannot read: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise AirframeError(f"{path}: not valid TOML: {err}") from None
    return parse_airframe(data, str(path))


def _check_physics(p: AirframeParams, source: str) -> None:
    """Cross-field checks a single field's range cannot express."""
    tm = ThrustMap.from_params(p.rotor)
    if tm.max_thrust(p.rotor.v_ref) <= 0.0:
        raise AirframeError(f"{source}: field 'rotor.thrust_map': gives no thrust at full command")
    if p.rotor.rpm_map[0] <= 0.0:
        raise AirframeError(f"{source}: field 'rotor.rpm_map': slope must be > 0 (got {p.rotor.rpm_map[0]})")
    a = p.rotor.thrust_map[0]
    if a <= 0.0:
        raise AirframeError(f"{source}: field 'rotor.thrust_map': quadratic term must be > 0 (got {a})")
    tw = 4.0 * tm.max_thrust(p.rotor.v_ref) / (total_mass(p) * GRAVITY)
    if tw < 1.2:
        raise AirframeError(
            f"{source}: thrust-to-weight {tw:.2f} at full command is below the limit 1.2 (check masses)"
        )
    for size_field in ("hub_size", "battery_size"):
        size = getattr(p.geometry, size_field)
        if any(not (0.0 < s <= 2.0) for s in size):
            raise AirframeError(f"{source}: field 'geometry.{size_field}': each side must be in (0, 2] m")


def total_mass(p: AirframeParams) -> float:
    """Vehicle mass [kg]: hub, battery, four motors and four wings (or arms)."""
    m = p.mass
    return m.hub + m.battery + 4.0 * (m.motor + m.wing)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Motor:
    """One motor, Betaflight index ``index`` (1..4); vectors in the body frame relative to the CG."""

    index: int
    name: str
    arm: Vec3
    """Unit vector along the arm (the wing's span) [-]."""
    normal: Vec3
    """Unit wing normal z x arm: the tangential, counter-clockwise direction [-]."""
    position: Vec3
    """Rotor hub (prop plane centre) [m]."""
    thrust_axis: Vec3
    """Unit thrust direction, tilted tangentially so tilt and drag torque add in yaw [-]."""
    spin: float
    """+1 clockwise seen from above (reaction torque +z), -1 counter-clockwise."""

    @property
    def upper_side(self) -> float:
        """sigma: +1 when the wing's upper (suction) side is its +normal side. That side faces body -x, up when
        the vehicle pitches forward to fly along +x, so a cambered section's lift helps in cruise."""
        return 1.0 if self.normal[0] <= 0.0 else -1.0


@dataclass(frozen=True)
class Airframe:
    """Validated parameters plus everything derived from them; what sim and flight consume."""

    params: AirframeParams
    mass: float
    """Total mass [kg]."""
    inertia: tuple[Vec3, Vec3, Vec3]
    """Inertia tensor about the CG in body axes [kg m^2], rows."""
    motors: tuple[Motor, Motor, Motor, Motor]
    thrust_map: ThrustMap
    quarter_chord_z: float
    """Height of the wings' quarter-chord line above the CG [m] (0 when cg_at_quarter_chord)."""
    hub_z: float
    """Height of hub and battery centres above the quarter-chord plane, chosen to balance [m]."""
    cg_offset_z: float
    """CG height above the quarter-chord plane before any balancing [m] (how far off it would be)."""
    rotor_area: float
    """Disc area of one rotor [m^2]."""
    hover_thrust: float
    """Per-motor thrust in hover [N]."""
    drag_torque_ratio: float
    """Rotor reaction torque per thrust at hover, from momentum theory and the figure of merit [m]."""

    @property
    def name(self) -> str:
        return self.params.name

    @property
    def has_wings(self) -> bool:
        return self.params.wing is not None and self.params.wing.airfoil != "rod"

    @property
    def weight(self) -> float:
        return self.mass * GRAVITY

    @property
    def motor_radius(self) -> float:
        g = self.params.geometry
        return g.hub_radius + g.wing_length

    @property
    def max_thrust(self) -> float:
        """Per-motor thrust at full command and the reference voltage [N]."""
        return self.thrust_map.max_thrust(self.params.rotor.v_ref)

    def allocation_matrix(self) -> tuple[tuple[float, ...], ...]:
        """G (thesis 6.18): rows (f_T along z, tau_x, tau_y, tau_z) per unit motor thrust, columns 1..4.

        Includes the tangential tilt: each thrust's moment arm and the tilt's yaw lever, plus the
        hover drag-torque ratio along the tilted axis.
        """
        cols = []
        for m in self.motors:
            t, p, k = m.thrust_axis, m.position, self.drag_torque_ratio * m.spin
            tau = _cross(p, t)
            cols.append((t[2], tau[0] + k * t[0], tau[1] + k * t[1], tau[2] + k * t[2]))
        return tuple(tuple(c[r] for c in cols) for r in range(4))


def wing_aspect_ratio(airframe: Airframe) -> float:
    """Aspect ratio of a pair of opposite wings: tip-to-tip span squared over their area [-]."""
    g = airframe.params.geometry
    span = 2.0 * (g.hub_radius + g.wing_length)
    return span * span / (2.0 * g.wing_length * g.chord)


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _box_inertia(m: float, size: Vec3) -> tuple[float, float, float]:
    x, y, z = size
    return (m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0)


class _Heights(NamedTuple):
    """Heights along body z [m]: motors and wing centroid above the quarter-chord reference plane, hub and
    battery centres after balancing, and the CG with and without that balancing."""

    motor_ref: float
    wing_ref: float
    hub: float
    cg: float
    cg_unbalanced: float


def _heights(p: AirframeParams, mass: float) -> _Heights:
    """The vertical stack: where motors, wings, hub and battery sit, and where the CG falls."""
    g = p.geometry
    chord = g.chord
    # Reference plane: z = 0 at the quarter chord (leading edge at +c/4, trailing edge at -3c/4).
    z_motor_ref = 0.25 * chord + g.motor_gap
    z_wing_ref = 0.25 * chord - 0.5 * chord  # mid chord: the shell's centroid
    m_wings = 4.0 * p.mass.wing
    m_motors = 4.0 * p.mass.motor
    m_center = p.mass.hub + p.mass.battery
    # CG height if hub and battery sat on the quarter-chord plane.
    cg_offset = (m_motors * z_motor_ref + m_wings * z_wing_ref) / mass
    # Balance: move hub and battery (the builder's ballast) so the CG falls on the quarter chord.
    hub_z = -(m_motors * z_motor_ref + m_wings * z_wing_ref) / m_center if g.cg_at_quarter_chord else 0.0
    z_cg = (m_motors * z_motor_ref + m_wings * z_wing_ref + m_center * hub_z) / mass
    return _Heights(z_motor_ref, z_wing_ref, hub_z, z_cg, cg_offset)


_BODY_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class _InertiaSum:
    """Inertia about the CG (body axes) [kg m^2], accumulated part by part as a symmetric 3x3."""

    def __init__(self) -> None:
        self.J = [[0.0] * 3 for _ in range(3)]

    def add_point(self, m: float, r: Vec3) -> None:
        """A point mass ``m`` [kg] at ``r`` [m] from the CG."""
        J = self.J
        r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        for i in range(3):
            for j in range(3):
                J[i][j] += m * ((r2 if i == j else 0.0) - r[i] * r[j])

    def add_principal(self, diag: Vec3, axes: tuple[Vec3, Vec3, Vec3]) -> None:
        """Inertia sum_k I_k e_k e_k^T of a body whose principal axes are ``axes`` (about its own centre)."""
        J = self.J
        for I_k, e in zip(diag, axes, strict=True):
            for i in range(3):
                for j in range(3):
                    J[i][j] += I_k * e[i] * e[j]

    def tensor(self) -> tuple[Vec3, Vec3, Vec3]:
        return tuple(tuple(row) for row in self.J)  # type: ignore[return-value]


def _arms(p: AirframeParams) -> list[Vec3]:
    """Unit vectors along the four arms, Betaflight order (the dihedral from the body y axis)."""
    gam = math.radians(p.geometry.dihedral_deg)
    return [(sx * math.sin(gam), sy * math.cos(gam), 0.0) for _, sx, sy, _ in MOTOR_LAYOUT]


def _add_center(p: AirframeParams, z: _Heights, inertia: _InertiaSum) -> None:
    """Hub and battery: boxes centred on the body axis at the balanced hub height."""
    g = p.geometry
    hub_pos = (0.0, 0.0, z.hub - z.cg)
    inertia.add_principal(_box_inertia(p.mass.hub, g.hub_size), _BODY_AXES)
    inertia.add_point(p.mass.hub, hub_pos)
    inertia.add_principal(_box_inertia(p.mass.battery, g.battery_size), _BODY_AXES)
    inertia.add_point(p.mass.battery, hub_pos)


def _place_motors(p: AirframeParams, z: _Heights, inertia: _InertiaSum) -> list[Motor]:
    """The four motors (position, tilted thrust axis), their masses and their wings' added to ``inertia``."""
    g = p.geometry
    tilt = math.radians(g.motor_tilt_deg)
    r_motor = g.hub_radius + g.wing_length
    chord = g.chord
    ez = _BODY_AXES[2]
    motors = []
    for idx, (arm, (name, _, _, spin)) in enumerate(zip(_arms(p), MOTOR_LAYOUT, strict=True), start=1):
        normal = (-arm[1], arm[0], 0.0)
        pos = (r_motor * arm[0], r_motor * arm[1], z.motor_ref - z.cg)
        inertia.add_point(p.mass.motor, pos)
        if p.mass.wing > 0.0:
            # Thin plate spanning [hub_radius, r_motor] along the arm, chord along z.
            L = g.wing_length
            mw = p.mass.wing
            inertia.add_principal(
                (mw * chord * chord / 12.0, mw * L * L / 12.0, mw * (L * L + chord * chord) / 12.0),
                (arm, ez, normal))
            r_mid = g.hub_radius + 0.5 * L
            inertia.add_point(mw, (r_mid * arm[0], r_mid * arm[1], z.wing_ref - z.cg))
        st, ct = math.sin(tilt), math.cos(tilt)
        axis = (spin * st * normal[0], spin * st * normal[1], ct)
        motors.append(Motor(idx, name, arm, normal, pos, axis, spin))
    return motors


def _hover_rotor(p: AirframeParams, tm: ThrustMap, mass: float) -> tuple[float, float, float]:
    """(disc area [m^2], per-motor hover thrust [N], reaction torque per thrust at hover [m])."""
    area = math.pi * (0.5 * p.rotor.prop_diameter) ** 2
    hover_thrust = mass * GRAVITY / (4.0 * math.cos(math.radians(p.geometry.motor_tilt_deg)))
    # Reaction torque per thrust at hover: Q = P_shaft / Omega with P_shaft = T^1.5 / (FM sqrt(2 rho A)).
    p_shaft = hover_thrust**1.5 / (p.rotor.figure_of_merit * math.sqrt(2.0 * RHO_AIR * area))
    omega = tm.krpm_for_thrust(hover_thrust) * 1000.0 * 2.0 * math.pi / 60.0
    return area, hover_thrust, p_shaft / (omega * hover_thrust)


def derive(p: AirframeParams) -> Airframe:
    """Compute geometry, mass properties and rotor constants from validated parameters."""
    mass = total_mass(p)
    z = _heights(p, mass)
    inertia = _InertiaSum()
    _add_center(p, z, inertia)
    motors = _place_motors(p, z, inertia)
    tm = ThrustMap.from_params(p.rotor)
    area, hover_thrust, kappa = _hover_rotor(p, tm, mass)
    return Airframe(
        params=p,
        mass=mass,
        inertia=inertia.tensor(),
        motors=tuple(motors),  # type: ignore[arg-type]
        thrust_map=tm,
        quarter_chord_z=-z.cg,
        hub_z=z.hub,
        cg_offset_z=z.cg_unbalanced,
        rotor_area=area,
        hover_thrust=hover_thrust,
        drag_torque_ratio=kappa,
    )


def get_airframe(name_or_path: str | Path) -> Airframe:
    """Load, validate and derive in one call."""
    return derive(load_airframe(name_or_path))
