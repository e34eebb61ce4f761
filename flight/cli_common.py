"""What every ``xwing`` command's entry shares: exit codes, the bad-input error, number lists and tables.

Each process and tool has its own entry module (flight/main.py, sim/main.py, gcs/main.py, gcs/router.py,
gcs/tools.py, sim/lab/cli.py); ``xwing/cli.py`` dispatches to them. This module is the lowest of them all, so
it lives in flight/ (which imports nothing of gcs/ or sim/) and imports only the standard library.

Exit codes: 0 success, 1 the question has no answer (e.g. no steady flight at that speed), 2 bad input.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

EXIT_OK, EXIT_NO_RESULT, EXIT_BAD_INPUT = 0, 1, 2
MAX_RANGE_POINTS = 4000


class UsageError(ValueError):
    """Bad command-line input: reported on stderr, exit code 2."""


def parse_range(text: str, name: str, lo: float, hi: float) -> list[float]:
    """'V' or 'START:STOP:STEP' (STOP included) -> values, each checked against [lo, hi]."""
    parts = text.split(":")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"{name}: '{text}' is not a number or START:STOP:STEP") from None
    if not all(math.isfinite(x) for x in nums):
        raise UsageError(f"{name}: '{text}' contains a non-finite number")
    if len(nums) == 1:
        values = nums
    elif len(nums) == 3:
        start, stop, step = nums
        if step <= 0:
            raise UsageError(f"{name}: step must be > 0 (got {step:g})")
        if stop < start:
            raise UsageError(f"{name}: stop {stop:g} is below start {start:g}")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_RANGE_POINTS:
            raise UsageError(f"{name}: {n} points, more than the limit {MAX_RANGE_POINTS}")
        values = [start + i * step for i in range(n)]
    else:
        raise UsageError(f"{name}: '{text}' must be V or START:STOP:STEP")
    for v in values:
        if not (lo <= v <= hi):
            raise UsageError(f"{name}: {v:g} is outside the limit [{lo:g}, {hi:g}]")
    return values


def floats(text: str, name: str, n: int | None = None) -> list[float]:
    """'A,B,C' (or ';'-separated) -> finite numbers, exactly ``n`` of them when given."""
    try:
        vals = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{name}: '{text}' must be comma-separated numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{name}: '{text}' contains a non-finite number")
    if n is not None and len(vals) != n:
        raise UsageError(f"{name}: expected {n} numbers (got {len(vals)})")
    return vals


def table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A right-aligned text table with a rule under the headers."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    out = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    out.append("  ".join("-" * w for w in widths))
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def airframe_arg(name: str):
    """The airframe a --airframe names (registered name or TOML path); a UsageError naming the known ones."""
    from flight.airframe import AirframeError, get_airframe

    try:
        return get_airframe(name)
    except AirframeError as err:
        raise UsageError(str(err)) from None


def home_default() -> Path:
    """$XWING_HOME, else ~/.xwing: tokens, keys, runs, logs."""
    return Path(os.environ.get("XWING_HOME", Path.home() / ".xwing"))


def home(arg: str | None) -> Path:
    return Path(arg) if arg else home_default()


RANGE_OPTIONS = ("--alpha", "--speed", "--heading", "--heading-sweep", "--geofence", "--geofence-polygon",
                 "--fence-z", "--yaw-deg", "--zmin", "--wind")


def glue_negative_values(argv: list[str]) -> list[str]:
    """Let '--alpha -180:180:5' through: argparse would take '-180:180:5' for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in RANGE_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and len(argv[i + 1]) > 1 \
                and (argv[i + 1][1].isdigit() or argv[i + 1][1] == "."):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out

