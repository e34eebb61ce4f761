"""Foxglove's well-known schemas for xwing's streams: in the flight logs beside the JSON channels, and live.

Foxglove's 3D panel draws only its own message types (``foxglove.PoseInFrame``, ``foxglove.FrameTransform``,
``foxglove.SceneUpdate``, ...), not xwing's JSON. This module turns the vehicle's messages into them, with the
schemas and the protobuf encoding of foxglove-sdk (the library Foxglove publishes for this; nothing written by
hand about their wire format). Per vehicle ``<id>``:

| topic | schema | from | rate |
|---|---|---|---|
| ``xwing/<id>/foxglove/pose`` | foxglove.PoseInFrame | state (estimate, frame ``world``) | 100 Hz |
| ``xwing/<id>/foxglove/tf`` | foxglove.FrameTransform | state: ``world`` -> ``<id>`` (the body, FLU) | 100 Hz |
| ``xwing/<id>/foxglove/thrust`` | foxglove.SceneUpdate | telemetry: an arrow per motor, in ``<id>`` | 50 Hz |
| ``xwing/<id>/foxglove/reference`` | foxglove.SceneUpdate | the loaded trajectory as a line in ``world`` | per load |

``world`` is xwing's hall frame (ENU, z up, metres), so Foxglove's default camera sees the hall the right way
up. The thrust arrows point along each motor's thrust axis from its hub, 0.05 m plus 0.4 m at the airframe's
maximum thrust, green, red while the motor is at a bound; they need the vehicle's airframe (from its status).

:class:`LiveServer` publishes the same channels (and the JSON state and telemetry) on a foxglove-sdk WebSocket
server on loopback; the gcs serves it at ``/foxglove`` behind a token (gcs/server.py). :func:`export` adds the
channels to an older log.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from pathlib import Path

import foxglove
from fastapi import WebSocket  # at module level: FastAPI resolves the route's annotation here
from foxglove import messages as fm

WORLD = "world"
KINDS = ("pose", "tf", "thrust", "reference")
MESSAGE_TYPES = {"pose": fm.PoseInFrame, "tf": fm.FrameTransform, "thrust": fm.SceneUpdate,
                 "reference": fm.SceneUpdate}
CONVERTED = ("status", "state", "telemetry", "trajectory")
"""xwing's channels :meth:`Converter.convert` reads (status only for the vehicle's airframe)."""
REFERENCE_STEP = 0.05
"""Sampling of the trajectory's line [s of trajectory time]."""
REFERENCE_POINTS = 4000
"""Most points in the trajectory's line (a longer trajectory is sampled more coarsely)."""
ARROW_BASE, ARROW_SPAN = 0.05, 0.4
"""A thrust arrow's length at zero and the length added at the airframe's maximum thrust [m]."""
GREEN = fm.Color(r=0.2, g=0.85, b=0.3, a=1.0)
RED = fm.Color(r=0.95, g=0.2, b=0.15, a=1.0)
BLUE = fm.Color(r=0.25, g=0.55, b=1.0, a=1.0)


def topic(vid: str, kind: str) -> str:
    return f"xwing/{vid}/foxglove/{kind}"


def schema(kind: str) -> foxglove.Schema:
    """foxglove-sdk's schema for a kind: name ``foxglove.<Type>``, encoding ``protobuf``, a FileDescriptorSet."""
    return MESSAGE_TYPES[kind].get_schema()


def _stamp(t: float) -> fm.Timestamp:
    sec = math.floor(t)
    return fm.Timestamp(sec=int(sec), nsec=min(int((t - sec) * 1e9), 999_999_999))


def quat_x_to(axis) -> tuple[float, float, float, float]:
    """The rotation (x, y, z, w) taking +x onto the unit vector ``axis`` (a Foxglove arrow points along +x)."""
    ax, ay, az = axis
    w = 1.0 + ax  # the half-way quaternion (1 + x.a, x cross a), normalised
    if w < 1e-9:
        return (0.0, 0.0, 1.0, 0.0)  # opposite to +x: half a turn about z
    n = math.sqrt(w * w + az * az + ay * ay)
    return (0.0, -az / n, ay / n, w / n)


