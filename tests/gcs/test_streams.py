"""The stream hub (gcs/streams.py) on a real fleet over real Zenoh sessions: a vehicle publishing at its real
rates, viewers that keep up, one that stalls, and the rate caps."""

from __future__ import annotations

import asyncio
import json
import secrets
import threading
import time

from flight import schemas as S
from flight.bus import Bus
from flight.busauth import BusAuth
from gcs.fleet import Fleet
from gcs.streams import StreamHub
from tests.gcs_rig import free_port


def _vehicle(bus: Bus, stop: threading.Event, events_every: int = 50, sent: list | None = None) -> None:
    """x1 at its real rates: state 100 Hz, telemetry 50 Hz, status 5 Hz, an event every ``events_every`` states
    (``sent``: the monotonic time of each state is appended: a busy machine publishes fewer)."""
    seq = 0
    while not stop.is_set():
        seq += 1
        now = time.time()
        if sent is not None:
            sent.append(time.monotonic())
        common = {"vehicle": "x1", "seq": seq, "t": float(seq), "wall": now}
        bus.publish("xwing/x1/state", S.encode(S.State(
            **common, position=(0, 0, 1), velocity=(0, 0, 0), q_wxyz=(1, 0, 0, 0), omega_body=(0, 0, 0),
            ref_position=(0, 0, 1), ref_velocity=(0, 0, 0), ref_yaw=0.0, position_error=0.0, mode="hold")))
        if seq % 20 == 1:
            bus.publish("xwing/x1/status", S.encode(S.Status(
                **common, mode="hold", armed=True, arming_failures=[], latched=[], fc_link_age=0.1, mocap_age=0.01,
                gcs_age=0.1, airframe="xwing-naca0015", controller="indi")), reliable=True)
        if seq % events_every == 0:
            bus.publish("xwing/x1/events", S.encode(S.Event(**common, topic="test", text=f"event {seq}")),
                        reliable=True)
        time.sleep(0.01)


def test_viewers_get_the_newest_frames_at_their_rate_and_every_event_in_order():
    key = secrets.token_bytes(32)
    ep = f"tcp/127.0.0.1:{free_port()}"
    gcs_bus = Bus(listen=[ep], auth=BusAuth(key, "gcs"))
    fleet = Fleet(gcs_bus, heartbeat=False)
    vbus = Bus(connect=[ep], auth=BusAuth(key, "flight.x1"))
    stop = threading.Event()
    sent: list[float] = []
    pub = threading.Thread(target=_vehicle, args=(vbus, stop, 50, sent), daemon=True)

    async def watch(hub, rate, stall_at=None, seconds=4.0):
        viewer = hub.viewer("x1", rate)
        got, t0 = [], time.monotonic()
        try:
            while time.monotonic() - t0 < seconds:
                viewer.wake.clear()
                frames, retry = viewer.frames(time.monotonic())
                got.extend((time.monotonic(), json.loads(f)) for f in frames)
                if stall_at is not None and time.monotonic() - t0 > stall_at:
                    await asyncio.sleep(1.0)  # a viewer whose socket stalls for a second
                    stall_at = None
                timeout = 0.5 if retry is None else max(0.0, retry - time.monotonic())
                try:
                    await asyncio.wait_for(viewer.wake.wait(), timeout)
                except TimeoutError:
                    pass
        finally:
            viewer.close()
        return got, viewer

    async def main():
        hub = StreamHub(fleet)
        try:
            return await asyncio.gather(watch(hub, 50.0), watch(hub, 10.0), watch(hub, 50.0, stall_at=2.0))
        finally:
            hub.close()

    try:
        time.sleep(0.5)
        pub.start()
        assert fleet.wait_for("x1", 5.0)
        (fast, _), (slow, _), (stalled, st_viewer) = asyncio.run(main())
    finally:
        stop.set()
        pub.join(2)
        fleet.close()
        vbus.close()
        gcs_bus.close()

    def states(got):
        return [(w, m) for w, m in got if m["kind"] == "state"]

    def rate(got):
        s = states(got)
        return (len(s) - 1) / (s[-1][0] - s[0][0])

    def events(got):
        return [m["seq"] for _, m in got if m["kind"] == "event"]

    r_fast, r_slow = rate(fast), rate(slow)
    s_fast = states(fast)
    window = [t for t in sent if s_fast[0][0] <= t <= s_fast[-1][0]]
    r_sent = (len(window) - 1) / (window[-1] - window[0])  # what x1 published meanwhile (100/s on a quiet host)
    # After the stall: the first state it gets is the newest one (its seq within a few of the fast viewer's at
    # that moment), not the backlog of the second it missed.
    t_resume = next(w for (w, _), (w2, _) in zip(states(stalled), states(stalled)[1:], strict=False) if w2 - w > 0.9)
    after = [m for w, m in states(stalled) if w > t_resume + 0.9][0]
    newest = max(m["seq"] for w, m in states(fast) if w <= t_resume + 1.0 + 0.05)
    print(f"rates: {r_fast:.1f}/s (asked 50), {r_slow:.1f}/s (asked 10) of {r_sent:.1f}/s published; stalled "
          f"viewer resumed at state "
          f"{after['seq']} (newest {newest}), {st_viewer.dropped} superseded; events {events(fast)}")
    # Each viewer at its rate, or at what was published when that is less (a busy host published 27/s once).
    assert 0.8 * min(50.0, r_sent) <= r_fast <= 63 and 0.8 * min(10.0, r_sent) <= r_slow <= 12.6, (
        r_fast, r_slow, r_sent)
    assert newest - after["seq"] <= 5, (after["seq"], newest)
    # Every event, in order, to every viewer (the stalled one too).
    assert events(fast) and events(fast) == sorted(events(fast))
    assert events(stalled) == events(fast) == events(slow)
    # The newest status first, at once.
    assert fast[0][1]["kind"] == "status"
