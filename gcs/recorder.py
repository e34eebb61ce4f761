"""Flight logs: each vehicle's Zenoh streams, from arm to disarm, into an MCAP file (opens in Foxglove).

One file per flight, ``<vehicle>-<YYYYmmdd-HHMMSS>.mcap`` in the log directory. Channels carry JSON messages
with their JSON Schemas (flight/schemas.py): ``xwing/<id>/state``, ``telemetry``, ``status``, ``events``,
``cmd`` (every command the gcs sent and the vehicle's reply) and ``trajectory`` (what was loaded). The
airframe, controller and the parameters set through the gcs are MCAP metadata records at the start.

Crash safety: the file is written without chunks, so every message is a complete record on its own, and
the file is flushed to the OS at least every ``FLUSH_PERIOD``; a ``kill -9`` of the gcs loses at most that
much and leaves a file every MCAP stream reader reads up to the last complete record (only the summary at
the end is missing). A clean stop writes the summary too.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import Writer

from flight import schemas as S

FLUSH_PERIOD = 0.5
"""Longest time a received message waits in the process before it reaches the OS [s]."""
TAIL = 1.0
"""Recording continues this long after disarm, to catch the last status and events [s]."""
CHANNELS = {"state": "State", "telemetry": "Telemetry", "status": "Status", "events": "Event"}


@dataclass
class _Flight:
    path: Path
    fh: object
    writer: Writer
    channels: dict[str, int]
    seq: int = 0
    last_flush: float = 0.0
    stop_at: float | None = None
    messages: int = 0


class Recorder:
    """Records every vehicle's flights; feed it with :meth:`on_message` (a fleet listener)."""

    def __init__(self, log_dir: Path, meta=None):
        """``meta(vid) -> dict``: written at the start of a flight (airframe, parameters; ``trajectory``: the
        trajectory JSON loaded before arming, recorded on the trajectory channel)."""
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.meta = meta or (lambda vid: {})
        self.flights: dict[str, _Flight] = {}
        self.done: list[Path] = []
        self._armed: dict[str, bool] = {}
        self._lock = threading.Lock()
        self._schemas = {name: json.dumps(s).encode() for name, s in S.json_schemas().items()}

    # ---- feeding ------------------------------------------------------------------------------------
    def on_message(self, vid: str, kind: str, payload: bytes) -> None:
        now = time.time()
        with self._lock:
            if kind == "status":
                try:
                    armed = bool(json.loads(payload).get("armed"))
                except ValueError:
                    return
                was = self._armed.get(vid, False)
                self._armed[vid] = armed
                if armed and not was:
                    if vid in self.flights:
                        self.flights[vid].stop_at = None  # re-armed within the tail: one flight
                    else:
                        self._open(vid, now)
                elif was and not armed and vid in self.flights:
                    self.flights[vid].stop_at = now + TAIL
            f = self.flights.get(vid)
            if f is None:
                return
            self._write(f, f"xwing/{vid}/{kind}", payload, now)
            if f.stop_at is not None and now >= f.stop_at:
                self._close(vid)

    def on_command(self, vid: str, request: dict, reply: dict | None) -> None:
        """A command the gcs sent and the vehicle's answer (None: no answer)."""
        now = time.time()
        with self._lock:
            if request.get("verb") == "arm" and reply and reply.get("accepted") and vid not in self.flights:
                self._open(vid, now)  # the flight starts with the accepted arm, before its status arrives
            f = self.flights.get(vid)
            if f is not None:
                self._write(f, f"xwing/{vid}/cmd", json.dumps({"request": request, "reply": reply}).encode(), now)

    def on_trajectory(self, vid: str, trajectory: dict) -> None:
        with self._lock:
            f = self.flights.get(vid)
            if f is not None:
                self._write(f, f"xwing/{vid}/trajectory", json.dumps(trajectory).encode(), time.time())

    # ---- files --------------------------------------------------------------------------------------
    def _open(self, vid: str, now: float) -> None:
        path = self.log_dir / f"{vid}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = path.with_name(f"{path.stem.split('.')[0]}.{n}.mcap")
        fh = open(path, "wb")  # noqa: SIM115 - closed by _close
        w = Writer(fh, use_chunking=False)
        w.start(profile="", library="xwing")
        channels = {}
        for kind, schema in CHANNELS.items():
            sid = w.register_schema(schema, "jsonschema", self._schemas[schema])
            channels[f"xwing/{vid}/{kind}"] = w.register_channel(f"xwing/{vid}/{kind}", "json", sid)
        cmd_schema = json.dumps({"type": "object", "properties": {
            "request": self._schemas_obj("CommandRequest"), "reply": {"anyOf": [
                self._schemas_obj("CommandReply"), {"type": "null"}]}}}).encode()
        sid = w.register_schema("Command", "jsonschema", cmd_schema)
        channels[f"xwing/{vid}/cmd"] = w.register_channel(f"xwing/{vid}/cmd", "json", sid)
        from flight.traj.trajectory import trajectory_schema

        sid = w.register_schema("Trajectory", "jsonschema", json.dumps(trajectory_schema()).encode())
        channels[f"xwing/{vid}/trajectory"] = w.register_channel(f"xwing/{vid}/trajectory", "json", sid)
        try:
            meta = dict(self.meta(vid))
        except Exception:  # noqa: BLE001 - a flight is recorded even when its metadata cannot be gathered
            meta = {}
        traj = meta.pop("trajectory", None)
        w.add_metadata("xwing", {"vehicle": vid, "started": f"{now:.3f}", **{k: str(v) for k, v in meta.items()}})
        f = self.flights[vid] = _Flight(path, fh, w, channels, last_flush=now)
        if traj is not None:  # loaded before arming
            self._write(f, f"xwing/{vid}/trajectory", json.dumps(traj).encode(), now)
        fh.flush()

    def _schemas_obj(self, name: str) -> dict:
        return json.loads(self._schemas[name])

    def _write(self, f: _Flight, topic: str, payload: bytes, now: float) -> None:
        ch = f.channels.get(topic)
        if ch is None:
            return
        ns = int(now * 1e9)
        f.seq += 1
        f.writer.add_message(ch, log_time=ns, data=payload, publish_time=ns, sequence=f.seq)
        f.messages += 1
        if now - f.last_flush >= FLUSH_PERIOD:
            f.fh.flush()
            f.last_flush = now

    def _close(self, vid: str) -> None:
        f = self.flights.pop(vid)
        f.writer.finish()
        f.fh.close()
        self.done.append(f.path)

    def flush(self) -> None:
        """Called periodically: pushes quiet files to the OS and ends flights whose tail has passed."""
        now = time.time()
        with self._lock:
            for vid, f in list(self.flights.items()):
                f.fh.flush()
                f.last_flush = now
                if f.stop_at is not None and now >= f.stop_at:
                    self._close(vid)

    def close(self) -> None:
        with self._lock:
            for vid in list(self.flights):
                self._close(vid)
