"""A planned trajectory: position polynomials, a yaw law, metadata; its wire format and its sampler.

This is what the ground server sends to the vehicle and what the vehicle samples; nothing is sampled over
the network. The JSON form is validated by :class:`TrajectoryFile` (pydantic), whose JSON Schema
(:func:`trajectory_schema`) is published for other tools.

Yaw laws:
- ``polynomial``: a piecewise polynomial on the same segments as the position (minimum-jerk through given
  headings, or constant for ``fixed``);
- ``follow``: the heading of the horizontal velocity, psi = atan2(v_y, v_x), yaw rate
  (v_x a_y - v_y a_x) / (v_x^2 + v_y^2) (the coordinated turn, thesis eq 6.1); where the horizontal speed
  is below ``threshold`` the plan holds a heading (the intervals and headings are computed at plan time,
  so sampling stays a pure function of time).
"""

from __future__ import annotations

import json
import math
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from flight.traj.poly import Piecewise

FORMAT = "xwing.trajectory"
VERSION = 1


class TrajectoryFormatError(ValueError):
    """A trajectory file or message that does not match the schema; the message names the field."""


class FlatReference(NamedTuple):
    """Flat outputs at one time, world ENU: what the controller tracks (plain floats)."""

    t: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]
    jerk: tuple[float, float, float]
    snap: tuple[float, float, float]
    yaw: float
    """Heading [rad]."""
    yaw_rate: float
    """[rad/s]."""
    tilt: float = math.nan
    """The planner's thrust-axis tilt from the vertical where it planned one (a wing-borne transition through
    the wing model, flight/traj/transition.py) [rad]; NaN elsewhere."""


@dataclass(frozen=True)
class FollowYaw:
    threshold: float
    """Horizontal speed below which a heading is held [m/s]."""
    holds: tuple[tuple[float, float, float], ...]
    """(t_start, t_end, heading [rad]) intervals, sorted."""


