"""Who may do what: operator and viewer tokens, and the one-operator-at-a-time control of each vehicle.

- Anonymous: read-only REST (GET). No live streams.
- Viewer token: read-only REST and the live streams. Every state-changing route answers 403.
- Operator token: everything, but a vehicle obeys one console at a time: the first command of a console takes
  control of a free vehicle; another console gets 409 until it takes over explicitly
  (``POST /api/vehicles/{id}/control`` with ``takeover: true``) or the holder releases.

Tokens come from the environment (``XWING_TOKEN``, ``XWING_VIEWER_TOKEN``) or from ``tokens.json`` in the
gcs home directory, generated at first start with 0600 permissions. Tokens are compared in constant time
and never logged. HTTP requests send one in a header (``Authorization: Bearer T`` or ``X-Xwing-Token: T``); a
browser's WebSocket cannot set headers, so it offers the subprotocols ``xwing`` and ``xwing-token.T`` (the
gcs accepts with ``xwing``). A token is therefore made of characters a subprotocol may hold (:data:`TOKEN_RE`).
"""

from __future__ import annotations

import hmac
import json
import os
import re
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path

OPERATOR, VIEWER = "operator", "viewer"
TOKEN_RE = re.compile(r"[A-Za-z0-9._~-]{16,}")
"""What a token may be: at least 16 characters, each valid in a header and in a WebSocket subprotocol."""
WS_PROTOCOL = "xwing"
"""The subprotocol the gcs accepts a console's WebSocket with (the page offers it beside its token)."""
WS_TOKEN_PREFIX = "xwing-token."
"""An offered subprotocol ``xwing-token.TOKEN`` carries the token of a browser's WebSocket."""


class TokenFileError(RuntimeError):
    pass


@dataclass(frozen=True)
class Tokens:
    operator: str
    viewer: str

    def role(self, token: str | None) -> str | None:
        if not token:
            return None
        if hmac.compare_digest(token.encode(), self.operator.encode()):
            return OPERATOR
        if hmac.compare_digest(token.encode(), self.viewer.encode()):
            return VIEWER
        return None


def load_tokens(home: Path) -> Tokens:
    """Tokens from the environment, else from ``home/tokens.json`` (created 0600 when missing); TokenFileError
    when a token does not match :data:`TOKEN_RE` (the message names the token and where it came from)."""
    env_op, env_view = os.environ.get("XWING_TOKEN"), os.environ.get("XWING_VIEWER_TOKEN")
    path = Path(home) / "tokens.json"
    stored: dict = {}
    if path.exists():
        mode = path.stat().st_mode & 0o777
        if mode & 0o077:
            raise TokenFileError(f"{path}: permissions {oct(mode)} let others read the tokens; chmod 600 it")
        try:
            stored = json.loads(path.read_text())
        except ValueError as err:
            raise TokenFileError(f"{path}: not valid JSON ({err})") from None
        if not isinstance(stored, dict):
            raise TokenFileError(f"{path}: expected an object with 'operator' and 'viewer' tokens")
    if not (env_op and env_view) and not {"operator", "viewer"} <= set(stored):
        stored = {"operator": stored.get("operator") or secrets.token_urlsafe(24),
                  "viewer": stored.get("viewer") or secrets.token_urlsafe(24)}
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump(stored, fh)
        os.chmod(path, 0o600)
    op, view = env_op or stored["operator"], env_view or stored["viewer"]
    sources = (("operator", op, env_op and "XWING_TOKEN"), ("viewer", view, env_view and "XWING_VIEWER_TOKEN"))
    for name, tok, env in sources:
        if not isinstance(tok, str) or not TOKEN_RE.fullmatch(tok):
            size = f"{len(tok)} characters" if isinstance(tok, str) else f"a {type(tok).__name__}"
            raise TokenFileError(f"the {name} token (from {env or path}) must be at least 16 characters of "
                                 f"A-Z a-z 0-9 . _ ~ - (it travels in headers and WebSocket subprotocols); "
                                 f"got {size}")
    if op == view:
        raise TokenFileError("the operator and viewer tokens must differ")
    return Tokens(op, view)


@dataclass(frozen=True)
class Holder:
    console: str
    since: float
    """UNIX time [s]."""


class ControlLeases:
    """Which console controls which vehicle."""

    def __init__(self):
        self._held: dict[str, Holder] = {}
        self._lock = threading.Lock()

    def holder(self, vid: str) -> Holder | None:
        with self._lock:
            return self._held.get(vid)

    def acquire(self, vid: str, console: str, takeover: bool = False) -> Holder | None:
        """Take control for ``console``; returns the other holder that blocks it, or None when granted."""
        with self._lock:
            h = self._held.get(vid)
            if h is not None and h.console != console and not takeover:
                return h
            if h is None or h.console != console:
                self._held[vid] = Holder(console, time.time())
            return None

    def release(self, vid: str, console: str) -> bool:
        with self._lock:
            h = self._held.get(vid)
            if h is not None and h.console == console:
                del self._held[vid]
                return True
            return False
