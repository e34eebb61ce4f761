"""Flight logs: each vehicle's Zenoh streams, from arm to disarm, into an MCAP file (opens in Foxglove).

One file per flight, ``<vehicle>-<YYYYmmdd-HHMMSS>.mcap`` in the log directory. Channels carry JSON messages
with their JSON Schemas (flight/schemas.py): ``xwing/<id>/state``, ``telemetry``, ``status``, ``events``,
``cmd`` (every command the gcs sent and the vehicle's reply) and ``trajectory`` (what was loaded). The
airframe, controller and the parameters set through the gcs are MCAP metadata records at the start.

Beside them, Foxglove's well-known schemas (gcs/foxglove.py): ``xwing/<id>/foxglove/pose`` (PoseInFrame),
``tf`` (FrameTransform ``world`` -> ``<id>``), ``thrust`` and ``reference`` (SceneUpdate), so Foxglove's 3D panel
shows the flight as it opens the file.

The file is chunked, zstd-compressed and indexed (the official readers' default). Crash safety: the chunk in
progress is closed and the file flushed to the OS at least every ``FLUSH_PERIOD``, so a ``kill -9`` of the gcs
loses at most that much and leaves complete chunks that every MCAP stream reader reads (only the summary at the
end is missing). A clean stop writes the summary too. The standard reader's default call
(``mcap.reader.make_reader(f).iter_messages()``) needs that summary, so a cut file is repaired on the first
listing of its folder (:func:`repair_cut_logs`, from ``xwing logs`` and ``GET /api/logs``): its complete
records are rewritten into a chunked, indexed file of the same name, the original kept beside it as
``NAME.mcap.cut``.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from struct import error as struct_error

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flight import schemas as S
from gcs import foxglove as fox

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
        self._fox = fox.Converter()
        """Foxglove's messages from the recorded ones; it learns each vehicle's airframe from its statuses."""
        self._lock = threading.Lock()
        self._schemas = {name: json.dumps(s).encode() for name, s in S.json_schemas().items()}

    # ---- feeding ------------------------------------------------------------------------------------
    def on_message(self, vid: str, kind: str, payload: bytes) -> None:
        now = time.time()
        with self._lock:
            if kind == "status":
                try:
                    status = json.loads(payload)
                    armed = bool(status.get("armed"))
                except (ValueError, AttributeError):
                    return
                self._fox.on_status(vid, status)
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
            self._write_foxglove(f, vid, kind, payload, now)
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
                data = json.dumps(trajectory).encode()
                self._write(f, f"xwing/{vid}/trajectory", data, time.time())
                self._write_foxglove(f, vid, "trajectory", data, time.time())

    # ---- files --------------------------------------------------------------------------------------
    def _open(self, vid: str, now: float) -> None:
        path = self.log_dir / f"{vid}-{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = path.with_name(f"{path.stem.split('.')[0]}.{n}.mcap")
        fh = open(path, "wb")  # noqa: SIM115 - closed by _close
        w = Writer(fh, compression=CompressionType.ZSTD)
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
        for kind in fox.KINDS:
            sc = fox.schema(kind)
            sid = w.register_schema(sc.name, sc.encoding, sc.data)
            channels[fox.topic(vid, kind)] = w.register_channel(fox.topic(vid, kind), "protobuf", sid)
        try:
            meta = dict(self.meta(vid))
        except Exception:  # noqa: BLE001 - a flight is recorded even when its metadata cannot be gathered
            meta = {}
        traj = meta.pop("trajectory", None)
        w.add_metadata("xwing", {"vehicle": vid, "started": f"{now:.3f}", **{k: str(v) for k, v in meta.items()}})
        f = self.flights[vid] = _Flight(path, fh, w, channels, last_flush=now)
        if traj is not None:  # loaded before arming
            data = json.dumps(traj).encode()
            self._write(f, f"xwing/{vid}/trajectory", data, now)
            self._write_foxglove(f, vid, "trajectory", data, now)
        w.flush()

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
            f.writer.flush()  # closes the chunk in progress: complete on disk for any stream reader
            f.last_flush = now

    def _write_foxglove(self, f: _Flight, vid: str, kind: str, payload: bytes, now: float) -> None:
        if kind == "status":
            return  # read in on_message already (the airframe)
        for k, msg in self._fox.convert(vid, kind, payload, now):
            self._write(f, fox.topic(vid, k), msg.encode(), now)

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
                if now - f.last_flush >= FLUSH_PERIOD:
                    f.writer.flush()
                    f.last_flush = now
                if f.stop_at is not None and now >= f.stop_at:
                    self._close(vid)

    def recording(self) -> set[Path]:
        """The files being written now (never repaired)."""
        with self._lock:
            return {f.path for f in self.flights.values()}

    def close(self) -> None:
        with self._lock:
            for vid in list(self.flights):
                self._close(vid)


# ---- repairing a cut file ---------------------------------------------------------------------------------
MAGIC = b"\x89MCAP0\r\n"
BUSY_AGE = 10.0
"""A file modified this recently may still be written (a flight being recorded): never repaired [s]."""
RECORD_LIMIT = 64 * 1024 * 1024
"""Largest record the repair reads [bytes]: a cut record's garbage length ends the read, not the memory."""