@dataclass(frozen=True)
class Trajectory:
    position: Piecewise
    yaw: Piecewise | FollowYaw
    metadata: dict = field(default_factory=dict)
    tilt: Piecewise | None = None
    """The planned thrust-axis tilt [rad], one axis on the position's segments (wing-borne transitions)."""

    def __post_init__(self):
        if self.position.axes != 3:
            raise ValueError("trajectory position must have 3 axes")
        if self.tilt is not None and (
            self.tilt.axes != 1 or not np.allclose(self.tilt.durations, self.position.durations, rtol=1e-12)
        ):
            raise ValueError("tilt polynomial must be one axis on the position's segments")
        if isinstance(self.yaw, Piecewise) and (
            self.yaw.axes != 1 or not np.allclose(self.yaw.durations, self.position.durations, rtol=1e-12)
        ):
            raise ValueError("yaw polynomial must be one axis on the position's segments")
        if isinstance(self.yaw, FollowYaw):
            object.__setattr__(self, "_hold_starts", [h[0] for h in self.yaw.holds])
            object.__setattr__(self, "_combined", None)
        else:
            # One 4-axis polynomial (x, y, z, yaw padded to the position's order) for the scalar sampler.
            m = max(self.position.coeffs.shape[1], self.yaw.coeffs.shape[1])
            c = np.zeros((self.position.segments, m, 4))
            c[:, : self.position.coeffs.shape[1], :3] = self.position.coeffs
            c[:, : self.yaw.coeffs.shape[1], 3] = self.yaw.coeffs[:, :, 0]
            object.__setattr__(self, "_combined", Piecewise(self.position.durations, c))

    @property
    def duration(self) -> float:
        return self.position.duration

    @property
    def yaw_mode(self) -> str:
        return "follow" if isinstance(self.yaw, FollowYaw) else "polynomial"

    # ---- sampling -------------------------------------------------------------------------------
    def sample(self, t, derivatives: int = 4) -> dict[str, np.ndarray]:
        """Vectorised: 'p', 'v', 'a', 'j', 's' (n, 3) as far as ``derivatives`` asks, 'yaw', 'yaw_rate' (n,)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        d = max(2, derivatives)
        s = self.position.sample(t, d)
        names = ["p", "v", "a", "j", "s"]
        out = {names[i]: s[i] for i in range(min(d, 4) + 1)}
        if isinstance(self.yaw, Piecewise):
            y = self.yaw.sample(t, 1)
            out["yaw"], out["yaw_rate"] = y[0][:, 0], y[1][:, 0]
        else:
            v, a = s[1], s[2]
            sp2 = v[:, 0] ** 2 + v[:, 1] ** 2
            yaw = np.arctan2(v[:, 1], v[:, 0])
            rate = np.where(sp2 > 1e-12, (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(sp2, 1e-12), 0.0)
            for t0, t1, h in self.yaw.holds:
                m = (t >= t0) & (t <= t1)
                yaw[m] = h
                rate[m] = 0.0
            out["yaw"], out["yaw_rate"] = yaw, rate
        return out

    def reference(self, t: float) -> FlatReference:
        """Scalar sample for the control loop (plain floats); t is clamped to [0, duration]."""
        if t < 0.0:
            t = 0.0
        elif t > self.position.duration:
            t = self.position.duration
        if self._combined is not None:
            v = self._combined.eval_flat(t, 4)  # (p, v, a, j, s) x (x, y, z, yaw), flat
            return FlatReference(t, (v[0], v[1], v[2]), (v[4], v[5], v[6]), (v[8], v[9], v[10]),
                                 (v[12], v[13], v[14]), (v[16], v[17], v[18]), v[3], v[7], self._tilt_at(t))
        else:
            v = self.position.eval_flat(t, 4)  # (p, v, a, j, s) x (x, y, z), flat
            vx, vy = v[3], v[4]
            ax, ay = v[6], v[7]
            hold = None
            holds = self.yaw.holds
            if holds:
                i = bisect_right(self._hold_starts, t) - 1
                if i >= 0 and t <= holds[i][1]:
                    hold = holds[i][2]
            if hold is not None:
                yaw, rate = hold, 0.0
            else:
                sp2 = vx * vx + vy * vy
                yaw = math.atan2(vy, vx)
                rate = (vx * ay - vy * ax) / sp2 if sp2 > 1e-12 else 0.0
        return FlatReference(t, (v[0], v[1], v[2]), (vx, vy, v[5]), (ax, ay, v[8]), (v[9], v[10], v[11]),
                             (v[12], v[13], v[14]), yaw, rate, self._tilt_at(t))

    def _tilt_at(self, t: float) -> float:
        return math.nan if self.tilt is None else self.tilt.eval_flat(t, 0)[0]

    # ---- wire format ----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d: dict = {
            "format": FORMAT,
            "version": VERSION,
            "frame": "ENU",
            "durations": self.position.durations.tolist(),
            "position": {"order": self.position.order, "coefficients": self.position.coeffs.tolist()},
            "metadata": self.metadata,
        }
        if self.tilt is not None:
            d["tilt"] = {"order": self.tilt.order, "coefficients": self.tilt.coeffs[:, :, 0].tolist()}
        if isinstance(self.yaw, Piecewise):
            d["yaw"] = {"mode": "polynomial", "order": self.yaw.order,
                        "coefficients": self.yaw.coeffs[:, :, 0].tolist()}
        else:
            d["yaw"] = {"mode": "follow", "threshold": self.yaw.threshold,
                        "holds": [list(h) for h in self.yaw.holds]}
        return d

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: dict, source: str = "trajectory") -> Trajectory:
        try:
            f = TrajectoryFile.model_validate(data)
        except ValidationError as err:
            msgs = [f"{source}: field '{'.'.join(str(p) for p in e['loc'])}': {e['msg']}" for e in err.errors()]
            raise TrajectoryFormatError("\n".join(msgs[:10])) from None
        pos = Piecewise(np.array(f.durations), np.array(f.position.coefficients))
        if isinstance(f.yaw, PolyYawModel):
            yaw: Piecewise | FollowYaw = Piecewise(np.array(f.durations), np.array(f.yaw.coefficients)[:, :, None])
        else:
            yaw = FollowYaw(f.yaw.threshold, tuple(tuple(h) for h in f.yaw.holds))  # type: ignore[misc]
        tilt = None if f.tilt is None else Piecewise(np.array(f.durations), np.array(f.tilt.coefficients)[:, :, None])
        return cls(pos, yaw, dict(f.metadata), tilt)

    @classmethod
    def from_json(cls, text: str, source: str = "trajectory") -> Trajectory:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise TrajectoryFormatError(f"{source}: not valid JSON: {err}") from None
        return cls.from_dict(data, source)


# ---- the schema ----------------------------------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


PositiveDuration = Annotated[float, Field(gt=0.0, le=1e5)]


class PositionModel(_Model):
    order: int = Field(7, ge=1, le=15, description="polynomial degree per segment")
    coefficients: list[list[list[float]]] = Field(
        ..., description="[segment][power of tau][axis x, y, z], tau = (t - t_i) / T_i in [0, 1], metres"
    )


class PolyYawModel(_Model):
    mode: Literal["polynomial"]
    order: int = Field(5, ge=0, le=15)
    coefficients: list[list[float]] = Field(..., description="[segment][power of tau], radians")


class FollowYawModel(_Model):
    mode: Literal["follow"]
    threshold: float = Field(0.2, gt=0.0, le=10.0, description="hold a heading below this horizontal speed, m/s")
    holds: list[tuple[float, float, float]] = Field(
        default_factory=list, description="(t_start s, t_end s, heading rad) intervals"
    )


class TiltModel(_Model):
    order: int = Field(3, ge=0, le=15)
    coefficients: list[list[float]] = Field(
        ..., description="[segment][power of tau], the planned thrust-axis tilt from the vertical, radians"
    )


class TrajectoryFile(_Model):
    """Wire and file format of a planned trajectory (ENU, SI units, radians)."""

    format: Literal["xwing.trajectory"]
    version: Literal[1]
    frame: Literal["ENU"] = "ENU"
    durations: list[PositiveDuration] = Field(..., min_length=1, max_length=100000)
    position: PositionModel
    yaw: PolyYawModel | FollowYawModel = Field(..., discriminator="mode")
    tilt: TiltModel | None = Field(None, description="planned thrust-axis tilt (wing-borne transitions), optional")
    metadata: dict = Field(default_factory=dict)

    @model_validator(mode="after")
    def _shapes(self):
        n = len(self.durations)
        m = self.position.order + 1
        c = self.position.coefficients
        if len(c) != n or any(len(seg) != m or any(len(row) != 3 for row in seg) for seg in c):
            raise ValueError(f"position.coefficients must be [{n} segments][{m} powers][3 axes]")
        if isinstance(self.yaw, PolyYawModel):
            my = self.yaw.order + 1
            if len(self.yaw.coefficients) != n or any(len(seg) != my for seg in self.yaw.coefficients):
                raise ValueError(f"yaw.coefficients must be [{n} segments][{my} powers]")
        if self.tilt is not None:
            mt = self.tilt.order + 1
            if len(self.tilt.coefficients) != n or any(len(seg) != mt for seg in self.tilt.coefficients):
                raise ValueError(f"tilt.coefficients must be [{n} segments][{mt} powers]")
        return self


def trajectory_schema() -> dict:
    """JSON Schema of the trajectory wire/file format."""
    schema = TrajectoryFile.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://xwing.invalid/schemas/trajectory-v1.json"
    return schema
