"""The gcs's view of the vehicles on the Zenoh network: what they publish, and the way to command them.

Vehicles are discovered from their ``status`` stream (``xwing/*/status``): a flight process anywhere on the
network, simulated or real, shows up the same way. The fleet keeps each vehicle's latest state, telemetry and
status and its recent events, fans every message out to listeners (the WebSocket streams), sends the gcs
heartbeat every vehicle's supervisor watches, and turns commands into Zenoh queries on ``cmd/<verb>``.

Zenoh delivers samples on its own threads; listeners are called there and must not block (the server hands
them to its event loop with ``call_soon_threadsafe``).
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from flight import schemas as S
from flight.bus import Bus

HEARTBEAT_PERIOD = 0.1
"""gcs heartbeat period [s]; the supervisor's default timeout is 0.5 s."""
ONLINE_TIMEOUT = 2.0
"""A vehicle whose last status is older than this is reported offline [s] (status comes at 5 Hz)."""
STREAMS = ("state", "telemetry", "status", "events")

Listener = Callable[[str, str, bytes], None]
"""listener(vehicle, kind, payload JSON bytes)."""


_VEHICLE_ID = re.compile(S.VEHICLE_ID.strip("^$"))


_SCHEMAS = {"state": S.State, "telemetry": S.Telemetry, "status": S.Status, "events": S.Event}


def _valid(kind: str, msg: dict, vid: str) -> bool:
    """A message the gcs keeps and serves: it validates against its stream's schema (finite numbers, known
    fields) and names its own key's id. Every stream, not only the status: one NaN stored from a sealed but
    broken sender made every read of the vehicle a 500 (about 30 us a message here, 1 % of a core per vehicle)."""
    try:
        return _SCHEMAS[kind].model_validate(msg).vehicle == vid
    except Exception:  # noqa: BLE001 - pydantic's ValidationError, or anything a hostile payload brings
        return False


class CommandTimeout(RuntimeError):
    """No reply from the vehicle's flight process."""


@dataclass
class VehicleView:
    """What the gcs knows of one vehicle (latest messages as decoded JSON dicts)."""

    id: str
    status: dict | None = None
    state: dict | None = None
    telemetry: dict | None = None
    events: deque = field(default_factory=lambda: deque(maxlen=500))
    last_seen: float = 0.0
    """gcs monotonic time of the last message [s]."""
    first_seen: float = 0.0
    heartbeat: bool = True
    """False stops this vehicle's gcs heartbeat (a test of the heartbeat failsafe, or a deliberate hand-off)."""
    received: dict = field(default_factory=lambda: dict.fromkeys(STREAMS, 0))

    @property
    def online(self) -> bool:
        return self.status is not None and time.monotonic() - self.last_seen < ONLINE_TIMEOUT

    def summary(self) -> dict:
        st = self.status or {}
        tel = self.telemetry or {}
        return {
            "id": self.id, "online": self.online, "age": round(time.monotonic() - self.last_seen, 3),
            "mode": st.get("mode"), "armed": st.get("armed"), "airframe": st.get("airframe"),
            "controller": st.get("controller"), "trajectory": st.get("trajectory"),
            "arming_failures": st.get("arming_failures", []), "latched": st.get("latched", []),
            "bus_auth": st.get("bus_auth"), "bus_refused": st.get("bus_refused"),
            "battery_voltage": tel.get("battery_voltage"), "position_error": (self.state or {}).get("position_error"),
        }


