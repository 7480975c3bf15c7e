"""Adapters (the plug boxes cables end in) found in an overhead RGB frame by colour.

The multi-cable inspection task asks which adapter a cable reaches. An adapter is a compact box,
darker or more saturated than any lit cable and unlike the table: this finds such blobs with
a threshold on the local-background distance the cable mask uses, a darkness test, an
opening that removes thin cable shading, and connected components sized like a box (SciPy's
``ndimage``). It is not a
learned detector: the simulator's adapters are plain coloured boxes, and a rule that says what it
looks for is easier to check than a model; a real camera may need a trained one behind the same
function.

Example:

>>> import numpy as np
>>> rgb = np.full((120, 160, 3), (87, 92, 97), np.uint8)
>>> rgb[40:62, 50:86] = (25, 25, 25)  # a black 36 x 22 px box
>>> [tuple(int(v) for v in a.pixel) for a in find_adapters(rgb)]
[(67, 50)]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ltodo.perception.mask import check_rgb, colour_distance


@dataclass(frozen=True)
class AdapterParams:
    """Tunables, pixels of the full-resolution image.

    Attributes:
        threshold: colour distance from the local background (levels), as the cable mask.
        max_value: brightest channel of an adapter pixel (levels): lit cables are brighter.
        max_low: darkest channel of an adapter pixel (levels): the boxes are dark or deeply
            coloured; every lit cable colour has all channels above it (yellow and red: 64).
        min_area, max_area: blob area of one adapter (a 36 x 22 mm box is about 800 px at 1032 x 772).
        min_width: smallest side of the blob's rotated box (a cable seen edge-on is thinner).
        open_px: opening kernel that removes thin dark edges (cable shading) before the blobs.
    """

    threshold: float = 45.0
    max_value: int = 205
    max_low: int = 50
    min_area: float = 300.0
    max_area: float = 4000.0
    min_width: float = 12.0
    open_px: int = 5


@dataclass(frozen=True)
class Adapter:
    """One adapter seen: centre pixel ``(x, y)``, median colour ``(r, g, b)`` and area in pixels."""

    pixel: tuple[float, float]
    colour: tuple[int, int, int]
    area: float

    def distance(self, point) -> float:
        return float(np.hypot(self.pixel[0] - point[0], self.pixel[1] - point[1]))


def find_adapters(rgb: np.ndarray, params: AdapterParams | None = None) -> list[Adapter]:
    """Adapters in ``rgb`` (H, W, 3) uint8, left to right."""
    rgb = check_rgb(rgb)
    p = params or AdapterParams()
    dark = (
        (colour_distance(rgb) > p.threshold)
        & (rgb.max(axis=2) <= p.max_value)
        & (rgb.min(axis=2) <= p.max_low)
    )
    blobs = ndimage.binary_opening(dark, structure=np.ones((p.open_px, p.open_px), bool))
    labels, _count = ndimage.label(blobs, structure=np.ones((3, 3), bool))
    out: list[Adapter] = []
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        ys, xs = np.nonzero(labels[sl] == i)
        area = float(len(xs))
        if not (p.min_area <= area <= p.max_area):
            continue
        ys, xs = ys + sl[0].start, xs + sl[1].start
        # the blob's width across its principal axis (a box: its short side; a cable: its width)
        pts = np.column_stack([xs, ys]).astype(float)
        pts -= pts.mean(axis=0)
        across = pts @ np.linalg.eigh(np.cov(pts.T))[1][:, 0]
        if float(across.max() - across.min()) + 1.0 < p.min_width:
            continue
        colour = np.median(rgb[ys, xs], axis=0)
        out.append(
            Adapter(
                (float(xs.mean()), float(ys.mean())),
                (int(colour[0]), int(colour[1]), int(colour[2])),
                area,
            )
        )
    return sorted(out, key=lambda a: a.pixel)
