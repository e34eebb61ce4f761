"""schemathesis over a running gcs's OpenAPI, with hostile numbers and strings mixed in (the shared part of
tests/system/test_gcs_schemathesis.py and bench/fuzz_api.py).

schemathesis generates each operation's inputs from the schema (positive: what it documents; negative: what
it does not); on top of that, any number in a body may become NaN, +-Infinity, +-1e308, a denormal or 2**64,
any string 300 characters, a path or a NUL, and any query value one of those spelt as text. A request that
gets no response at all (the connection reset) counts as status 599. JSON bodies are
sent with NaN and Infinity as the bare tokens Python writes (what a careless client sends). Nothing is
asserted per request: every response is counted, and server errors and undocumented non-4xx statuses are
kept with the request that gave them.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from dataclasses import dataclass, field

import httpx
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.core import NOT_SET

POISON_NUMBERS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 2**64, -(2**63) - 1)
POISON_STRINGS = ("x" * 300, "../../../../etc/passwd", "/etc/passwd", "a\x00b", "\u00e9" * 300, "..", "")
POISON_QUERY = ("nan", "NaN", "inf", "-Infinity", "1e308", "-1e308", "9" * 400, "x" * 300, "")


@dataclass
class FuzzStats:
    requests: int = 0
    statuses: Counter = field(default_factory=Counter)
    server_errors: list[str] = field(default_factory=list)
    """One line per 5xx: status, method, path, query and body excerpt (the first 50)."""
    undocumented: list[str] = field(default_factory=list)
    """Non-4xx statuses the route does not document (the first 50)."""
    unsendable: int = 0
    """Generated requests httpx would not send (a header with a control character, ...)."""
    dropped: list[str] = field(default_factory=list)
    """Requests the server answered with no response at all (connection reset or closed; the first 50)."""
    operations: int = 0

    @property
    def count_5xx(self) -> int:
        """Server errors, a request that got no response (counted as 599) included."""
        return sum(n for s, n in self.statuses.items() if s >= 500)

    def summary(self) -> str:
        classes = Counter(f"{s // 100}xx" for s in self.statuses.elements())
        return (f"{self.requests} requests over {self.operations} operations: {dict(sorted(classes.items()))}, "
                f"statuses {dict(sorted(self.statuses.items()))}; 5xx {self.count_5xx}; undocumented non-4xx "
                f"{len(self.undocumented)}; no response (599) {len(self.dropped)}; unsendable {self.unsendable}")


def poison(draw, value):
    """``value`` with some of its numbers and strings swapped for hostile ones (drawn, so shrinkable)."""
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int | float):
        return draw(st.sampled_from(POISON_NUMBERS)) if draw(st.integers(0, 3)) == 0 else value
    if isinstance(value, str):
        return draw(st.sampled_from(POISON_STRINGS)) if draw(st.integers(0, 5)) == 0 else value
    if isinstance(value, list):
        return [poison(draw, v) for v in value]
    if isinstance(value, dict):
        return {k: poison(draw, v) for k, v in value.items()}
    return value


def _documented(operation) -> set[int]:
    out = set()
    for code in (operation.definition.raw.get("responses") or {}):
        if str(code).isdigit():
            out.add(int(code))
    return out


def _excerpt(value, n: int = 300) -> str:
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def _strategy(operation, vid: str | None):
    fixed = {"path_parameters": {"vid": vid}} if vid and "{vid}" in operation.path else {}
    strategies = []
    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
        try:
            strategies.append(operation.as_strategy(mode, **fixed))
        except Exception:  # noqa: BLE001 - an operation with nothing to negate has no negative strategy
            pass
    return st.one_of(strategies)


def fuzz_operation(client: httpx.Client, operation, stats: FuzzStats, examples: int, seed: int,
                   headers: dict[str, str], vid: str | None = None) -> None:
    """``examples`` generated requests to one operation, each poisoned (``vid``: the vehicle id of every
    vehicle route, else generated); responses counted in ``stats``."""
    documented = _documented(operation)

    @hypothesis_seed(seed)
    @settings(max_examples=examples, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=_strategy(operation, vid), data=st.data())
    def one(case, data):
        body = None if case.body is NOT_SET else case.body
        has_body = body is not None or operation.method.upper() in ("POST", "PUT", "PATCH")
        if body is not None:
            body = poison(data.draw, body)
        query = {k: (data.draw(st.sampled_from(POISON_QUERY)) if data.draw(st.integers(0, 3)) == 0 else v)
                 for k, v in (case.query or {}).items()}
        kwargs = case.as_transport_kwargs(base_url=str(client.base_url).rstrip("/"))
        url = kwargs["url"]
        sent_headers = {k: str(v) for k, v in (case.headers or {}).items()}
        sent_headers.update(headers)
        content = None
        if has_body and body is not None:
            if isinstance(body, bytes | bytearray):  # negative mode: a body that is not JSON at all
                content = bytes(body)
            else:
                content = json.dumps(body, allow_nan=True, default=str).encode()
            sent_headers["Content-Type"] = "application/json"
        try:
            r = client.request(case.method, url, params=query, headers=sent_headers, content=content)
        except (httpx.LocalProtocolError, httpx.InvalidURL, UnicodeEncodeError, ValueError):
            stats.unsendable += 1
            return
        except httpx.TransportError as err:  # no response: as bad as a 500 for the client
            stats.requests += 1
            stats.statuses[599] += 1
            if len(stats.dropped) < 50:
                stats.dropped.append(f"{type(err).__name__} {case.method} {url} query={_excerpt(query, 200)} "
                                     f"body={_excerpt(body)}")
            return
        stats.requests += 1
        stats.statuses[r.status_code] += 1
        line = (f"{r.status_code} {case.method} {url} query={_excerpt(query, 200)} body={_excerpt(body)} -> "
                f"{r.text[:200]!r}")
        if r.status_code >= 500 and len(stats.server_errors) < 50:
            stats.server_errors.append(line)
        elif not 400 <= r.status_code < 500 and r.status_code not in documented and len(stats.undocumented) < 50:
            stats.undocumented.append(line)

    one()


def fuzz(base_url: str, token: str | None, seconds: float, examples: int = 10, seed: int = 1,
         stats: FuzzStats | None = None, vid: str | None = None) -> FuzzStats:
    """Rounds over every operation of the OpenAPI at ``base_url`` (``examples`` requests each per round, a new
    seed per round) until ``seconds`` have passed; the operator ``token`` in the header; ``vid`` fixes the
    vehicle of every vehicle route on odd rounds (even rounds generate ids, mostly unknown ones)."""
    stats = stats or FuzzStats()
    schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
    operations = [r.ok() for r in schema.get_all_operations()]
    stats.operations = len(operations)
    headers = {"X-Xwing-Console": "fuzz"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    end = time.monotonic() + seconds
    with httpx.Client(base_url=base_url, timeout=40.0) as client:
        round_no = 0
        while time.monotonic() < end:
            for op in operations:
                if time.monotonic() >= end:
                    break
                fuzz_operation(client, op, stats, examples, seed + 1000 * round_no + operations.index(op), headers,
                               vid if round_no % 2 else None)
            round_no += 1
    return stats
