"""Reading flight logs (MCAP from gcs/recorder.py) and what a flight's numbers were: ``xwing analyze``.

Reading tolerates a file cut by a crash (everything up to the last complete record). The analysis is
batch numpy over the logged streams: tracking error per tracking segment, altitude error, speed, per-motor
thrust and saturation, battery and electrical power, energy, J/m and Wh/km, wing lift share, INDI residual,
aero acceleration estimate. The HTML report is self-contained (plotly.js inlined): it opens offline.
"""

from __future__ import annotations

import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


class LogError(ValueError):
    pass


@dataclass
class FlightLog:
    path: Path
    metadata: dict = field(default_factory=dict)
    topics: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    """topic kind (state, telemetry, status, events, cmd, trajectory) -> [(log time UNIX s, message)]."""
    schemas: dict[str, str] = field(default_factory=dict)
    """topic kind -> schema name."""
    complete: bool = True
    """False when the file ended mid-record (a crash): what is here is everything before it."""

    @property
    def vehicle(self) -> str:
        return self.metadata.get("vehicle", "?")

    def stream(self, kind: str) -> list[dict]:
        return [m for _, m in self.topics.get(kind, [])]


def read_log(path: str | Path) -> FlightLog:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise LogError(f"{p}: {err.strerror}") from None
    if not data.startswith(b"\x89MCAP"):
        raise LogError(f"{p}: not an MCAP file")
    log = FlightLog(p)
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    try:
        for r in StreamReader(io.BytesIO(data)).records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                if r.message_encoding != "json":
                    continue  # Foxglove's protobuf channels (gcs/foxglove.py): the JSON ones hold the same
                channels[r.id] = r
                kind = r.topic.rsplit("/", 1)[-1]
                log.topics.setdefault(kind, [])
                if r.schema_id in schemas:
                    log.schemas[kind] = schemas[r.schema_id].name
            elif isinstance(r, Message):
                ch = channels.get(r.channel_id)
                if ch is not None:
                    log.topics[ch.topic.rsplit("/", 1)[-1]].append((r.log_time / 1e9, json.loads(r.data)))
            elif isinstance(r, Metadata) and r.name == "xwing":
                log.metadata.update(r.metadata)
    except (McapError, EOFError, ValueError, AssertionError, KeyError):
        log.complete = False
    return log


