"""``xwing schema``: the JSON Schema of the messages on the Zenoh bus, and which topic carries which.

    xwing schema                 every message's schema, one JSON object keyed by name
    xwing schema State           one message's schema
    xwing schema --topics        each topic under xwing/<vehicle>/ with its Zenoh encoding

The same schemas as GET /api/schemas and the MCAP logs'. Every payload is JSON; its Zenoh encoding names its
model (``application/json;xwing.State``), so a plain Zenoh subscriber knows what it got (docs/gcs.md).
"""

from __future__ import annotations

import argparse
import json

from flight.cli_common import UsageError


def build_parser(command: str = "schema") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=f"xwing {command}", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:6]))
    ap.add_argument("name", nargs="?", help="one message model (State, Telemetry, Status, ...)")
    ap.add_argument("--topics", action="store_true", help="the topics and their encodings instead")
    ap.set_defaults(func=run)
    return ap


def run(ns: argparse.Namespace) -> int:
    from flight import schemas as S

    if ns.topics:
        if ns.name:
            raise UsageError("--topics takes no model name")
        rows = {t: S.ENCODING_PREFIX + m for t, m in S.TOPIC_SCHEMAS.items()}
        for t, (q, r) in S.QUERY_SCHEMAS.items():
            rows[t + "<verb>" if t.endswith("/") else t] = f"query {S.ENCODING_PREFIX}{q}, reply {S.ENCODING_PREFIX}{r}"
        width = max(map(len, rows))
        for topic, enc in rows.items():
            print(f"xwing/<vehicle>/{topic.ljust(width)}  {enc}")
        return 0
    all_schemas = S.json_schemas()
    if ns.name is None:
        print(json.dumps(all_schemas, indent=2))
        return 0
    if ns.name not in all_schemas:
        raise UsageError(f"unknown message '{ns.name[:40]}' (one of {', '.join(sorted(all_schemas))})")
    print(json.dumps(all_schemas[ns.name], indent=2))
    return 0
