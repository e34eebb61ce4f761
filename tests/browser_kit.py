"""What the browser tests share: Debian's chromium with software WebGL, and a small PNG decoder for pixel checks
of its screenshots (numpy only: no imaging library needed to read what the browser drew)."""

from __future__ import annotations

import struct
import zlib

import numpy as np

CHROMIUM = "/usr/bin/chromium"
# Software WebGL (SwiftShader through ANGLE): the viser view renders without a GPU or a sandboxed display.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


# ---- a small PNG decoder (8-bit RGB/RGBA, what Chromium's screenshots are) ----------------------------------
def _paeth_row(line: bytearray, prev: bytes, bpp: int) -> None:
    for i in range(len(line)):
        a = line[i - bpp] if i >= bpp else 0
        b = prev[i]
        c = prev[i - bpp] if i >= bpp else 0
        p = a + b - c
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
        line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 0xFF


def decode_png(png: bytes) -> np.ndarray:
    """Pixels of a PNG as an (h, w, 3) uint8 array."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat = 8, []
    while pos < len(png):
        (n,) = struct.unpack(">I", png[pos:pos + 4])
        kind, data = png[pos + 4:pos + 8], png[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", data)
            assert depth == 8 and ctype in (2, 6) and interlace == 0, (depth, ctype, interlace)
        elif kind == b"IDAT":
            idat.append(data)
        elif kind == b"IEND":
            break
    bpp = 3 if ctype == 2 else 4
    stride = w * bpp
    raw = zlib.decompress(b"".join(idat))
    out = np.zeros((h, stride), np.uint8)
    prev = bytes(stride)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        if f == 1:  # sub: a running sum per channel
            row = np.frombuffer(bytes(line), np.uint8).reshape(w, bpp).astype(np.int64)
            line = bytearray((np.cumsum(row, axis=0) & 0xFF).astype(np.uint8).tobytes())
        elif f == 2:
            line = bytearray(((np.frombuffer(bytes(line), np.uint8).astype(np.int64)
                               + np.frombuffer(prev, np.uint8)) & 0xFF).astype(np.uint8).tobytes())
        elif f == 3:
            for i in range(stride):
                a = line[i - bpp] if i >= bpp else 0
                line[i] = (line[i] + ((a + prev[i]) >> 1)) & 0xFF
        elif f == 4:
            _paeth_row(line, prev, bpp)
        else:
            assert f == 0, f"PNG filter {f}"
        out[y] = np.frombuffer(bytes(line), np.uint8)
        prev = bytes(line)
    return out.reshape(h, w, bpp)[:, :, :3]


def distinct_colours(px: np.ndarray) -> int:
    flat = px.reshape(-1, 3).astype(np.uint32)
    return len(np.unique((flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]))