def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


class Converter:
    """Turns one gcs's vehicle messages (decoded JSON dicts) into Foxglove messages: ``(kind, message)``."""

    def __init__(self, airframe: Callable[[str], object | None] | None = None):
        """``airframe(name) -> Airframe | None`` for the thrust arrows (default: flight.airframe.get_airframe)."""
        self._airframe_of = airframe or _shipped_airframe
        self._geometry: dict[str, tuple | None] = {}
        """vehicle -> (((motor position, thrust axis) x 4), max thrust) or None (no arrows)."""
        self._names: dict[str, str] = {}

    def on_status(self, vid: str, status: dict) -> None:
        name = status.get("airframe")
        if isinstance(name, str) and self._names.get(vid) != name:
            self._names[vid] = name
            af = self._airframe_of(name)
            self._geometry[vid] = None if af is None else (
                tuple((m.position, m.thrust_axis) for m in af.motors), float(af.max_thrust))

    def on_state(self, vid: str, state: dict) -> list[tuple[str, object]]:
        p, q = state.get("position"), state.get("q_wxyz")
        if not (isinstance(p, list) and isinstance(q, list) and len(p) == 3 and len(q) == 4
                and _finite(p) and _finite(q)):
            return []
        t = state.get("wall")
        stamp = _stamp(t if isinstance(t, (int, float)) and math.isfinite(t) else 0.0)
        pos = fm.Vector3(x=p[0], y=p[1], z=p[2])
        rot = fm.Quaternion(x=q[1], y=q[2], z=q[3], w=q[0])
        return [("pose", fm.PoseInFrame(timestamp=stamp, frame_id=WORLD, pose=fm.Pose(position=pos, orientation=rot))),
                ("tf", fm.FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=vid,
                                         translation=pos, rotation=rot))]

    def on_telemetry(self, vid: str, tel: dict) -> list[tuple[str, object]]:
        geo = self._geometry.get(vid)
        thrust = tel.get("motor_thrust")
        if geo is None or not (isinstance(thrust, list) and len(thrust) == 4 and _finite(thrust)):
            return []
        motors, max_thrust = geo
        saturated = tel.get("saturated") or (False,) * 4
        t = tel.get("wall")
        stamp = _stamp(t if isinstance(t, (int, float)) and math.isfinite(t) else 0.0)
        arrows = []
        for (pos, axis), f, sat in zip(motors, thrust, saturated, strict=False):
            length = ARROW_BASE + ARROW_SPAN * max(0.0, f) / max(max_thrust, 1e-9)
            qx, qy, qz, qw = quat_x_to(axis)
            arrows.append(fm.ArrowPrimitive(
                pose=fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                             orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)),
                shaft_length=0.75 * length, shaft_diameter=0.012, head_length=0.25 * length, head_diameter=0.03,
                color=RED if sat else GREEN))
        entity = fm.SceneEntity(timestamp=stamp, frame_id=vid, id=f"{vid}-thrust", frame_locked=True,
                                arrows=arrows)
        return [("thrust", fm.SceneUpdate(entities=[entity]))]

    def on_trajectory(self, vid: str, trajectory: dict, wall: float) -> list[tuple[str, object]]:
        """The loaded trajectory as one line; [] if it does not parse (the JSON channel still has it)."""
        import numpy as np

        from flight.traj.trajectory import Trajectory, TrajectoryFormatError

        try:
            traj = Trajectory.from_dict(trajectory, "trajectory")
        except (TrajectoryFormatError, ValueError, TypeError, KeyError):
            return []
        n = int(min(REFERENCE_POINTS, max(2, math.ceil(traj.duration / REFERENCE_STEP) + 1)))
        p = traj.sample(np.linspace(0.0, traj.duration, n), derivatives=2)["p"]
        points = [fm.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in p]
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.02, scale_invariant=False,
                                points=points, color=BLUE)
        entity = fm.SceneEntity(timestamp=_stamp(wall), frame_id=WORLD, id=f"{vid}-reference", lines=[line])
        return [("reference", fm.SceneUpdate(entities=[entity]))]

    def convert(self, vid: str, kind: str, payload: bytes, wall: float) -> list[tuple[str, object]]:
        """One message of xwing's JSON channel ``kind``; [] for what has no Foxglove form or does not parse."""
        if kind not in CONVERTED:
            return []  # not even parsed
        try:
            d = json.loads(payload)
        except ValueError:
            return []
        if not isinstance(d, dict):
            return []
        if kind == "status":
            self.on_status(vid, d)
            return []
        if kind == "state":
            return self.on_state(vid, d)
        if kind == "telemetry":
            return self.on_telemetry(vid, d)
        if kind == "trajectory":
            return self.on_trajectory(vid, d, wall)
        return []


