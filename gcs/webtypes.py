"""TypeScript declarations of the console's wire messages, generated from their pydantic models.

The Python classes are the source (as viser does it): ``python -m gcs.webtypes`` writes ``web/types/wire.d.ts``
from the models below, and ``tsc -p web`` checks the console's JSDoc against it. ``--check`` exits 1 when the
committed file differs from what the models give now (CI, tests/gcs/test_console_types.py).

Three kinds of model, two JSON Schema modes:
- RECEIVED: what the console reads (the stream's messages, every REST answer's response model in
  gcs/api/models.py). The sender serialises every field, so every property is required (defaults included).
- SENT: request bodies the console builds. A field with a default may be left out, so it is optional.
- PARTIAL: received, but a field that does not apply is left out (the one error body of gcs/api/errors.py:
  its ``reason``, ``holder``, ...): written in SENT's mode, so such a field is optional.

The converter covers what pydantic emits for these models (objects, ``$ref``, ``const`` and ``enum``,
``anyOf``, arrays and ``prefixItems`` tuples, maps); anything else is an error here, not a silent ``any``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from pydantic import BaseModel
from pydantic.json_schema import GenerateJsonSchema, models_json_schema

from flight import schemas as S
from gcs import mission, server
from gcs.api import errors, models

OUT = Path(__file__).resolve().parent.parent / "web" / "types" / "wire.d.ts"
RECEIVED: tuple[type[BaseModel], ...] = (S.State, S.Telemetry, S.Status, S.Event, S.CommandReply,
                                          server.ConsoleLimits, *models.RECEIVED)
SENT: tuple[type[BaseModel], ...] = (S.SimControl, mission.PlanRequest, server.ReplayControl,
                                     server.ControlRequest, server.SourceRequest, server.ParamsRequest,
                                     server.HeartbeatRequest)
PARTIAL: tuple[type[BaseModel], ...] = (errors.ErrorBody,)
"""Received, but a field that does not apply is left out (the error body's extras): optional, like SENT's."""


class _WireSchema(GenerateJsonSchema):
    """Serialisation mode (RECEIVED) marks every field required: the sender dumps each message whole."""

    def field_is_required(self, field, total: bool) -> bool:
        return self.mode == "serialization" or super().field_is_required(field, total)


def wire_schemas() -> dict[str, dict]:
    """Every model (and every model they contain) by its TypeScript name: one JSON Schema ``$defs``."""
    inputs = [(m, "serialization") for m in RECEIVED] + [(m, "validation") for m in (*SENT, *PARTIAL)]
    _, top = models_json_schema(inputs, schema_generator=_WireSchema)
    return top["$defs"]


def ts_type(schema: dict) -> str:
    """The TypeScript type of a JSON Schema (as pydantic writes them)."""
    if "$ref" in schema:
        return schema["$ref"].rsplit("/", 1)[1]
    if "const" in schema:
        return json.dumps(schema["const"])
    if "enum" in schema:
        return " | ".join(json.dumps(v) for v in schema["enum"])
    if "anyOf" in schema or "oneOf" in schema:
        return " | ".join(dict.fromkeys(ts_type(s) for s in schema.get("anyOf") or schema["oneOf"]))
    kind = schema.get("type")
    if kind is None:
        return "unknown"
    if isinstance(kind, list):
        return " | ".join(ts_type({**schema, "type": k}) for k in kind)
    if kind in ("number", "integer"):
        return "number"
    if kind in ("string", "boolean", "null"):
        return kind
    if kind == "array":
        if "prefixItems" in schema:
            return "[" + ", ".join(ts_type(s) for s in schema["prefixItems"]) + "]"
        item = ts_type(schema["items"]) if "items" in schema else "unknown"
        return f"{item}[]" if re.fullmatch(r"\w+", item) else f"Array<{item}>"
    if kind == "object":
        if "properties" in schema:
            raise ValueError(f"an inline object with properties (make it a model): {sorted(schema['properties'])}")
        extra = schema.get("additionalProperties", True)
        return f"Record<string, {ts_type(extra) if isinstance(extra, dict) else 'unknown'}>"
    raise ValueError(f"no TypeScript type for JSON Schema type {kind!r}")


def _bounds(schema: dict) -> str:
    """A number's bounds: ``-30.0 <= x <= 30.0``, ``x >= 0``, ``x > 0.0`` (empty when it has none)."""
    lo = next(((schema[k], op) for k, op in (("minimum", "<="), ("exclusiveMinimum", "<")) if k in schema), None)
    hi = next(((schema[k], op) for k, op in (("maximum", "<="), ("exclusiveMaximum", "<")) if k in schema), None)
    if lo and hi:
        return f"{lo[0]} {lo[1]} x {hi[1]} {hi[0]}"
    if lo:
        return f"x {lo[1].replace('<', '>')} {lo[0]}"
    return f"x {hi[1]} {hi[0]}" if hi else ""


def _limits(schema: dict) -> list[str]:
    """What a value must satisfy beyond its type: bounds (of a tuple's items too), length, pattern."""
    out = [b] if (b := _bounds(schema)) else []
    items = [_bounds(s) for s in schema.get("prefixItems", ())]
    if any(items):
        out.append(f"each {items[0]}" if len(set(items)) == 1 else "items " + ", ".join(b or "any" for b in items))
    if "maxLength" in schema:
        out.append(f"at most {schema['maxLength']} characters")
    if "pattern" in schema:
        out.append(f"matches {schema['pattern']}")
    return out


def _doc(schema: dict, optional: bool) -> str:
    """A property's comment: its description, its limits, and its default when it may be left out."""
    parts = [schema["description"]] if schema.get("description") else []
    for s in [schema, *schema.get("anyOf", ())]:
        parts += _limits(s)
    if optional and "default" in schema:
        parts.append(f"default {json.dumps(schema['default'])}")
    return "; ".join(parts)


def _comment(text: str, indent: str = "") -> list[str]:
    text = " ".join(text.split()).replace("*/", "* /")
    return [f"{indent}/** {text} */"] if text else []


def declaration(name: str, schema: dict) -> list[str]:
    """``export interface Name {...}`` for an object model, ``export type Name = ...`` for anything else."""
    lines = _comment(schema.get("description", ""))
    if schema.get("type") != "object" or "properties" not in schema:
        return [*lines, f"export type {name} = {ts_type(schema)};"]
    lines.append(f"export interface {name} {{")
    required = set(schema.get("required", ()))
    for prop, sub in schema["properties"].items():
        optional = prop not in required
        lines += _comment(_doc(sub, optional), "  ")
        lines.append(f"  {prop}{'?' if optional else ''}: {ts_type(sub)};")
    lines.append("}")
    return lines


def render() -> str:
    """The whole of wire.d.ts: every model, in the order RECEIVED, SENT, then the models they contain."""
    defs = wire_schemas()
    first = [m.__name__ for m in (*RECEIVED, *SENT, *PARTIAL)]
    names = [n for n in first if n in defs] + sorted(n for n in defs if n not in first)
    if len(names) != len(defs) or len(names) < len(first):
        raise ValueError(f"a model is named twice or renamed by pydantic: {sorted(defs)}")
    out = ["// Generated by `python -m gcs.webtypes` from the pydantic models (flight/schemas.py, gcs/mission.py,",
           "// gcs/server.py, gcs/api/models.py, gcs/api/errors.py); do not edit. The console's JSDoc imports these:",
           "// tsc -p web checks it against them.",
           "// RECEIVED (every field present): " + ", ".join(m.__name__ for m in RECEIVED) + ".",
           "// SENT (fields with a default may be left out): " + ", ".join(m.__name__ for m in SENT) + ".",
           "// PARTIAL (received; a field that does not apply is left out): "
           + ", ".join(m.__name__ for m in PARTIAL) + ".", ""]
    for name in names:
        out += declaration(name, defs[name]) + [""]
    return "\n".join(out[:-1]) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.webtypes", description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the committed file is stale; write nothing")
    p.add_argument("--out", type=Path, default=OUT, help=f"where to write (default {OUT})")
    args = p.parse_args(argv)
    text = render()
    if args.check:
        have = args.out.read_text() if args.out.exists() else None
        if have != text:
            why = "missing" if have is None else "stale: it differs from what the pydantic models give now"
            print(f"{args.out} is {why}; run `python -m gcs.webtypes` and commit it", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date ({text.count('export ')} declarations)")
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out} ({text.count('export ')} declarations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
