"""The Zenoh edge: sessions, publishers, subscribers and queryables, with explicit endpoints.

Defaults for one machine: peer mode, multicast scouting off, the processes find each other through the
listen/connect endpoints given (``tcp/127.0.0.1:7447`` style). Against a router: mode ``client`` and
``connect`` to it. Anything else Zenoh can do (TLS, user/password authentication, access control) comes from a
Zenoh JSON5 config file (``--zenoh-config``), with the explicit settings applied over it. Payloads are bytes
(JSON from :mod:`flight.schemas`), published and answered with the encoding ``application/json;xwing.<Model>``
(:func:`flight.schemas.encoding_of`).

With a :class:`flight.busauth.BusAuth` every message sent carries an authenticator in its attachment, and the
subscriptions and queryables declared with ``verify=True`` act only on authentic, fresh ones (the rest are
counted in ``auth.refused`` and reported through ``on_refused``).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from flight.busauth import BusAuth
from flight.schemas import encoding_of

MODES = ("peer", "client", "router")
TX_QUEUE_BATCHES = 16
"""Batches per transmit queue of the priorities xwing publishes on (Zenoh's maximum)."""


def make_config(mode: str | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
                multicast: bool | None = None, config_file: str | Path | None = None) -> zenoh.Config:
    """A Zenoh config: ``config_file`` (Zenoh's own JSON5 format) first, then the explicit settings over it.

    Without a file: peer mode, only the endpoints given. With a file, what it says stands unless an argument
    here says otherwise (``None``/empty: not given). Multicast scouting is off unless ``multicast`` is true.
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"zenoh mode '{mode}': peer, client or router")
    for ep in (*listen, *connect):
        if "/" not in ep:
            raise ValueError(f"zenoh endpoint '{ep}': expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config '{path}': no such file")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as err:  # noqa: BLE001 - zenoh raises its own error type for a bad file
            raise ValueError(f"zenoh config '{path}': {err}") from None
    else:
        cfg = zenoh.Config()
        mode = mode or "peer"
    if mode is not None:
        cfg.insert_json5("mode", json.dumps(mode))
    # Off unless asked for here, even under a config file (Zenoh's own default is on): a stray peer on the
    # LAN must not join a vehicle's session by accident.
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    # Room in the transmit queues: nothing is published with BLOCK (see Bus.publish), so a burst (a mode
    # change: status and two events at once, express) must fit; Zenoh's default of 2 batches for DATA_HIGH
    # dropped an event under load.
    for prio in ("data_high", "data"):
        cfg.insert_json5(f"transport/link/tx/queue/size/{prio}", json.dumps(TX_QUEUE_BATCHES))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg


class Bus:
    """One Zenoh session and what this process declared on it."""

    def __init__(self, mode: str | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast: bool | None = None, config_file: str | Path | None = None, auth: BusAuth | None = None):
        try:
            self.session = zenoh.open(make_config(mode, listen, connect, multicast, config_file))
        except zenoh.ZError as err:
            where = f"connect {', '.join(connect)}" if connect else f"listen {', '.join(listen) or 'per config'}"
            raise ConnectionError(f"zenoh session ({mode or 'config'} mode, {where}): {err}") from None
        self._decl: list = []
        self._pubs: dict[str, object] = {}
        self._lock = threading.Lock()
        self.auth = auth
        """None: nothing is sealed and every message is taken (``--insecure-bus``)."""
        self.on_refused: Callable[[str, str], None] | None = None
        """Called (key, reason) on Zenoh's thread for each message a verifying declaration refused; keep it short."""

    def _seal(self, key: str, payload: bytes) -> bytes | None:
        return self.auth.seal(key, payload) if self.auth is not None else None

    def _refused(self, key: str, payload: bytes, attachment) -> str | None:
        """The reason to refuse a message on a verifying declaration, or None to take it."""
        if self.auth is None:
            return None
        reason = self.auth.check(key, payload, bytes(attachment.to_bytes()) if attachment is not None else None)
        if reason is not None and self.on_refused is not None:
            try:
                self.on_refused(key, reason)
            except Exception:  # noqa: BLE001 - a reporting hook never takes the session's thread down
                pass
        return reason

    def publish(self, key: str, payload: bytes, reliable: bool = False) -> None:
        """Publish; never waits on a congested link. ``reliable`` messages (events, status: rare) go ahead of
        the streams (a higher priority) and are re-sent by their producers (status at 5 Hz).

        Nothing is published with Zenoh's BLOCK congestion control: a blocked message stalls the whole
        pipeline it shares, for as long as Zenoh waits on a dead peer (seconds, until the link is closed).
        With BLOCK status messages, a gcs killed mid-flight stalled the router's forwarding and the flight
        processes lost their mocap (tests/system/test_fleet.py).
        """
        pub = self._pubs.get(key)
        if pub is None:
            with self._lock:
                # Express: no batching delay.
                prio = zenoh.Priority.DATA_HIGH if reliable else zenoh.Priority.DATA
                enc = encoding_of(key)
                pub = self._pubs.get(key) or self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.DROP, priority=prio, express=True,
                    encoding=zenoh.Encoding(enc) if enc else zenoh.Encoding.APPLICATION_JSON)
                self._pubs[key] = pub
        pub.put(payload, attachment=self._seal(key, payload))

    def subscribe(self, key: str, callback: Callable[[str, bytes], None], verify: bool = False):
        """Call callback(key, payload) per sample; with ``verify``, only for authentic ones. Returns the
        declaration (for :meth:`unsubscribe`)."""

        def on_sample(sample):
            try:
                k, payload = str(sample.key_expr), bytes(sample.payload.to_bytes())
                if verify and self._refused(k, payload, sample.attachment) is not None:
                    return
                callback(k, payload)
            except Exception:  # noqa: BLE001 - a bad message must not kill the session's thread
                pass

        sub = self.session.declare_subscriber(key, on_sample)
        self._decl.append(sub)
        return sub

    def unsubscribe(self, sub) -> None:
        if sub in self._decl:
            self._decl.remove(sub)
            sub.undeclare()

    def serve(self, key: str, handler: Callable[[str, bytes], bytes],
              refuse: Callable[[str, str], bytes] | None = None) -> None:
        """Answer queries on ``key`` with handler(key, payload) -> reply bytes. With ``refuse``, a query that is
        not authentic is answered refuse(key, reason) and never reaches the handler."""

        def on_query(query):
            k = str(query.key_expr)
            payload = bytes(query.payload.to_bytes()) if query.payload is not None else b""
            try:
                reason = self._refused(k, payload, query.attachment) if refuse is not None else None
                reply = handler(k, payload) if reason is None else refuse(k, reason)
            except Exception as err:  # noqa: BLE001
                reply = json.dumps({"accepted": False, "reason": f"internal error: {err}"}).encode()
            query.reply(query.key_expr, reply, attachment=self._seal(k, reply),
                        encoding=zenoh.Encoding(encoding_of(k, reply=True) or "application/json"))

        self._decl.append(self.session.declare_queryable(key, on_query))

    def query(self, key: str, payload: bytes = b"", timeout: float = 2.0, verify: bool = False) -> list[bytes]:
        """The replies to a query on ``key``; with ``verify``, only the authentic ones (a queryable someone else
        declared on a vehicle's key cannot answer for it)."""
        out = []
        enc = zenoh.Encoding(encoding_of(key) or "application/json")
        for reply in self.session.get(key, payload=payload, timeout=timeout, attachment=self._seal(key, payload),
                                      encoding=enc):
            if reply.ok is not None:
                body = bytes(reply.ok.payload.to_bytes())
                if verify and self._refused(str(reply.ok.key_expr), body, reply.ok.attachment) is not None:
                    continue
                out.append(body)
        return out

    def close(self) -> None:
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.session.close()
