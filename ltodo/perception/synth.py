"""Procedural renderer of tangled cables with exact ground truth (pure numpy, seeded).

Each cable is a smooth random curve (curvature is a smoothed random process, with inserted loops,
tight tangles, near-parallel runs along another cable, and a soft pull back into the image),
drawn as a shaded tube of random width and colour. Every centreline point has a height; pixels are
z-buffered by that height plus the tube profile, so over/under at crossings is exact. Backgrounds
are textured, lit unevenly, and the image is blurred and noised. Distractors (blobs, plugs at
cable ends) are drawn too.

Example (run by the test command, as every docstring example is):

>>> from ltodo.perception.synth import SynthParams, render
>>> sample = render(7, SynthParams(width=516, height=386))
>>> sample.rgb.shape, sample.rgb.dtype.name
((386, 516, 3), 'uint8')
>>> line = sample.cables[0].pixels  # ordered centreline (N, 2), x right, y down, 2 px apart
>>> line.shape[1], round(float(np.median(np.linalg.norm(np.diff(line, axis=0), axis=1))), 6)
(2, 2.0)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ltodo.image_ops import bilinear

STEP = 2.0  # px between centreline points


@dataclass(frozen=True)
class SynthParams:
    """Ranges of the random scene. Lengths in pixels of the output image."""

    width: int = 1032
    height: int = 772
    cables: tuple[int, int] = (1, 4)  # inclusive range of cable count
    cable_width: tuple[float, float] = (7.0, 16.0)  # tube diameter, px
    length: tuple[float, float] = (700.0, 2400.0)  # cable length, px
    loops: tuple[int, int] = (0, 3)  # loops inserted per cable
    p_parallel: float = 0.35  # chance that a cable runs alongside an earlier one for a while
    p_tangle: float = 0.5  # chance of a tight knot-like tangle per cable
    distractors: tuple[int, int] = (0, 4)
    p_plug: float = 0.3  # chance of a dark plug on a cable's first end
    blur: tuple[float, float] = (0.0, 1.5)  # box-blur radius, px
    noise: tuple[float, float] = (1.0, 8.0)  # Gaussian noise sigma, 8-bit levels
    margin: float = 25.0  # curves are steered to stay this far inside the image


@dataclass
class SynthCable:
    """One rendered cable: ordered centreline, per-point height and its look."""

    pixels: np.ndarray  # (N, 2) float, x right, y down
    heights: np.ndarray  # (N,) arbitrary units, larger is on top
    width: float  # px
    colour: tuple[float, float, float]  # RGB in 0..1

    @property
    def endpoints(self) -> np.ndarray:
        """(2, 2): the first and last centreline pixel."""
        return self.pixels[[0, -1]].copy()


@dataclass
class SynthCrossing:
    """Two centreline segments crossing in the image; ``over`` is the higher one."""

    pixel: np.ndarray
    over_cable: int
    over_segment: int
    under_cable: int
    under_segment: int


@dataclass
class SynthSample:
    """An RGB image and its ground truth."""

    rgb: np.ndarray  # (H, W, 3) uint8
    cables: list[SynthCable]
    crossings: list[SynthCrossing] = field(default_factory=list)
    seed: int = 0

    @property
    def endpoints(self) -> np.ndarray:
        """(2 * cables, 2): both ends of every cable, in cable order."""
        return np.concatenate([c.endpoints for c in self.cables]) if self.cables else np.zeros((0, 2))


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1:
        return x
    kern = np.ones(k) / k
    pad = np.pad(x, (k, k), mode="edge")
    return np.convolve(pad, kern, mode="same")[k:-k]


def _curve(
    rng: np.random.Generator,
    p: SynthParams,
    start: np.ndarray,
    heading: float,
    n: int,
    follow: np.ndarray | None,
) -> np.ndarray:
    """Centreline points, STEP apart, of a smooth random curve."""
    curv = _smooth(rng.normal(0.0, 0.06, n), int(rng.integers(8, 40)))  # rad per step
    curv += rng.normal(0.0, 0.004)
    for _ in range(int(rng.integers(p.loops[0], p.loops[1] + 1))):  # loops: +-2pi over a short run
        r = rng.uniform(10.0, 45.0)
        m = int(2 * np.pi * r / STEP)
        i = int(rng.integers(0, max(1, n - m)))
        curv[i : i + m] = np.sign(rng.normal()) * STEP / r
    if rng.random() < p.p_tangle:  # tangle: a few alternating tight turns close together
        i = int(rng.integers(0, max(1, n - 200)))
        for _ in range(int(rng.integers(2, 5))):
            r = rng.uniform(12.0, 35.0)
            m = int(rng.uniform(1.0, 1.8) * np.pi * r / STEP)
            curv[i : i + m] = np.sign(rng.normal()) * STEP / r
            i += m + int(rng.integers(0, 15))
    pts = np.empty((n, 2))
    pos, h = start.astype(np.float64).copy(), heading
    centre = np.array([p.width / 2, p.height / 2])
    run = int(rng.integers(80, 300)) if follow is not None else 0
    for k in range(n):
        if k < run and k < len(follow) - 1:  # near-parallel run: copy the other cable's heading
            d = follow[k + 1] - follow[k]
            h = float(np.arctan2(d[1], d[0]))
        else:
            h += curv[k]
            x, y = pos
            if x < p.margin or y < p.margin or x > p.width - p.margin or y > p.height - p.margin:
                to_c = centre - pos
                want = np.arctan2(to_c[1], to_c[0])
                h += 0.15 * np.angle(np.exp(1j * (want - h)))
        pos = pos + STEP * np.array([np.cos(h), np.sin(h)])
        pts[k] = pos
    return pts


def _tube(canvas: np.ndarray, zbuf: np.ndarray, cable: SynthCable, rng: np.random.Generator) -> None:
    """Z-buffered, shaded tube along ``cable`` into ``canvas`` (H, W, 3 float) in place."""
    h_img, w_img = zbuf.shape
    r = cable.width / 2.0
    ri = int(np.ceil(r)) + 1
    oy, ox = np.mgrid[-ri : ri + 1, -ri : ri + 1].astype(np.float64)
    col = np.asarray(cable.colour)
    light = np.array([-0.4, -0.5, 0.77])
    band = rng.random() < 0.25
    band_period = rng.uniform(8.0, 30.0)
    spot = rng.uniform(0.0, 0.5)
    for k in range(len(cable.pixels)):
        cx, cy = cable.pixels[k]
        x0, y0 = int(np.floor(cx)) - ri, int(np.floor(cy)) - ri
        x1, y1 = x0 + 2 * ri + 1, y0 + 2 * ri + 1
        if x1 <= 0 or y1 <= 0 or x0 >= w_img or y0 >= h_img:
            continue
        dx = ox + x0 + ri - cx
        dy = oy + y0 + ri - cy
        d2 = dx * dx + dy * dy
        inside = d2 <= r * r
        nz = np.sqrt(np.clip(1.0 - d2 / (r * r), 0.0, 1.0))
        z = cable.heights[k] + 0.01 * r * nz
        sx0, sy0 = max(0, -x0), max(0, -y0)
        sx1, sy1 = (2 * ri + 1) - max(0, x1 - w_img), (2 * ri + 1) - max(0, y1 - h_img)
        sl = (slice(y0 + sy0, y0 + sy1), slice(x0 + sx0, x0 + sx1))
        zp = z[sy0:sy1, sx0:sx1]
        win = inside[sy0:sy1, sx0:sx1] & (zp > zbuf[sl])
        if not win.any():
            continue
        nx, ny = dx / r, dy / r
        lam = np.clip(nx * light[0] + ny * light[1] + nz * light[2], 0.0, 1.0)
        shade = (0.35 + 0.65 * lam)[..., None] * col + spot * lam[..., None] ** 12
        if band and (k * STEP / band_period) % 1.0 < 0.3:
            shade = shade * 0.6
        zbuf[sl][win] = zp[win]
        canvas[sl][win] = shade[sy0:sy1, sx0:sx1][win]


def _background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    base = rng.uniform(0.2, 0.6) * np.ones(3) + rng.normal(0.0, 0.05, 3)
    coarse = rng.normal(0.0, 1.0, (h // 64 + 2, w // 64 + 2))
    # the coarse noise stretched over the image (its corners at the image's corners), bilinearly
    ys = np.linspace(0, coarse.shape[0] - 1.001, h)
    xs = np.linspace(0, coarse.shape[1] - 1.001, w)
    gx, gy = np.meshgrid(xs, ys)
    low = bilinear(coarse[None], gx, gy)[0]
    grain = rng.normal(0.0, 1.0, (h, w)) * rng.uniform(0.0, 0.04)
    gy, gx = np.mgrid[0:h, 0:w]
    a = rng.uniform(0, 2 * np.pi)
    light = rng.uniform(0.0, 0.15) * ((gx / w - 0.5) * np.cos(a) + (gy / h - 0.5) * np.sin(a))
    img = base[None, None, :] + (rng.uniform(0.0, 0.06) * low + grain + light)[..., None]
    return np.clip(img, 0.0, 1.0)


def _colour(rng: np.random.Generator) -> tuple[float, float, float]:
    hue = rng.random()
    sat = rng.choice([rng.uniform(0.0, 0.15), rng.uniform(0.4, 0.95)])
    val = rng.uniform(0.65, 1.0)
    i = int(hue * 6) % 6
    f = hue * 6 - int(hue * 6)
    p_, q, t = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    return [(val, t, p_), (q, val, p_), (p_, val, t), (p_, q, val), (t, p_, val), (val, p_, q)][i]


def crossings(cables: list[SynthCable], spacing: float = 6.0) -> list[SynthCrossing]:
    """Crossings between (and within) cables, with over/under from the centreline heights."""
    segs = []  # (cable, segment index in the original centreline, a, b)
    for ci, c in enumerate(cables):
        stride = max(1, int(round(spacing / STEP)))
        idx = np.arange(0, len(c.pixels), stride)
        if idx[-1] != len(c.pixels) - 1:
            idx = np.append(idx, len(c.pixels) - 1)
        for j in range(len(idx) - 1):
            segs.append((ci, int(idx[j]), int(idx[j + 1])))
    if not segs:
        return []
    a = np.array([cables[s[0]].pixels[s[1]] for s in segs])
    b = np.array([cables[s[0]].pixels[s[2]] for s in segs])
    d = b - a
    out = []
    for i in range(len(segs)):
        e = a[i + 2 :] - a[i]
        den = d[i, 0] * d[i + 2 :, 1] - d[i, 1] * d[i + 2 :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (e[:, 0] * d[i + 2 :, 1] - e[:, 1] * d[i + 2 :, 0]) / den
            u = (e[:, 0] * d[i, 1] - e[:, 1] * d[i, 0]) / den
        hit = np.nonzero((np.abs(den) > 1e-9) & (t >= 0) & (t < 1) & (u >= 0) & (u < 1))[0]
        for j0 in hit:
            j = i + 2 + int(j0)
            ci, ia, _ = segs[i]
            cj, ja, _ = segs[j]
            if ci == cj and j == i + 1:
                continue
            hi_ = cables[ci].heights[ia]
            hj = cables[cj].heights[ja]
            pix = a[i] + t[j0] * d[i]
            if hi_ >= hj:
                out.append(SynthCrossing(pix, ci, ia, cj, ja))
            else:
                out.append(SynthCrossing(pix, cj, ja, ci, ia))
    return out


def render(
    seed: int | np.random.Generator, params: SynthParams | None = None, with_crossings: bool = True
) -> SynthSample:
    """One random scene. Same seed and params, same sample, bit for bit."""
    p = params or SynthParams()
    if p.width < 64 or p.height < 64:
        raise ValueError(f"image must be at least 64 x 64, got {p.width} x {p.height}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    seed_int = seed if isinstance(seed, int) else 0
    scale = min(p.width / 1032.0, p.height / 772.0)
    img = _background(rng, p.height, p.width)
    zbuf = np.full((p.height, p.width), -np.inf)
    # Distractors below the cables: blobs and rectangles.
    gy, gx = np.mgrid[0 : p.height, 0 : p.width]
    for _ in range(int(rng.integers(p.distractors[0], p.distractors[1] + 1))):
        cx, cy = rng.uniform(0, p.width), rng.uniform(0, p.height)
        rx, ry = rng.uniform(8, 60) * scale, rng.uniform(8, 60) * scale
        m = ((gx - cx) / rx) ** 2 + ((gy - cy) / ry) ** 2 <= 1.0
        if rng.random() < 0.5:
            m = (np.abs(gx - cx) < rx) & (np.abs(gy - cy) < ry)
        img[m] = np.asarray(_colour(rng)) * rng.uniform(0.3, 1.0)
    cables: list[SynthCable] = []
    for ci in range(int(rng.integers(p.cables[0], p.cables[1] + 1))):
        n = int(rng.uniform(*p.length) * scale / STEP)
        follow = None
        if cables and rng.random() < p.p_parallel:
            other = cables[int(rng.integers(len(cables)))].pixels
            k = int(rng.integers(0, max(1, len(other) - 100)))
            d = other[min(k + 1, len(other) - 1)] - other[k]
            nrm = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9)
            gap = rng.uniform(1.2, 2.5) * p.cable_width[1] * scale
            start = other[k] + nrm * gap * np.sign(rng.normal())
            heading = float(np.arctan2(d[1], d[0]))
            follow = other[k:] + (start - other[k])
        else:
            edge = rng.random() < 0.4
            if edge:  # start just inside a random border
                side = int(rng.integers(4))
                t = rng.uniform(0.15, 0.85)
                start = [
                    np.array([t * p.width, 12.0]),
                    np.array([t * p.width, p.height - 12.0]),
                    np.array([12.0, t * p.height]),
                    np.array([p.width - 12.0, t * p.height]),
                ][side]
            else:
                start = np.array([rng.uniform(0.2, 0.8) * p.width, rng.uniform(0.2, 0.8) * p.height])
            to_c = np.array([p.width / 2, p.height / 2]) - start
            heading = float(np.arctan2(to_c[1], to_c[0]) + rng.normal(0.0, 0.8))
        pts = _curve(rng, p, start, heading, max(n, 20), follow)
        pts = np.stack([np.clip(pts[:, 0], 1.0, p.width - 2.0), np.clip(pts[:, 1], 1.0, p.height - 2.0)], 1)
        heights = ci * 0.0 + np.cumsum(rng.normal(0.0, 1.0, len(pts)))
        heights = _smooth(heights, 25) * 0.2 + rng.uniform(0, 3)
        width = rng.uniform(*p.cable_width) * scale
        cable = SynthCable(pts, heights, float(width), _colour(rng))
        cables.append(cable)
        _tube(img, zbuf, cable, rng)
        if rng.random() < p.p_plug:  # a dark plug on the first end, along the first segment
            d = pts[0] - pts[min(5, len(pts) - 1)]
            d = d / (np.linalg.norm(d) + 1e-9)
            plug = SynthCable(
                pts[0] + d[None, :] * np.arange(1, 10)[:, None] * STEP,
                np.full(9, heights[0]),
                width * 1.6,
                tuple(rng.uniform(0.05, 0.3, 3)),
            )
            _tube(img, zbuf, plug, rng)
    r = int(round(rng.uniform(*p.blur)))
    if r > 0:  # a (2r + 1)-px box blur, edges repeated
        img = cv2.blur(img, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REPLICATE)
    img = img * 255.0 + rng.normal(0.0, rng.uniform(*p.noise), img.shape)
    rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return SynthSample(rgb, cables, crossings(cables) if with_crossings else [], seed_int)


def to_json(sample: SynthSample) -> dict:
    """Ground truth in the layout of the simulator's ``truth.json`` (the fields tracers use)."""
    return {
        "format": "ltodo-synth-truth/1",
        "seed": sample.seed,
        "camera": {"width": int(sample.rgb.shape[1]), "height": int(sample.rgb.shape[0])},
        "cables": [
            {
                "index": i,
                "radius_px": c.width / 2.0,
                "colour": list(c.colour),
                "pixels": np.round(c.pixels, 3).tolist(),
                "heights": np.round(c.heights, 4).tolist(),
                "visible": [True] * len(c.pixels),
                "endpoint_a": np.round(c.pixels[0], 3).tolist(),
                "endpoint_b": np.round(c.pixels[-1], 3).tolist(),
            }
            for i, c in enumerate(sample.cables)
        ],
        "crossings": [
            {
                "pixel": np.round(x.pixel, 3).tolist(),
                "over_cable": x.over_cable,
                "over_segment": x.over_segment,
                "under_cable": x.under_cable,
                "under_segment": x.under_segment,
            }
            for x in sample.crossings
        ],
    }
