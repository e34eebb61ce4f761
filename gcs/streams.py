"""The live streams to browsers: every viewer fed from one fleet listener, the newest frame of each stream, never a
queue that grows.

A vehicle's messages arrive on Zenoh's threads (gcs/fleet.py). The hub keeps, per vehicle, the newest state,
telemetry and status as text (decoded once, shared by every viewer) and the last events in order; it wakes the
event loop at most once per message for all viewers together. Each viewer's sender (:meth:`Viewer.frames`)
takes, when it is free to send: every event it has not sent yet, then the newest status, state and telemetry it
has not sent, at most ``rate`` per second for state and telemetry. A viewer that cannot keep up gets fewer,
newer frames; nothing piles up in the gcs's memory, and no viewer slows another or the operator.

Load shedding: when the event loop falls behind (a timer measures how late it runs), viewers that are not an
operator's console drop to ``SHED_RATE`` until it has caught up; an operator's view keeps its rate.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field

LATEST = ("status", "state", "telemetry")
"""Streams of which a viewer gets the newest frame only."""
RATED = ("state", "telemetry")
"""... of those, the ones capped at the viewer's rate (status is rare and always passes)."""
EVENTS_KEPT = 64
"""Events kept per vehicle for viewers that were busy (events are never dropped for a viewer that keeps up)."""
SHED_LAG = 0.020
"""The event loop this late [s] (measured every LAG_PERIOD): viewers' rates are shed."""
LAG_PERIOD = 0.05
SHED_RATE = 5.0
"""State and telemetry per second for a viewer while the loop is behind."""
SHED_HOLD = 2.0
"""Shedding lasts at least this long after the loop was last seen late [s]."""


@dataclass
class _Vehicle:
    seq: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LATEST, 0))
    text: dict[str, str | None] = field(default_factory=lambda: dict.fromkeys(LATEST))
    events: deque = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    """(seq, text) of the last events."""
    event_seq: int = 0
    viewers: set = field(default_factory=set)


class Viewer:
    """One WebSocket's view of one vehicle."""

    def __init__(self, hub: StreamHub, vid: str, rate: float, privileged: bool):
        self.hub, self.vid = hub, vid
        self.rate = rate
        self.privileged = privileged
        """An operator's console: never shed."""
        self.wake = asyncio.Event()
        self.sent = dict.fromkeys(LATEST, 0)
        self.sent_event = 0
        self._next = dict.fromkeys(RATED, 0.0)
        self.dropped = 0
        """State and telemetry frames superseded before this viewer could take them."""

    def frames(self, now: float) -> tuple[list[str], float | None]:
        """What to send now, and when to look again for a rated frame held back by the rate (None: on news)."""
        return self.hub._frames(self, now)

    def close(self) -> None:
        self.hub._remove(self)


class StreamHub:
    """The fleet listener behind every ``/api/vehicles/{id}/stream`` socket; create it on the event loop."""

    def __init__(self, fleet, loop: asyncio.AbstractEventLoop | None = None):
        self.loop = loop or asyncio.get_running_loop()
        self._lock = threading.Lock()
        self._vehicles: dict[str, _Vehicle] = {}
        self._wake_pending: set[str] = set()
        self.shed_until = 0.0
        self.lag = 0.0
        """How late the event loop ran last [s]."""
        self._lag_task = self.loop.create_task(self._watch_lag())
        self.fleet = fleet
        fleet.add_listener(self._on_message)

    # ---- Zenoh's threads ------------------------------------------------------------------------------
    def _on_message(self, vid: str, kind: str, payload: bytes) -> None:
        text = payload.decode(errors="replace")  # once per frame, for every viewer
        with self._lock:
            v = self._vehicles.get(vid)
            if v is None:
                v = self._vehicles[vid] = _Vehicle()
            if kind == "events":
                v.event_seq += 1
                v.events.append((v.event_seq, text))
            elif kind in LATEST:
                v.seq[kind] += 1
                v.text[kind] = text
            else:
                return
            if not v.viewers or vid in self._wake_pending:
                return
            self._wake_pending.add(vid)
        try:
            self.loop.call_soon_threadsafe(self._wake, vid)
        except RuntimeError:
            pass  # the loop closed: the gcs is stopping

    # ---- the event loop -----------------------------------------------------------------------------
    def _wake(self, vid: str) -> None:
        with self._lock:
            self._wake_pending.discard(vid)
            v = self._vehicles.get(vid)
            viewers = list(v.viewers) if v else []
        for viewer in viewers:
            viewer.wake.set()

    async def _watch_lag(self) -> None:
        loop = self.loop
        while True:
            t = loop.time()
            await asyncio.sleep(LAG_PERIOD)
            self.lag = max(0.0, loop.time() - t - LAG_PERIOD)
            if self.lag > SHED_LAG:
                self.shed_until = time.monotonic() + SHED_HOLD

    @property
    def shedding(self) -> bool:
        return time.monotonic() < self.shed_until

    def viewer(self, vid: str, rate: float, privileged: bool = False) -> Viewer:
        """A new viewer of ``vid``; it gets the newest status at once, then only events from now on."""
        viewer = Viewer(self, vid, rate, privileged)
        known = self.fleet.get(vid)
        with self._lock:
            v = self._vehicles.get(vid)
            if v is None:
                v = self._vehicles[vid] = _Vehicle()
            if v.text["status"] is None and known is not None and known.status is not None:
                v.text["status"], v.seq["status"] = json.dumps(known.status), 1  # heard before the hub was
            v.viewers.add(viewer)
            viewer.sent_event = v.event_seq
            viewer.sent.update({k: v.seq[k] - 1 if k == "status" else v.seq[k] for k in LATEST})
        viewer.wake.set()
        return viewer

    def _remove(self, viewer: Viewer) -> None:
        with self._lock:
            v = self._vehicles.get(viewer.vid)
            if v is not None:
                v.viewers.discard(viewer)

    def _frames(self, viewer: Viewer, now: float) -> tuple[list[str], float | None]:
        rate = viewer.rate if viewer.privileged or not self.shedding else min(viewer.rate, SHED_RATE)
        period = 1.0 / rate
        out, retry = [], None
        with self._lock:
            v = self._vehicles.get(viewer.vid)
            if v is None:
                return out, None
            out.extend(text for seq, text in v.events if seq > viewer.sent_event)
            viewer.sent_event = v.event_seq
            for kind in LATEST:
                seq = v.seq[kind]
                if seq <= viewer.sent[kind] or v.text[kind] is None:
                    continue
                if kind in RATED:
                    if now < viewer._next[kind]:
                        retry = viewer._next[kind] if retry is None else min(retry, viewer._next[kind])
                        continue
                    viewer._next[kind] = now + 0.8 * period  # 0.8: a jittery 100 Hz source gives the full rate
                    viewer.dropped += seq - viewer.sent[kind] - 1
                out.append(v.text[kind])
                viewer.sent[kind] = seq
        return out, retry

    def close(self) -> None:
        self._lag_task.cancel()
        self.fleet.remove_listener(self._on_message)