_AIRFRAMES: dict[str, object | None] = {}


def _shipped_airframe(name: str):
    if name not in _AIRFRAMES:
        from flight.airframe import AirframeError, get_airframe

        try:
            _AIRFRAMES[name] = get_airframe(name) if name.replace("-", "").replace("_", "").isalnum() else None
        except (AirframeError, OSError, ValueError):
            _AIRFRAMES[name] = None
    return _AIRFRAMES[name]


# ---- live --------------------------------------------------------------------------------------------------
class LiveServer:
    """A foxglove-sdk WebSocket server on 127.0.0.1 (a port the OS picks) with every vehicle's Foxglove channels
    and its JSON state and telemetry (``xwing/<id>/state``, ``xwing/<id>/telemetry``, with their JSON Schemas);
    feed it with :meth:`on_message` (a fleet listener) and :meth:`on_trajectory`. Nothing is encoded for a
    channel no client subscribed to."""

    def __init__(self):
        from flight import schemas as S

        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="xwing", host="127.0.0.1", port=0, context=self.context)
        self.port = self.server.port
        self._schemas = S.json_schemas()
        self._conv = Converter()
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()

    def _channel(self, name: str, make) -> object:
        ch = self._channels.get(name)
        if ch is None:
            with self._lock:
                ch = self._channels.get(name)
                if ch is None:
                    ch = self._channels[name] = make()
        return ch

    def _typed(self, vid: str, kind: str):
        cls = getattr(foxglove.channels, MESSAGE_TYPES[kind].__name__ + "Channel")
        return self._channel(topic(vid, kind), lambda: cls(topic(vid, kind), context=self.context))

    def _json(self, vid: str, kind: str, name: str):
        t = f"xwing/{vid}/{kind}"
        return self._channel(t, lambda: foxglove.Channel(
            t, message_encoding="json", context=self.context,
            schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(self._schemas[name]).encode())))

    def on_message(self, vid: str, kind: str, payload: bytes) -> None:
        try:
            if kind in ("state", "telemetry"):
                ch = self._json(vid, kind, "State" if kind == "state" else "Telemetry")
                if ch.has_sinks():
                    ch.log(payload)
            if kind == "status" or any(self._typed(vid, k).has_sinks() for k in KINDS if k != "reference"):
                for k, msg in self._conv.convert(vid, kind, payload, 0.0):
                    self._typed(vid, k).log(msg)
        except Exception:  # noqa: BLE001 - a live view never takes the gcs's fleet thread down
            return

    def on_trajectory(self, vid: str, trajectory: dict, wall: float) -> None:
        try:
            for k, msg in self._conv.on_trajectory(vid, trajectory, wall):
                self._typed(vid, k).log(msg)
        except Exception:  # noqa: BLE001
            return

    def close(self) -> None:
        self.server.stop()


