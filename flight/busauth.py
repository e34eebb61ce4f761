"""Who may speak on a vehicle's keys: an authenticator on every Zenoh message between xwing's own processes.

Zenoh's router ACL and TLS decide who may connect and which keys they may touch; they say nothing in the
default single-machine peer setup, where any process on the host can open a session. So every message an
xwing process sends carries, in its Zenoh *attachment*, an authenticator the receiver checks before it acts:

    xw1 <sender> <counter> <mac>

- ``mac`` = HMAC-SHA256 (truncated to 128 bits, hex) with the bus key over the sender, the counter, the key
  expression and the payload bytes exactly as sent: a message cannot be altered, nor moved to another key
  (``xwing/x2/cmd/arm`` is not ``xwing/x1/cmd/arm``), nor relabelled with another sender.
- ``counter`` is the sender's wall clock in ns, strictly increasing per sender: the receiver refuses one more
  than ``window`` seconds away from its own clock (a recording played back later) and one it has accepted
  before (a replay within the window). The hosts of a gcs and its vehicles keep their clocks within a few
  seconds of each other (NTP or chrony); docs/security.md says what that leaves open.
- The key is 32 random bytes in a 0600 file (64 hex digits), created by the gcs at first start
  (``~/.xwing/bus.key``) and handed to the sim and flight processes it starts (``--bus-key-file``); a real
  vehicle gets a copy of that file.

Everyone holding the key is trusted alike; the sender name only scopes the counters. A message that fails
the check is dropped (or, for a query, answered with a refusal) and counted by reason.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import threading
import time
from collections import Counter, deque
from pathlib import Path

KEY_BYTES = 32
KEY_ENV = "XWING_BUS_KEY_FILE"
"""Environment variable naming the key file (the command lines' --bus-key-file wins)."""
WINDOW_S = 10.0
"""Largest accepted gap between a message's counter (the sender's clock) and the receiver's clock [s]."""
MAC_BYTES = 16
MAX_REMEMBERED = 200_000
"""Counters remembered for the replay check: about 1000 messages/s for a 2 x WINDOW_S span (a flood beyond
that is refused, never remembered without bound)."""
VERSION = b"xw1"


class BusKeyError(ValueError):
    """The bus key file is missing, unreadable, malformed or readable by others."""


def default_key_path() -> Path:
    return Path(os.environ.get("XWING_HOME", Path.home() / ".xwing")) / "bus.key"


def _parse_key(text: str, path: Path) -> bytes:
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise BusKeyError(f"{path}: not hex digits; a bus key is {2 * KEY_BYTES} hex digits") from None
    if len(key) != KEY_BYTES:
        raise BusKeyError(f"{path}: {len(key)} bytes; a bus key is {KEY_BYTES} bytes ({2 * KEY_BYTES} hex digits)")
    return key


def load_key(path: str | Path) -> bytes:
    """The key in ``path``; BusKeyError names what is wrong (missing, malformed, readable by others)."""
    path = Path(path)
    if not path.is_file():
        raise BusKeyError(f"no bus key at {path}: copy the gcs's ~/.xwing/bus.key there (docs/security.md), "
                          "or name it with --bus-key-file")
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise BusKeyError(f"{path}: permissions {oct(mode)} let others read the bus key; chmod 600 it")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise BusKeyError(f"{path}: not a key file (a key is {KEY_BYTES * 2} hex digits on one line)") from None
    return _parse_key(text, path)


def ensure_key(path: str | Path) -> bytes:
    """The key in ``path``, created (random, 0600) when the file does not exist."""
    path = Path(path)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass  # another process created it a moment ago: read theirs
        else:
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_hex(KEY_BYTES) + "\n")
    return load_key(path)


class BusAuth:
    """Seals what this process sends and checks what it receives, with one key.

    Thread-safe: Zenoh delivers on several threads, and several threads send.
    """

    def __init__(self, key: bytes, sender: str, window: float = WINDOW_S, clock=time.time_ns):
        if len(key) != KEY_BYTES:
            raise ValueError(f"a bus key is {KEY_BYTES} bytes (got {len(key)})")
        if not sender or any(c.isspace() for c in sender) or len(sender) > 64:
            raise ValueError(f"sender name {sender!r}: 1..64 characters, no spaces")
        self._key = key
        self.sender = sender
        self._sender = sender.encode()
        self.window_ns = int(window * 1e9)
        self._clock = clock
        self._last = 0
        self._lock = threading.Lock()
        self._seen: set[tuple[bytes, int]] = set()
        self._order: deque[tuple[int, bytes]] = deque()
        self.refused: Counter[str] = Counter()
        """Messages refused, by reason (unauthenticated, malformed, stale, forged, replayed, flood)."""
        self.accepted = 0

    def _mac(self, sender: bytes, counter: bytes, key_expr: bytes, payload: bytes) -> bytes:
        msg = b"\0".join((VERSION, sender, counter, key_expr, payload))
        return hmac.digest(self._key, msg, hashlib.sha256)[:MAC_BYTES]

    def seal(self, key_expr: str, payload: bytes) -> bytes:
        """The attachment for ``payload`` sent on ``key_expr``."""
        with self._lock:
            self._last = counter = max(self._last + 1, self._clock())
        c = str(counter).encode()
        return b" ".join((VERSION, self._sender, c, self._mac(self._sender, c, key_expr.encode(), payload).hex()
                          .encode()))

    def check(self, key_expr: str, payload: bytes, attachment: bytes | None) -> str | None:
        """None when the message is authentic and new; else the reason it is refused (and counted)."""
        reason = self._check(key_expr, payload, attachment)
        with self._lock:
            if reason is None:
                self.accepted += 1
            else:
                self.refused[reason.split(":", 1)[0]] += 1
        return reason

    def _check(self, key_expr: str, payload: bytes, attachment: bytes | None) -> str | None:
        if not attachment:
            return "unauthenticated: no authenticator"
        parts = attachment.split(b" ")
        if len(parts) != 4 or parts[0] != VERSION or not parts[2].isdigit() or len(parts[3]) != 2 * MAC_BYTES:
            return "malformed: authenticator not 'xw1 SENDER COUNTER MAC'"
        _, sender, c, mac_hex = parts
        try:
            mac = bytes.fromhex(mac_hex.decode("ascii"))
        except ValueError:
            return "malformed: MAC not hex"
        if not hmac.compare_digest(mac, self._mac(sender, c, key_expr.encode(), payload)):
            return "forged: MAC does not match (another key, or the message was altered)"
        counter, now = int(c), self._clock()
        if abs(now - counter) > self.window_ns:
            return (f"stale: sent {(now - counter) / 1e9:+.1f} s from this host's clock "
                    f"(window {self.window_ns / 1e9:g} s)")
        with self._lock:
            order, seen = self._order, self._seen
            while order and order[0][0] < now - 2 * self.window_ns:
                seen.discard((order[0][1], order[0][0]))
                order.popleft()
            if (sender, counter) in seen:
                return "replayed: this message was accepted before"
            if len(seen) >= MAX_REMEMBERED:
                return "flood: too many messages in the replay window"
            seen.add((sender, counter))
            order.append((counter, sender))
        return None