def is_cut(path: Path) -> bool:
    """An MCAP file without its closing magic: written by a process that died before ``finish()``."""
    with open(path, "rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            return False
        fh.seek(0, 2)
        if fh.tell() < 2 * len(MAGIC):
            return True
        fh.seek(-len(MAGIC), 2)
        return fh.read() != MAGIC


def repair(path: Path) -> int:
    """Rewrite the complete records of the cut file ``path`` into a valid, indexed MCAP of the same name; the
    original is kept as ``NAME.mcap.cut``. Returns the number of messages kept."""
    path = Path(path)
    cut = path.with_name(path.name + ".cut")
    tmp = path.with_name(path.name + ".repairing")
    with open(path, "rb") as src, open(tmp, "wb") as out:
        w = Writer(out)
        w.start(profile="", library="xwing (repaired)")
        kept = copy_records(src, w)
        w.finish()
    path.rename(cut)
    tmp.rename(path)
    return kept


def copy_records(src, w: Writer, skip=None, on_message=None) -> int:
    """Every complete record of the MCAP stream ``src`` into the started writer ``w``: schemas, channels (but those
    ``skip(channel)`` names), messages and metadata, up to a cut if there is one. ``on_message(channel, message)``
    after each message copied. Returns the messages copied."""
    copied = 0
    schema_ids: dict[int, int] = {}
    channels: dict[int, tuple[int, Channel]] = {}
    try:
        for r in StreamReader(src, record_size_limit=RECORD_LIMIT).records:
            if isinstance(r, Schema):
                schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel) and r.schema_id in schema_ids | {0: 0} and not (skip and skip(r)):
                channels[r.id] = (w.register_channel(r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0),
                                                     r.metadata), r)
            elif isinstance(r, Message) and r.channel_id in channels:
                cid, ch = channels[r.channel_id]
                w.add_message(cid, log_time=r.log_time, data=r.data, publish_time=r.publish_time,
                              sequence=r.sequence)
                copied += 1
                if on_message is not None:
                    on_message(ch, r)
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, r.metadata)
    except (McapError, EOFError, ValueError, AssertionError, KeyError, struct_error):
        pass  # the cut: everything before it is kept
    return copied


def repair_cut_logs(log_dir: Path, busy: set[Path] | frozenset = frozenset()) -> list[tuple[str, int]]:
    """Repair every cut MCAP file in ``log_dir`` not in ``busy`` and not modified within BUSY_AGE (a file a
    recorder may still be writing). Returns (name, messages kept) per repaired file; a file that cannot be
    repaired is left as it is."""
    done = []
    now = time.time()
    for p in sorted(Path(log_dir).glob("*.mcap")):
        try:
            if p in busy or now - p.stat().st_mtime < BUSY_AGE or not is_cut(p):
                continue
            done.append((p.name, repair(p)))
        except OSError:
            continue
    return done