FOXGLOVE_SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""What Foxglove clients offer; passed through (foxglove-sdk's server speaks the first and refuses the older name)."""


def mount_live(app, port: int, tokens, path: str = "/foxglove") -> None:
    """The live server's WebSocket at ``path`` on the gcs's port, behind a token.

    Foxglove's app cannot send a header, so its connection URL carries the token: ``ws://HOST:PORT/foxglove?token=
    VIEWER`` (a viewer token reads, it commands nothing; an operator token in a URL is refused, as every API
    route refuses tokens in URLs). Scripts may send ``Authorization: Bearer TOKEN`` (viewer or operator) instead.
    Without a good token the upgrade is answered 403 (close 1008) before anything reaches the server; with one,
    frames are relayed both ways with Foxglove's subprotocol."""
    from gcs.auth import VIEWER
    from gcs.server import header_token
    from gcs.viser_proxy import proxy_websocket

    async def socket(ws: WebSocket) -> None:
        header = header_token(ws.headers.get("authorization"), ws.headers.get("x-xwing-token"))
        query = ws.query_params.get("token")
        ok = tokens.role(header) is not None if header else tokens.role(query) == VIEWER
        if not ok:
            await ws.close(code=1008, reason="a token is needed")
            return
        offered = [p for p in (ws.scope.get("subprotocols") or ()) if p in FOXGLOVE_SUBPROTOCOLS]
        await proxy_websocket(ws, f"ws://127.0.0.1:{port}/", offered, 16 * 1024 * 1024)

    app.add_api_websocket_route(path, socket)


# ---- converting an older log --------------------------------------------------------------------------------
def export(src: Path, dst: Path, progress: Callable[[int], None] | None = None) -> dict[str, int]:
    """Copy the log ``src`` into ``dst`` (chunked, zstd, indexed) with the Foxglove channels added from its
    state, telemetry, status and trajectory messages (``progress(n)`` every 5000 messages read). Returns messages
    written per topic kind. Raises ValueError for a file that is not MCAP."""
    from mcap.writer import CompressionType, Writer

    from gcs.recorder import MAGIC, copy_records

    conv = Converter()
    counts: dict[str, int] = {}
    with open(src, "rb") as fin:
        if fin.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{src}: not an MCAP file")
        fin.seek(0)
        with open(dst, "wb") as fout:
            w = Writer(fout, compression=CompressionType.ZSTD)
            w.start(profile="", library="xwing (foxglove export)")
            added: dict[str, int] = {}
            fox_schemas: dict[str, int] = {}
            read = 0

            def fox_channel(vid: str, kind: str) -> int:
                name = topic(vid, kind)
                if name not in added:
                    if kind not in fox_schemas:
                        sc = schema(kind)
                        fox_schemas[kind] = w.register_schema(sc.name, sc.encoding, sc.data)
                    added[name] = w.register_channel(name, "protobuf", fox_schemas[kind])
                return added[name]

            def on_message(channel, message) -> None:
                nonlocal read
                parts = channel.topic.split("/")
                vid, kind = (parts[1] if len(parts) == 3 else ""), parts[-1]
                counts[kind] = counts.get(kind, 0) + 1
                if vid and message.data[:1] == b"{":
                    for k, msg in conv.convert(vid, kind, message.data, message.log_time / 1e9):
                        w.add_message(fox_channel(vid, k), log_time=message.log_time, data=msg.encode(),
                                      publish_time=message.log_time)
                        counts[k] = counts.get(k, 0) + 1
                read += 1
                if progress is not None and read % 5000 == 0:
                    progress(read)

            # Foxglove channels an earlier export added are written afresh, not copied.
            copy_records(fin, w, skip=lambda ch: ch.topic.split("/")[-2:-1] == ["foxglove"], on_message=on_message)
            w.finish()
    return counts