class Fleet:
    """Zenoh-side state of every vehicle, and commands to them."""

    def __init__(self, bus: Bus, operator: str = "gcs", heartbeat: bool = True):
        self.bus = bus
        self.operator = operator
        self.vehicles: dict[str, VehicleView] = {}
        self._listeners: list[Listener] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.dropped = 0
        """Messages dropped as malformed (bad key, not JSON, a status that fails its schema)."""
        # With the bus key, only the vehicles' own processes are heard: a message without a valid
        # authenticator is dropped before it is parsed (counted in bus.auth.refused).
        for kind in STREAMS:
            bus.subscribe(f"xwing/*/{kind}", lambda k, p, kind=kind: self._on_message(kind, k, p), verify=True)
        self._hb_thread = None
        if heartbeat:
            self._hb_thread = threading.Thread(target=self._beat, name="gcs-heartbeat", daemon=True)
            self._hb_thread.start()

    # ---- receiving ---------------------------------------------------------------------------------
    def _on_message(self, kind: str, key: str, payload: bytes) -> None:
        # Every incoming message is untrusted: anything malformed is dropped and counted, never raised.
        parts = key.split("/")
        vid = parts[1] if len(parts) >= 3 else ""
        try:
            msg = json.loads(payload)
        except ValueError:
            msg = None
        if not _VEHICLE_ID.fullmatch(vid) or not isinstance(msg, dict) or not _valid(kind, msg, vid):
            self.dropped += 1
            return
        now = time.monotonic()
        with self._lock:
            v = self.vehicles.get(vid)
            if v is None:
                if kind != "status":  # a vehicle joins by its status, which names its airframe and mode
                    return
                v = self.vehicles[vid] = VehicleView(vid, first_seen=now)
            v.last_seen = now
            v.received[kind] += 1
            if kind == "events":
                v.events.append(msg)
            else:
                setattr(v, kind, msg)
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(vid, kind, payload)
            except Exception:  # noqa: BLE001 - one broken listener must not starve the others
                pass

    def inject_event(self, vid: str, level: str, topic: str, text: str) -> None:
        """An event of the gcs's own about a vehicle (a process crash), stored and streamed like the vehicle's."""
        ev = {"kind": "event", "vehicle": vid, "seq": 0, "t": time.monotonic(), "wall": time.time(),
              "level": level, "topic": topic, "text": text[:500]}
        with self._lock:
            v = self.vehicles.get(vid)
            if v is not None:
                v.events.append(ev)
            listeners = list(self._listeners)
        payload = json.dumps(ev).encode()
        for fn in listeners:
            try:
                fn(vid, "events", payload)
            except Exception:  # noqa: BLE001
                pass

    def add_listener(self, fn: Listener) -> None:
        with self._lock:
            self._listeners.append(fn)

    def remove_listener(self, fn: Listener) -> None:
        with self._lock:
            if fn in self._listeners:
                self._listeners.remove(fn)

    def get(self, vid: str) -> VehicleView | None:
        with self._lock:
            return self.vehicles.get(vid)

    def ids(self) -> list[str]:
        with self._lock:
            return sorted(self.vehicles)

    def forget(self, vid: str) -> None:
        with self._lock:
            self.vehicles.pop(vid, None)

    def wait_for(self, vid: str, timeout: float) -> VehicleView | None:
        """Block until ``vid`` has published its status (or the timeout passes)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = self.get(vid)
            if v is not None and v.online:
                return v
            time.sleep(0.05)
        return None

    # ---- sending -----------------------------------------------------------------------------------
    def _beat(self) -> None:
        seq = 0
        while not self._stop.wait(HEARTBEAT_PERIOD):
            seq += 1
            with self._lock:
                targets = [v.id for v in self.vehicles.values() if v.heartbeat]
            for vid in targets:
                # One vehicle's trouble (a closing session, anything) never stops the heartbeat to the others.
                try:
                    hb = S.Heartbeat(vehicle=vid, seq=seq, t=time.monotonic(), wall=time.time(),
                                     operator=self.operator)
                    self.bus.publish(S.key(vid, "heartbeat/gcs"), S.encode(hb))
                except Exception:  # noqa: BLE001
                    pass

    def command(self, vid: str, verb: str, args: dict | None = None, operator: str = "", timeout: float = 3.0) -> dict:
        """Send ``verb`` to the vehicle and return its reply (a CommandReply as a dict)."""
        req = S.CommandRequest(verb=verb, args=args or {}, operator=operator or self.operator)
        replies = self.bus.query(S.key(vid, f"cmd/{verb}"), S.encode(req), timeout=timeout, verify=True)
        if not replies:
            raise CommandTimeout(f"vehicle '{vid}' did not answer '{verb}' within {timeout:g} s")
        return json.loads(replies[0])

    def sim_control(self, vid: str, control: S.SimControl, timeout: float = 3.0) -> dict:
        replies = self.bus.query(S.key(vid, "sim/control"), S.encode(control), timeout=timeout, verify=True)
        if not replies:
            raise CommandTimeout(f"no simulator answers for vehicle '{vid}' (a real vehicle has none)")
        return json.loads(replies[0])

    def bus_counts(self) -> dict:
        """What the gcs refused on the bus: malformed messages and, by reason, unauthenticated ones."""
        auth = self.bus.auth
        return {"authenticated": auth is not None, "malformed": self.dropped,
                "refused": dict(auth.refused) if auth is not None else {}}

    def close(self) -> None:
        self._stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=1.0)
