"""Image files in and out, through OpenCV (opencv-python-headless): every format it reads, RGB out.

Arrays follow the project's convention: colour images are ``(H, W, 3)`` uint8 in **RGB** order (OpenCV
itself works in BGR; the conversion happens here and nowhere else), row ``y`` then column ``x``.

Reading (:func:`read_rgb`) accepts whatever OpenCV decodes (PNG of any bit depth and filter type,
JPEG, BMP, TIFF, WebP, PNM, ...) and converts it to RGB uint8:

- RGBA / grey + alpha: the alpha channel is dropped (a logged warning: transparent pixels show the
  colour stored under them);
- greyscale: expanded to three equal channels (logged at info: nothing is lost);
- 16-bit: scaled to 8-bit by ``round(v / 257)`` (65535 -> 255, and an 8-bit image stored as 16-bit
  by ``v * 257`` comes back exactly; a logged warning, since precision is lost);
- floating point (TIFF): values in ``[0, 1]`` are scaled by 255, anything else is refused.

A file that cannot be used raises :class:`ImageReadError` (a ValueError) naming the file and why:
missing, a directory, empty, not an image, truncated or corrupt. OpenCV's own decoders print on
stderr (libpng writes ``libpng error: IDAT: CRC error`` straight to file descriptor 2) and, for a
truncated JPEG, return a half-grey picture without complaint; so :func:`decode_unchanged` checks the
container's end marker itself, silences OpenCV's logger, and captures descriptor 2 while a decoder
runs, turning what libpng said into the error's reason.

:func:`read_unchanged` gives the stored array as it is (for the simulator's 16-bit depth and
segmentation PNGs); :func:`write` writes PNG (8-bit RGB, 8-bit grey, 16-bit grey) or JPEG (8-bit)
by the file's extension; :func:`encode` gives the bytes (for recordings).

>>> import numpy as np
>>> rgb = np.zeros((4, 6, 3), np.uint8); rgb[1, 2] = (255, 0, 0)
>>> back = decode_rgb(encode(rgb, ".png"))
>>> back.shape, back[1, 2].tolist()
((4, 6, 3), [255, 0, 0])
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

# OpenCV's decoders log "can't read data" style warnings to stderr on bad input; our errors say it.
cv2.setLogLevel(0)  # LOG_LEVEL_SILENT

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
WRITE_FORMATS = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}
JPEG_QUALITY = 95  # OpenCV's default; visually lossless for renders (tests measure the trace shift)


class ImageReadError(ValueError):
    """An image file (or buffer) that cannot be used; ``str()`` is ``"<name>: <reason>"``."""

    def __init__(self, name: str | Path, reason: str) -> None:
        self.name = str(name)
        self.reason = reason
        super().__init__(f"{self.name}: {reason}")


def _read_bytes(path: str | Path) -> bytes:
    p = Path(path)
    if not p.exists():
        raise ImageReadError(p, "no such file")
    if p.is_dir():
        raise ImageReadError(p, "is a directory, not an image file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImageReadError(p, f"cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise ImageReadError(p, "empty file (0 bytes)")
    return data


def _jpeg_scan_start(data: bytes) -> int | None:
    """Offset of the first start-of-scan (SOS) marker of the main image, found by walking the
    length-prefixed header segments (so an EXIF thumbnail's own markers inside APP1 are skipped);
    None when the header itself is cut short or malformed."""
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
            continue
        if marker == 0xDA:
            return pos
        pos += 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
    return None


def _truncation(data: bytes) -> str | None:
    """Why ``data`` looks cut short, or None.

    PNG: the IEND chunk (zero length, then ``IEND``) must be there; libpng reports a cut file too,
    but only on stderr. JPEG: an end-of-image marker must follow the main image's first scan;
    libjpeg fills a cut JPEG with grey and OpenCV returns it without complaint, so this check is the
    only one. (Data after the end marker, such as the video of a "motion photo", is allowed.) No
    library here answers "is this file complete", hence these few lines."""
    if data.startswith(PNG_MAGIC) and b"\x00\x00\x00\x00IEND" not in data:
        return "truncated PNG (no IEND chunk)"
    if data.startswith(JPEG_MAGIC):
        sos = _jpeg_scan_start(data)
        if sos is None:
            return "truncated JPEG (the header ends before the image data)"
        if data.find(b"\xff\xd9", sos) < 0:
            return "truncated JPEG (no end-of-image marker after the image data)"
    return None


_stderr_lock = threading.Lock()


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Capture what C libraries write to file descriptor 2 (libpng prints its errors there, which a
    Python ``sys.stderr`` swap cannot catch); the text lands in the yielded list on exit. Held under a
    lock so two decoding threads do not swap descriptors under each other; another thread's stderr
    output in those few milliseconds would be captured too, so it is passed on to the log."""
    out: list[str] = []
    with _stderr_lock, tempfile.TemporaryFile() as tmp:
        try:
            saved = os.dup(2)
        except OSError:  # no descriptor 2 (a daemon with stderr closed): nothing to capture
            yield out
            return
        try:
            os.dup2(tmp.fileno(), 2)
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace").strip())


def decode_unchanged(data: bytes, name: str | Path = "<bytes>") -> np.ndarray:
    """The array stored in encoded image ``data`` (OpenCV channel order: BGR/BGRA; any depth).

    JPEG is decoded with its EXIF orientation applied (a phone photo comes upright); other formats
    are decoded unchanged (alpha and 16-bit kept). Raises :class:`ImageReadError`."""
    if not data:
        raise ImageReadError(name, "empty (0 bytes)")
    why = _truncation(data)
    if why:
        raise ImageReadError(name, why)
    buf = np.frombuffer(data, dtype=np.uint8)
    # IMREAD_UNCHANGED ignores EXIF orientation; JPEG has no alpha, so ANYCOLOR|ANYDEPTH loses nothing.
    flags = cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH if data.startswith(JPEG_MAGIC) else cv2.IMREAD_UNCHANGED
    error = None
    with _captured_stderr() as said:
        try:
            img = cv2.imdecode(buf, flags)
        except cv2.error as exc:
            img, error = None, str(exc).strip().splitlines()[-1]
    told = said[0] if said else ""
    if img is None or img.size == 0:
        detail = error or (told.splitlines()[-1].replace("libpng error: ", "") if told else "")
        if data.startswith((PNG_MAGIC, JPEG_MAGIC)):
            kind = "PNG" if data.startswith(PNG_MAGIC) else "JPEG"
            raise ImageReadError(name, f"corrupt {kind}" + (f" ({detail})" if detail else ""))
        raise ImageReadError(name, f"not an image OpenCV can read (the file starts with {data[:8]!r})")
    if told:
        log.info("%s: the decoder said: %s", name, told)
    return img


def read_unchanged(path: str | Path) -> np.ndarray:
    """The array stored in an image file, as stored (grey ``(H, W)``, colour in RGB/RGBA order, any
    bit depth): the simulator's 16-bit depth and segmentation PNGs come back as uint16."""
    img = decode_unchanged(_read_bytes(path), path)
    return _to_rgb_order(img)


def _to_rgb_order(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(img[:, :, ::-1])
    if img.ndim == 3 and img.shape[2] == 4:
        return np.ascontiguousarray(img[:, :, [2, 1, 0, 3]])
    return img


def as_rgb8(img: np.ndarray, name: str | Path = "<image>") -> np.ndarray:
    """``img`` (grey, grey + alpha, RGB or RGBA, in RGB order; uint8, uint16 or float) as (H, W, 3)
    uint8 RGB, logging each conversion. Raises :class:`ImageReadError` for what cannot be shown."""
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (2, 3, 4)):
        raise ImageReadError(name, f"unsupported image layout: shape {img.shape}")
    if img.ndim == 3 and img.shape[2] in (2, 4):
        log.warning(
            "%s: %s image, alpha channel dropped", name, "RGBA" if img.shape[2] == 4 else "grey+alpha"
        )
        img = img[:, :, :-1] if img.shape[2] == 4 else img[:, :, 0]
    if img.dtype == np.uint16:
        log.warning("%s: 16-bit image scaled to 8-bit (round(v / 257))", name)
        img = np.rint(img.astype(np.float32) / 257.0).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
            raise ImageReadError(name, f"floating-point pixels outside [0, 1] ({img.dtype})")
        log.warning("%s: floating-point image scaled from [0, 1] to 8-bit", name)
        img = np.rint(img * 255.0).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageReadError(name, f"unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        log.info("%s: greyscale image expanded to RGB", name)
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img)


def decode_rgb(data: bytes, name: str | Path = "<bytes>") -> np.ndarray:
    """(H, W, 3) uint8 RGB of encoded image ``data`` (see :func:`as_rgb8` for the conversions)."""
    return as_rgb8(_to_rgb_order(decode_unchanged(data, name)), name)


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of the image file at ``path``; raises :class:`ImageReadError`
    (a ValueError naming the file and why) for a missing, empty, unreadable or truncated file."""
    return decode_rgb(_read_bytes(path), path)


def _to_bgr_order(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[:, :, ::-1]) if img.ndim == 3 else img


def _check_writable(img: np.ndarray, ext: str) -> None:
    ok_png = (img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8) or (
        img.ndim == 2 and img.dtype in (np.uint8, np.uint16)
    )
    ok_jpeg = img.dtype == np.uint8 and (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3))
    if not (ok_png if ext == ".png" else ok_jpeg):
        kinds = "(H, W, 3) uint8, (H, W) uint8 or (H, W) uint16" if ext == ".png" else "uint8 RGB or grey"
        raise ValueError(f"cannot write shape {img.shape} {img.dtype} as {ext[1:].upper()}: expected {kinds}")
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"cannot write an empty image (shape {img.shape})")


def write_format(path_or_ext: str | Path) -> str:
    """``".png"`` or ``".jpg"``: the format :func:`write` uses for a file name (or an extension such as
    ``".JPEG"``); ValueError for any other, so a command can refuse a bad output name up front."""
    text = str(path_or_ext)
    ext = text.lower() if text.startswith(".") and "/" not in text else Path(text).suffix.lower()
    if ext not in WRITE_FORMATS:
        raise ValueError(
            f"{text}: cannot write {ext or 'files without an extension'}: use .png, .jpg or .jpeg"
        )
    return WRITE_FORMATS[ext]


def encode(image: np.ndarray, ext: str = ".png", jpeg_quality: int = JPEG_QUALITY) -> bytes:
    """``image`` ((H, W, 3) uint8 RGB, (H, W) uint8 grey, or (H, W) uint16 grey for PNG only) encoded
    as ``ext`` (``.png``, ``.jpg``/``.jpeg``). Raises ValueError for an image the format cannot hold."""
    fmt = write_format(ext)
    img = np.asarray(image)
    _check_writable(img, fmt)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == ".jpg" else []
    ok, buf = cv2.imencode(fmt, _to_bgr_order(img), params)
    if not ok:  # pragma: no cover - imencode fails only on inputs _check_writable refuses
        raise ValueError(f"OpenCV could not encode shape {img.shape} {img.dtype} as {fmt}")
    return buf.tobytes()


def write(path: str | Path, image: np.ndarray, jpeg_quality: int = JPEG_QUALITY) -> Path:
    """Write ``image`` to ``path`` as PNG or JPEG by its extension (see :func:`encode`); returns the
    path. The image is checked and encoded before the file is opened, so bad input writes nothing."""
    p = Path(path)
    write_format(p)
    data = encode(image, p.suffix, jpeg_quality)
    p.write_bytes(data)
    return p
