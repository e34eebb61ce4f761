"""The flight process's own log of the inner loop at full rate: nothing here depends on the ground link.

One file per flight (arm to disarm), ``<vehicle>-<YYYYmmdd-HHMMSS>.xwlog`` in the log directory: a JSON
header line (format, vehicle, airframe, controller, the field names and units), then one record of
``len(FIELDS)`` little-endian float64 per control tick. Fixed-size records need no framing, so a file cut
by a crash or a power loss is read to its last whole record. Buffered and flushed to the OS every
``FLUSH_PERIOD``; a record costs one ``struct.pack`` (~2 us) in the loop.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

FORMAT = "xwing-onboard-log"
VERSION = 1
FIELDS = (
    ("t", "s"), ("mode", "-"),
    ("px", "m"), ("py", "m"), ("pz", "m"), ("vx", "m/s"), ("vy", "m/s"), ("vz", "m/s"),
    ("qw", "-"), ("qx", "-"), ("qy", "-"), ("qz", "-"),
    ("gyro_x", "rad/s"), ("gyro_y", "rad/s"), ("gyro_z", "rad/s"),
    ("acc_x", "m/s^2"), ("acc_y", "m/s^2"), ("acc_z", "m/s^2"),
    ("omega_dot_f_x", "rad/s^2"), ("omega_dot_f_y", "rad/s^2"), ("omega_dot_f_z", "rad/s^2"),
    ("f_f1", "N"), ("f_f2", "N"), ("f_f3", "N"), ("f_f4", "N"),
    ("tau_f_x", "N m"), ("tau_f_y", "N m"), ("tau_f_z", "N m"),
    ("residual_x", "N m"), ("residual_y", "N m"), ("residual_z", "N m"),
    ("aero_ax", "m/s^2"), ("aero_ay", "m/s^2"), ("aero_az", "m/s^2"),
    ("thrust1", "N"), ("thrust2", "N"), ("thrust3", "N"), ("thrust4", "N"),
    ("cmd1", "-"), ("cmd2", "-"), ("cmd3", "-"), ("cmd4", "-"),
    ("ref_x", "m"), ("ref_y", "m"), ("ref_z", "m"), ("voltage", "V"),
)
"""Field names and units of one record, in order. ``t`` is the FC clock; ``mode`` the supervisor's index."""
RECORD = struct.Struct("<" + "d" * len(FIELDS))
FLUSH_PERIOD = 0.5


class OnboardLog:
    """Writes records while a flight is open; ``open`` on arm, ``close`` on disarm."""

    def __init__(self, directory: str | Path, vehicle: str, header: dict | None = None):
        self.dir = Path(directory)
        self.vehicle = vehicle
        self.header = header or {}
        self.path: Path | None = None
        self._fh = None
        self._last_flush = 0.0
        self.records = 0

    @property
    def is_open(self) -> bool:
        return self._fh is not None

    def open(self) -> Path:
        self.close()
        self.dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = self.dir / f"{self.vehicle}-{stamp}.xwlog"
        n = 1
        while path.exists():
            n += 1
            path = self.dir / f"{self.vehicle}-{stamp}.{n}.xwlog"
        self._fh = open(path, "wb", buffering=1 << 16)  # noqa: SIM115 - closed by close()
        head = {"format": FORMAT, "version": VERSION, "vehicle": self.vehicle, "started": time.time(),
                "fields": [f for f, _ in FIELDS], "units": [u for _, u in FIELDS], **self.header}
        self._fh.write(json.dumps(head).encode() + b"\n")
        self._fh.flush()
        self.path = path
        self.records = 0
        self._last_flush = time.monotonic()
        return path

    def write(self, values) -> None:
        """One record: ``len(FIELDS)`` floats."""
        fh = self._fh
        if fh is None:
            return
        fh.write(RECORD.pack(*values))
        self.records += 1
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_PERIOD:
            fh.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_onboard(path: str | Path):
    """(header dict, numpy structured array of the whole records) of an onboard log."""
    import numpy as np

    data = Path(path).read_bytes()
    nl = data.find(b"\n")
    if nl < 0 or not data.startswith(b"{"):
        raise ValueError(f"{path}: not an xwing onboard log")
    head = json.loads(data[:nl])
    if head.get("format") != FORMAT:
        raise ValueError(f"{path}: format '{head.get('format')}', expected '{FORMAT}'")
    fields = head["fields"]
    size = 8 * len(fields)
    body = data[nl + 1:]
    n = len(body) // size
    arr = np.frombuffer(body[: n * size], dtype=np.dtype([(f, "<f8") for f in fields]))
    return head, arr
