"""Cable mask from an RGB image: colour distance from a local background estimate.

The background (table) is estimated as the per-block median colour on a coarse grid, so uneven
lighting and a textured table are absorbed; a pixel is cable when its colour is at least
``threshold`` 8-bit levels (Euclidean, RGB) away from the background there.
"""

from __future__ import annotations

import cv2
import numpy as np

_FOUR_NEIGHBOURS = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], np.uint8)


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` as an (H, W, 3) uint8 array, or ValueError saying what is wrong."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"expected uint8 RGB, got {rgb.dtype}")
    if rgb.shape[0] < 16 or rgb.shape[1] < 16:
        raise ValueError(f"image too small: {rgb.shape[1]} x {rgb.shape[0]}")
    return rgb


def _block_medians(rgb: np.ndarray, block: int) -> tuple[np.ndarray, int, int]:
    """(gh, gw, 3) per-block median colours (blocks mostly covered by cable replaced by the global
    median) and the block height and width."""
    h, w = rgb.shape[:2]
    gh, gw = max(1, h // block), max(1, w // block)
    bh, bw = h // gh, w // gw
    # Every 4th pixel of each block is plenty for a median, and 16x cheaper.
    blocks = rgb[: gh * bh, : gw * bw].reshape(gh, bh, gw, bw, 3)[:, ::4, :, ::4].astype(np.float32)
    med = np.median(blocks.transpose(0, 2, 1, 3, 4).reshape(gh, gw, -1, 3), axis=2)
    glob = np.median(med.reshape(-1, 3), axis=0)
    # A block mostly covered by cable has a median far from its neighbours: use the global value.
    far = np.linalg.norm(med - glob, axis=-1) > 40
    med[far] = glob
    return med.astype(np.float32), bh, bw


def _upsample(med: np.ndarray, bh: int, bw: int, h: int, w: int, q: int = 1) -> np.ndarray:
    """Bilinear upsampling of block values to every ``q``-th pixel centre of an (h, w) image.

    Separable and in float32, edges repeated. Not :func:`ltodo.image_ops.bilinear` (float64, one
    pass) nor ``cv2.resize(..., INTER_LINEAR)``: both give the same background to within one
    float32 step (up to 1.5e-5, in 14 % of the values of a simulator frame), and this background
    reaches the endpoint network unrounded (``endpoint_model.features_np``), whose detections
    start the traces the benchmarks were measured with."""
    gh, gw = med.shape[:2]
    hq, wq = -(-h // q), -(-w // q)
    ys = np.clip((np.arange(hq) * q + (q - 1) / 2 + 0.5) / bh - 0.5, 0, gh - 1)
    xs = np.clip((np.arange(wq) * q + (q - 1) / 2 + 0.5) / bw - 0.5, 0, gw - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, gh - 1), np.minimum(x0 + 1, gw - 1)
    fy = (ys - y0).astype(np.float32)[:, None, None]
    fx = (xs - x0).astype(np.float32)[None, :, None]
    rows = med[:, x0] * (1 - fx) + med[:, x1] * fx  # (gh, W/q, 3): separable bilinear upsampling
    return rows[y0] * (1 - fy) + rows[y1] * fy


def background(rgb: np.ndarray, block: int = 48) -> np.ndarray:
    """(H, W, 3) float estimate of the table colour: per-block medians, bilinearly upsampled."""
    rgb = check_rgb(rgb)
    h, w = rgb.shape[:2]
    med, bh, bw = _block_medians(rgb, block)
    return _upsample(med, bh, bw, h, w)


def colour_distance(rgb: np.ndarray, block: int = 48) -> np.ndarray:
    """(H, W) float32: Euclidean RGB distance (8-bit levels) of each pixel from the local background.

    The background varies over a block (48 px), so it is upsampled to every 4th pixel and repeated,
    rounded to whole levels, and the distance is taken in int16 channel by channel: five times
    faster than float arithmetic at full resolution (numpy's reductions over a last axis of 3 are
    slow), and within a level of it."""
    rgb = check_rgb(rgb)
    h, w = rgb.shape[:2]
    med, bh, bw = _block_medians(rgb, block)
    q = 4
    small = np.rint(_upsample(med, bh, bw, h, w, q)).astype(np.int16)
    bg = np.repeat(np.repeat(small, q, 0), q, 1)[:h, :w]
    d = rgb.astype(np.int16) - bg
    sq = np.zeros((h, w), np.float32)
    for c in range(3):
        dc = d[..., c].astype(np.float32)
        sq += dc * dc
    return np.sqrt(sq)


def cable_mask(rgb: np.ndarray, threshold: float = 45.0, dist: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: pixels whose colour differs from the local background by ``threshold`` levels.

    ``dist``: a precomputed :func:`colour_distance` of ``rgb`` (the learned tracer shares it)."""
    dist = colour_distance(rgb) if dist is None else dist
    m = dist > threshold
    # Close pin-holes (shading, bands): a pixel with 3+ of its 4 neighbours on is on (the count
    # is exact in uint8; beyond the border counts as off).
    n = cv2.filter2D(m.view(np.uint8), -1, _FOUR_NEIGHBOURS, borderType=cv2.BORDER_CONSTANT)
    return m | (n >= 3)


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32: ``rgb / (r + g + b)``, unchanged by shading (brightness) of a cable."""
    f = check_rgb(rgb).astype(np.float32) + 1.0
    return f / (f[..., 0] + f[..., 1] + f[..., 2])[..., None]


def colour_match(
    chroma: np.ndarray, mask: np.ndarray, at: np.ndarray, radius: float, scale: float = 0.04
) -> np.ndarray:
    """(H, W) float32 in [0, 1]: how close each pixel's chromaticity is to that of the cable at ``at``.

    The cable's colour is the median chromaticity of the mask pixels within ``radius`` of ``at``;
    similarity is ``exp(-(d / scale)^2)`` of the chromaticity distance ``d``. Tracers use it to
    prefer their own cable where cables of other colours cross or run alongside it."""
    h, w = mask.shape
    r = int(np.ceil(radius))
    x, y = int(round(at[0])), int(round(at[1]))
    ya, yb, xa, xb = max(0, y - r), min(h, y + r + 1), max(0, x - r), min(w, x + r + 1)
    sel = mask[ya:yb, xa:xb] > 0.5
    if not sel.any():
        return np.ones((h, w), np.float32)
    ref = np.median(chroma[ya:yb, xa:xb][sel], axis=0)
    d2 = ((chroma - ref) ** 2).sum(-1)
    return np.exp(-d2 / (scale * scale)).astype(np.float32)


class ColourMatch:
    """:func:`colour_match` evaluated only at the pixels asked for (``match[rows, cols]``).

    A tracer looks at a few thousand pixels per trace; computing the chromaticity and the match of
    the whole 1032 x 772 image (twice, for the initialiser and the tracer) cost more than that.
    ``refs`` (K, 3) are the cable's colours (a banded cable has more than one); a pixel's match is
    the best over them. None (no cable at the reference point) matches everything, like
    :func:`colour_match`."""

    def __init__(self, rgb: np.ndarray, refs: np.ndarray | None, scale: float = 0.04) -> None:
        self.rgb = check_rgb(rgb)
        self.refs = None if refs is None else np.asarray(refs, dtype=np.float32).reshape(-1, 3)
        self.scale = scale
        self.shape = self.rgb.shape[:2]

    def __getitem__(self, index) -> np.ndarray:
        px = self.rgb[index]
        if self.refs is None:
            return np.ones(px.shape[:-1], np.float32)
        return self._match(_chroma(px))

    def _match(self, chroma: np.ndarray) -> np.ndarray:
        d2 = ((chroma[..., None, :] - self.refs) ** 2).sum(-1).min(-1)
        return np.exp(-d2 / (self.scale * self.scale)).astype(np.float32)

    def along(self, path: np.ndarray, mask: np.ndarray, max_colours: int = 3) -> ColourMatch:
        """This match with the other colours of the cable under ``path`` (its first stretch, traced
        already) added, up to ``max_colours`` in all: bands of a second colour are then its own."""
        if self.refs is None or len(path) < 2:
            return self
        pts = np.asarray(path, dtype=np.float64)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        at = np.arange(0.0, s[-1] + 1e-9, 2.0)  # every 2 px along the path
        dense = np.stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])], 1)
        h, w = self.shape
        xi = np.clip(np.rint(dense[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.rint(dense[:, 1]).astype(int), 0, h - 1)
        on = np.asarray(mask)[yi, xi] > 0.5
        chroma = _chroma(self.rgb[yi[on], xi[on]])
        refs = list(self.refs)
        while len(refs) < max_colours and len(chroma):
            m = ColourMatch(self.rgb, np.array(refs), self.scale)._match(chroma)
            rest = chroma[m < 0.3]
            if len(rest) < max(4, 0.15 * len(chroma)):  # a few odd pixels are shading, not a band
                break
            refs.append(np.median(rest, axis=0))
            chroma = rest
        return ColourMatch(self.rgb, np.array(refs), self.scale)


def _chroma(px: np.ndarray) -> np.ndarray:
    f = px.astype(np.float32) + 1.0
    return f / (f[..., 0] + f[..., 1] + f[..., 2])[..., None]


def colour_match_at(
    rgb: np.ndarray, mask: np.ndarray, at: np.ndarray, radius: float, scale: float = 0.04
) -> ColourMatch:
    """A lazy :func:`colour_match` of the cable at ``at`` (same reference colour, same values)."""
    rgb = check_rgb(rgb)
    h, w = mask.shape
    r = int(np.ceil(radius))
    x, y = int(round(at[0])), int(round(at[1]))
    ya, yb, xa, xb = max(0, y - r), min(h, y + r + 1), max(0, x - r), min(w, x + r + 1)
    sel = np.asarray(mask[ya:yb, xa:xb]) > 0.5
    if not sel.any():
        return ColourMatch(rgb, None, scale)
    ref = np.median(_chroma(rgb[ya:yb, xa:xb])[sel], axis=0)
    return ColourMatch(rgb, ref, scale)
