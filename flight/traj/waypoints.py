"""Waypoint files (YAML, JSON, CSV) and their validation.

YAML or JSON::

    name: survey                 # optional
    yaw: follow                  # follow | fixed | waypoints (headings from yaw_deg) -- optional
    v_max: 3.0                   # optional limits for time allocation [m/s, m/s^2]
    a_max: 5.0
    waypoints:
      - {position: [0, 0, 1]}
      - {position: [4, 0, 1.5], velocity: [2, 0, 0], yaw_deg: 0}
      - {position: [4, 4, 1.5], time: 6.0}       # times: on every waypoint or on none

CSV: a header row naming the columns, of ``x, y, z`` and optionally ``t, vx, vy, vz, ax, ay, az, yaw_deg``.

Every problem is reported with the waypoint (0-based) or field and what is wrong; nothing is fixed silently.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

MIN_SEPARATION = 1e-3
"""Consecutive waypoints closer than this are 'repeated' [m]."""


class WaypointError(ValueError):
    """Bad waypoint input; the message names the waypoint or field and the problem."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


Vec3 = tuple[float, float, float]


class WaypointModel(_Model):
    position: Vec3 = Field(..., description="world ENU [m]")
    time: float | None = Field(None, ge=0.0, le=1e5, description="time of arrival from the start [s]")
    velocity: Vec3 | None = Field(None, description="velocity to pass with [m/s]")
    acceleration: Vec3 | None = Field(None, description="acceleration to pass with [m/s^2]")
    yaw_deg: float | None = Field(None, ge=-3600.0, le=3600.0, description="heading [deg], for yaw: waypoints")


class WaypointFileModel(_Model):
    name: str = Field("waypoints", max_length=100)
    yaw: str | None = Field(None, description="follow | fixed | waypoints")
    v_max: float | None = Field(None, gt=0.0, le=50.0)
    a_max: float | None = Field(None, gt=0.0, le=100.0)
    waypoints: list[WaypointModel] = Field(..., max_length=100000)


@dataclass(frozen=True)
class WaypointSet:
    name: str
    waypoints: tuple[WaypointModel, ...]
    yaw: str | None
    v_max: float | None
    a_max: float | None

    @property
    def timed(self) -> bool:
        return self.waypoints[0].time is not None


def _format(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors()[:12]:
        loc = list(e["loc"])
        if len(loc) >= 2 and loc[0] == "waypoints" and isinstance(loc[1], int):
            where = f"waypoint {loc[1]}" + (f" field '{'.'.join(str(x) for x in loc[2:])}'" if loc[2:] else "")
        else:
            where = f"field '{'.'.join(str(x) for x in loc)}'"
        msg = e["msg"]
        if e["type"] == "finite_number":
            msg = "must be a finite number"
        lines.append(f"{source}: {where}: {msg} (got {e.get('input')!r})")
    return "\n".join(lines)


def validate(data, source: str = "waypoints") -> WaypointSet:
    """Check a parsed document and return the waypoint set; raise :class:`WaypointError`."""
    if isinstance(data, list):
        data = {"waypoints": data}
    if not isinstance(data, dict):
        raise WaypointError(f"{source}: expected a mapping with 'waypoints' or a list of waypoints")
    try:
        f = WaypointFileModel.model_validate(data)
    except ValidationError as err:
        raise WaypointError(_format(err, source)) from None
    wps = f.waypoints
    if len(wps) < 2:
        raise WaypointError(f"{source}: need at least two waypoints (got {len(wps)})")
    for i in range(1, len(wps)):
        if math.dist(wps[i].position, wps[i - 1].position) < MIN_SEPARATION:
            raise WaypointError(f"{source}: waypoint {i} repeats waypoint {i - 1} (closer than {MIN_SEPARATION} m)")
    timed = [w.time is not None for w in wps]
    if any(timed) and not all(timed):
        missing = timed.index(False) if timed[0] else timed.index(True)
        raise WaypointError(f"{source}: waypoint {missing}: give 'time' on every waypoint or on none")
    if all(timed):
        for i in range(1, len(wps)):
            if not wps[i].time > wps[i - 1].time:  # type: ignore[operator]
                raise WaypointError(f"{source}: waypoint {i}: time {wps[i].time} must be greater than "
                                    f"waypoint {i - 1}'s {wps[i - 1].time} (times must increase)")
    if f.yaw is not None and f.yaw not in ("follow", "fixed", "waypoints"):
        raise WaypointError(f"{source}: field 'yaw': unknown yaw mode '{f.yaw}' (follow, fixed, waypoints)")
    return WaypointSet(f.name, tuple(wps), f.yaw, f.v_max, f.a_max)


def _parse_csv(text: str, source: str) -> dict:
    reader = csv.reader(io.StringIO(text))
    rows = [r for r in reader if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise WaypointError(f"{source}: empty CSV")
    header = [h.strip().lower() for h in rows[0]]
    known = {"x", "y", "z", "t", "vx", "vy", "vz", "ax", "ay", "az", "yaw_deg"}
    unknown = [h for h in header if h not in known]
    if unknown:
        raise WaypointError(f"{source}: unknown CSV column(s) {unknown}; known: {sorted(known)}")
    for need in ("x", "y", "z"):
        if need not in header:
            raise WaypointError(f"{source}: CSV header needs columns x, y, z (got {header})")
    wps = []
    for n, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise WaypointError(f"{source}: waypoint {n} (line {n + 2}): {len(row)} values for {len(header)} columns")
        vals = {}
        for h, c in zip(header, row, strict=True):
            try:
                vals[h] = float(c)
            except ValueError:
                raise WaypointError(f"{source}: waypoint {n} column '{h}': '{c.strip()}' is not a number") from None
        wp: dict = {"position": [vals["x"], vals["y"], vals["z"]]}
        if "t" in vals:
            wp["time"] = vals["t"]
        if {"vx", "vy", "vz"} <= vals.keys():
            wp["velocity"] = [vals["vx"], vals["vy"], vals["vz"]]
        if {"ax", "ay", "az"} <= vals.keys():
            wp["acceleration"] = [vals["ax"], vals["ay"], vals["az"]]
        if "yaw_deg" in vals:
            wp["yaw_deg"] = vals["yaw_deg"]
        wps.append(wp)
    return {"waypoints": wps}


def parse(text: str, fmt: str, source: str = "waypoints") -> WaypointSet:
    """Parse text in 'yaml', 'json' or 'csv' and validate it."""
    if fmt == "csv":
        data = _parse_csv(text, source)
    elif fmt == "json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise WaypointError(f"{source}: not valid JSON: {err}") from None
    elif fmt == "yaml":
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise WaypointError(f"{source}: not valid YAML: {err}") from None
    else:
        raise WaypointError(f"{source}: unknown waypoint format '{fmt}' (yaml, json, csv)")
    return validate(data, source)


def load(path: str | Path) -> WaypointSet:
    """Read a waypoint file; the format follows the extension (.yaml/.yml, .json, .csv)."""
    p = Path(path)
    ext = p.suffix.lower()
    fmt = {".yaml": "yaml", ".yml": "yaml", ".json": "json", ".csv": "csv"}.get(ext)
    if fmt is None:
        raise WaypointError(f"{p}: unknown file type '{ext}' (use .yaml, .yml, .json or .csv)")
    try:
        text = p.read_text()
    except OSError as err:
        raise WaypointError(f"{p}: cannot read: {err.strerror}") from None
    return parse(text, fmt, str(p))