def _segments(states: list[dict]) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) of consecutive tracking states."""
    out, start = [], None
    for i, s in enumerate(states):
        if s.get("mode") == "tracking":
            if start is None:
                start = i
        elif start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(states)))
    return out


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x * x))) if len(x) else None


def analyze(log: FlightLog) -> dict:
    states = log.stream("state")
    tel = log.stream("telemetry")
    if not states:
        raise LogError(f"{log.path}: no state messages")
    t = np.array([s["t"] for s in states])
    p = np.array([s["position"] for s in states])
    pr = np.array([s["ref_position"] for s in states])
    v = np.array([s["velocity"] for s in states])
    err = np.array([s["position_error"] for s in states])
    ez = p[:, 2] - pr[:, 2]
    speed = np.linalg.norm(v, axis=1)
    dist = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0
    ranges = _segments(states)
    segs = []
    for i0, i1 in ranges:
        e, z = err[i0:i1], ez[i0:i1]
        segs.append({"start": float(t[i0] - t[0]), "duration": float(t[i1 - 1] - t[i0]), "samples": i1 - i0,
                     "rms_position_error": _rms(e), "max_position_error": float(e.max()),
                     "rms_altitude_error": _rms(z), "max_speed": float(speed[i0:i1].max())})
    track = np.concatenate([err[a:b] for a, b in ranges]) if ranges else np.array([])
    track_z = np.concatenate([ez[a:b] for a, b in ranges]) if ranges else np.array([])
    out: dict = {
        "file": log.path.name, "vehicle": log.vehicle, "complete": log.complete,
        "airframe": log.metadata.get("airframe"), "controller": log.metadata.get("controller"),
        "duration": float(t[-1] - t[0]), "state_samples": len(states), "distance": dist,
        "max_speed": float(speed.max()), "tracking": {
            "segments": segs, "rms_position_error": _rms(track), "rms_altitude_error": _rms(track_z),
            "max_position_error": float(track.max()) if len(track) else None},
        "modes": sorted({s.get("mode") for s in states}),
        "events": [f"{e.get('level')}: {e.get('text')}" for e in log.stream("events")],
        "commands": [c["request"]["verb"] for c in log.stream("cmd")],
    }
    if tel:
        thrust = np.array([m["motor_thrust"] for m in tel])
        sat = np.array([m["saturated"] for m in tel], bool)
        volt = np.array([m["battery_voltage"] for m in tel])
        power = np.array([m["power"] for m in tel])
        energy = np.array([m["energy"] for m in tel])
        res = np.linalg.norm(np.array([m["indi_residual"] for m in tel]), axis=1)
        aero = np.linalg.norm(np.array([m["aero_accel"] for m in tel]), axis=1)
        lift = np.array([m["wing_lift_share"] for m in tel if m.get("wing_lift_share") is not None])
        e_used = float(energy[-1] - energy[0])
        out["motors"] = {"mean_thrust": thrust.mean(axis=0).round(3).tolist(),
                         "max_thrust": thrust.max(axis=0).round(3).tolist(),
                         "saturation_share": sat.mean(axis=0).round(4).tolist()}
        out["battery"] = {"min_voltage": float(volt.min()), "start_voltage": float(volt[0]),
                          "mean_power": float(power.mean()), "max_power": float(power.max()), "energy": e_used,
                          "energy_per_metre": e_used / dist if dist > 0.5 else None,
                          "wh_per_km": e_used / 3.6 / dist if dist > 0.5 else None}
        out["wing_lift_share"] = float(lift.mean()) if len(lift) else None
        out["indi_residual_rms"] = _rms(res)
        out["aero_accel_mean"] = float(aero.mean())
    return out


def report_html(log: FlightLog, result: dict) -> str:
    """A self-contained HTML report (plotly inlined) of the flight."""
    import plotly.graph_objects as go
    from plotly.io import to_html
    from plotly.subplots import make_subplots

    states, tel = log.stream("state"), log.stream("telemetry")
    t0 = states[0]["t"]
    ts = [s["t"] - t0 for s in states]
    fig = make_subplots(rows=3, cols=2, subplot_titles=(
        "position error [m]", "altitude and reference [m]", "speed [m/s]", "motor thrust [N]",
        "battery voltage [V] and power [kW]", "INDI residual [N m]"))
    fig.add_trace(go.Scatter(x=ts, y=[s["position_error"] for s in states], name="error"), 1, 1)
    fig.add_trace(go.Scatter(x=ts, y=[s["position"][2] for s in states], name="z"), 1, 2)
    fig.add_trace(go.Scatter(x=ts, y=[s["ref_position"][2] for s in states], name="z ref"), 1, 2)
    fig.add_trace(go.Scatter(x=ts, y=[math.hypot(*s["velocity"]) for s in states], name="speed"), 2, 1)
    if tel:
        tt = [m["t"] - t0 for m in tel]
        for i in range(4):
            fig.add_trace(go.Scatter(x=tt, y=[m["motor_thrust"][i] for m in tel], name=f"motor {i + 1}"), 2, 2)
        fig.add_trace(go.Scatter(x=tt, y=[m["battery_voltage"] for m in tel], name="voltage"), 3, 1)
        fig.add_trace(go.Scatter(x=tt, y=[m["power"] / 1000 for m in tel], name="power"), 3, 1)
        fig.add_trace(go.Scatter(x=tt, y=[math.hypot(*m["indi_residual"]) for m in tel], name="residual"), 3, 2)
    fig.update_layout(height=900, showlegend=False, margin={"t": 40, "l": 40, "r": 20, "b": 30})
    fig.update_xaxes(title_text="time [s]", row=3)
    xy = go.Figure([go.Scatter(x=[s["ref_position"][0] for s in states], y=[s["ref_position"][1] for s in states],
                               name="reference", line={"dash": "dot"}),
                    go.Scatter(x=[s["position"][0] for s in states], y=[s["position"][1] for s in states],
                               name="flown")])
    xy.update_layout(height=450, title="path (x, y) [m]", yaxis={"scaleanchor": "x"})
    tr = result["tracking"]
    rows = "".join(f"<tr><td>{i + 1}</td><td>{s['start']:.1f}</td><td>{s['duration']:.1f}</td>"
                   f"<td>{100 * s['rms_position_error']:.2f}</td><td>{100 * s['max_position_error']:.2f}</td>"
                   f"<td>{100 * s['rms_altitude_error']:.2f}</td><td>{s['max_speed']:.2f}</td></tr>"
                   for i, s in enumerate(tr["segments"]))
    bat = result.get("battery", {})
    summary = json.dumps({k: result[k] for k in result if k not in ("tracking", "events")}, indent=1)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>xwing flight {log.path.name}</title>
<style>body{{font-family:sans-serif;margin:20px;max-width:1200px}}td,th{{padding:2px 8px;text-align:right}}
pre{{background:#f4f4f4;padding:8px;overflow:auto}}</style></head><body>
<h1>Flight {log.path.name}</h1>
<p>vehicle {result['vehicle']}, airframe {result['airframe']}, controller {result['controller']},
{result['duration']:.1f} s, {result['distance']:.1f} m flown{'' if log.complete else ' (file cut by a crash)'};
energy {bat.get('energy', 0) / 1000:.2f} kJ, mean power {bat.get('mean_power', 0):.0f} W.</p>
<h2>Tracking</h2><table><tr><th>segment</th><th>start s</th><th>duration s</th><th>RMS cm</th><th>max cm</th>
<th>RMS altitude cm</th><th>max speed m/s</th></tr>{rows}</table>
{to_html(fig, include_plotlyjs=True, full_html=False)}
{to_html(xy, include_plotlyjs=False, full_html=False)}
<h2>All figures</h2><pre>{summary}</pre></body></html>"""


def list_logs(log_dir: Path) -> list[dict]:
    """Every flight log in ``log_dir`` with its vehicle, airframe and duration; cut files (a gcs killed while
    recording) are repaired first (gcs/recorder.py)."""
    from gcs.recorder import repair_cut_logs

    for name, kept in repair_cut_logs(log_dir):
        print(f"xwing logs: repaired {name} (cut short: {kept} messages kept; the original is {name}.cut)",
              file=sys.stderr)
    out = []
    for p in sorted(Path(log_dir).glob("*.mcap")):
        entry = {"name": p.name, "size": p.stat().st_size}
        try:
            lg = read_log(p)
            st = lg.topics.get("state", [])
            entry.update(vehicle=lg.vehicle, airframe=lg.metadata.get("airframe"), complete=lg.complete,
                         duration=(st[-1][0] - st[0][0]) if len(st) > 1 else 0.0)
        except LogError as err:
            entry["error"] = str(err)
        out.append(entry)
    return out
