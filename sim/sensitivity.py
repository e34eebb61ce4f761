"""How far the trim's power figures move with what the plant cannot know exactly (``xwing trim --sensitivity``).

Each uncertain effect of docs/model.md has a low and a high value that bracket what the sources support;
every point is trimmed with one effect at a time moved to each end (the rest at their defaults), and at every
corner of the box (each effect at one of its ends: 16 combinations), whose cheapest and dearest trims make
the envelope. Which end costs more can change with speed (denser air lifts more but drags more). An effect
applies to every airframe it concerns: the quad the X-wing is compared with flies in the same air, on the
same motors, with the same hub.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from flight.airframe import RHO_AIR, RHO_SEA_LEVEL, Airframe, derive
from sim.trim import Trimmer, TrimPoint


@dataclass(frozen=True)
class Variant:
    """One setting of an effect: an air density and airframe overrides ({section: {field: value}})."""

    label: str
    air_density: float = RHO_AIR
    overrides: dict = field(default_factory=dict)

    def airframe(self, base: Airframe) -> Airframe:
        p = base.params
        update = {}
        for section, values in self.overrides.items():
            part = getattr(p, section)
            if part is None:  # e.g. wing settings on an airframe without wings
                continue
            update[section] = part.model_copy(update=values)
        return derive(p.model_copy(update=update)) if update else base


@dataclass(frozen=True)
class Effect:
    name: str
    low: Variant
    high: Variant
    why: str


EFFECTS = (
    Effect("air density",
           Variant(f"{RHO_SEA_LEVEL:g} kg/m^3", air_density=RHO_SEA_LEVEL), Variant("1.15 kg/m^3", air_density=1.15),
           "ISA sea level against a warm hall at altitude (default 1.17)"),
    Effect("axial body drag",
           Variant("0.020 m^2", overrides={"body": {"axial_drag_area": 0.020}}),
           Variant("0.030 m^2", overrides={"body": {"axial_drag_area": 0.030}}),
           "C_D A of the hub's face and the batteries along body z (default 0.025)"),
    Effect("pair interference",
           Variant("independent", overrides={"wing": {"interference": False}}),
           Variant("Trefftz", overrides={"wing": {"interference": True}}),
           "the wing pairs' mutual induced drag: none (the old model) or the Trefftz-plane factor (default)"),
    Effect("motor and ESC losses",
           Variant("low", overrides={"rotor": {"motor_no_load_current": 0.8, "motor_resistance": 0.06,
                                               "esc_efficiency": 0.97, "esc_fixed_power": 0.3}}),
           Variant("high", overrides={"rotor": {"motor_no_load_current": 1.6, "motor_resistance": 0.10,
                                                "esc_efficiency": 0.94, "esc_fixed_power": 0.8}}),
           "no-load current 0.8-1.6 A at 10 V, winding 60-100 mOhm, ESC 97-94 % and 0.3-0.8 W (default 1.2 A, "
           "80 mOhm, 96 %, 0.5 W)"),
)


def _corner(ends: tuple[str, ...]) -> Variant:
    """Every effect at the end named for it ("low" or "high") at once."""
    rho, overrides = RHO_AIR, {}
    for e, end in zip(EFFECTS, ends, strict=True):
        v = getattr(e, end)
        if v.air_density != RHO_AIR:
            rho = v.air_density
        for section, values in v.overrides.items():
            overrides.setdefault(section, {}).update(values)
    return Variant(" ".join(ends), rho, overrides)


CORNERS = {"all/" + "".join(end[0] for end in ends): _corner(ends)
           for ends in itertools.product(("low", "high"), repeat=len(EFFECTS))}
"""Key 'all/lhlh' (the ends in EFFECTS order) -> the variant."""
DEFAULT = Variant("default")


@dataclass(frozen=True)
class BandPoint:
    """The minimum-power trim at one speed under the defaults and under each variant (None: no trim)."""

    speed: float
    default: TrimPoint | None
    effects: dict[str, tuple[TrimPoint | None, TrimPoint | None]]
    """Effect name -> (low end, high end)."""
    corners: dict[str, TrimPoint | None]
    """CORNERS key -> trim."""
    compare: dict[str, TrimPoint | None] | None = None
    """The compared airframe under the same variants: 'default', '<effect>/low', ..., and the CORNERS keys."""

    @property
    def together(self) -> tuple[TrimPoint | None, TrimPoint | None]:
        """The cheapest and the dearest corner's trim (None when some corner has no trim)."""
        pts = list(self.corners.values())
        if any(p is None for p in pts):
            return None, None
        return (min(pts, key=lambda p: p.electrical_power), max(pts, key=lambda p: p.electrical_power))

    def saving(self, key: str = "default") -> float | None:
        """Power saving against the compared airframe under the same variant [%]."""
        own = self._own(key)
        ref = self.compare.get(key) if self.compare else None
        if own is None or ref is None:
            return None
        return 100.0 * (1.0 - own.electrical_power / ref.electrical_power)

    def _own(self, key: str) -> TrimPoint | None:
        if key == "default":
            return self.default
        if key in self.corners:
            return self.corners[key]
        name, end = key.split("/")
        return self.effects[name][0 if end == "low" else 1]

    def keys(self) -> list[str]:
        return ["default"] + [f"{e.name}/{end}" for e in EFFECTS for end in ("low", "high")] + list(CORNERS)


class Sensitivity:
    """Trimmers for an airframe (and optionally a compared one) under every variant, built once."""

    def __init__(self, airframe: Airframe, compare: Airframe | None = None):
        self.variants = {"default": DEFAULT, **CORNERS}
        for e in EFFECTS:
            self.variants[f"{e.name}/low"] = e.low
            self.variants[f"{e.name}/high"] = e.high
        self.trimmers = {k: Trimmer(v.airframe(airframe), v.air_density) for k, v in self.variants.items()}
        self.compare = ({k: Trimmer(v.airframe(compare), v.air_density) for k, v in self.variants.items()}
                        if compare is not None else None)

    def point(self, speed: float, heading_deg: float = 0.0) -> BandPoint:
        best = {k: tr.best(speed, heading_deg) for k, tr in self.trimmers.items()}
        ref = {k: tr.best(speed, 0.0) for k, tr in self.compare.items()} if self.compare else None
        return BandPoint(
            speed=speed, default=best["default"],
            effects={e.name: (best[f"{e.name}/low"], best[f"{e.name}/high"]) for e in EFFECTS},
            corners={k: best[k] for k in CORNERS}, compare=ref)
