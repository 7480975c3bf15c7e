"""A tiny PNG codec (zlib only): 8-bit RGB, 8-bit grey and 16-bit grey, no interlacing.

Enough for the simulator's datasets and pictures without an imaging dependency. :func:`read` only
reads what :func:`write` writes (and other non-interlaced files with filter type 0 rows).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def encode(image: np.ndarray, level: int = 6) -> bytes:
    """PNG bytes of an (H, W, 3) uint8, (H, W) uint8 or (H, W) uint16 array."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8:
        colour, depth = 2, 8
    elif img.ndim == 2 and img.dtype == np.uint8:
        colour, depth = 0, 8
    elif img.ndim == 2 and img.dtype == np.uint16:
        colour, depth = 0, 16
        img = img.astype(">u2")
    else:
        raise ValueError(f"unsupported image: shape {img.shape}, dtype {img.dtype}")
    h, w = img.shape[:2]
    if h == 0 or w == 0:
        raise ValueError("empty image")
    rows = img.reshape(h, -1).view(np.uint8)
    raw = np.hstack([np.zeros((h, 1), dtype=np.uint8), rows]).tobytes()
    header = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, level))
        + _chunk(b"IEND", b"")
    )


def write(path: str | Path, image: np.ndarray) -> None:
    Path(path).write_bytes(encode(image))


def decode(data: bytes) -> np.ndarray:
    """Array of a PNG written by :func:`encode` (filter type 0 rows)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    if header is None:
        raise ValueError("PNG without IHDR")
    w, h, depth, colour, _c, _f, interlace = header
    channels = {0: 1, 2: 3}.get(colour)
    if channels is None or interlace or depth not in (8, 16):
        raise ValueError("unsupported PNG variant")
    bpp = channels * depth // 8
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + w * bpp)
    if np.any(raw[:, 0] != 0):
        raise ValueError("only filter type 0 is supported")
    pix = raw[:, 1:]
    if depth == 16:
        arr = pix.copy().view(">u2").astype(np.uint16).reshape(h, w)
    else:
        arr = pix.reshape(h, w, channels) if channels == 3 else pix.reshape(h, w)
    return np.ascontiguousarray(arr)


def read(path: str | Path) -> np.ndarray:
    return decode(Path(path).read_bytes())
