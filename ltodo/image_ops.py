"""Image operations shared by perception, topology and the procedural renderer.

Each operation is written once here (it was written separately in several modules before); where a
well-kept library call gives the same numbers, the callers use that call directly instead
(``cv2.blur`` for the renderer's box blur, ``cv2.filter2D`` for the mask's pin-hole closing,
``cv2.dilate`` for the classifier's trace channel). What is left here is what no library call
reproduces exactly, and the learned tracer needs exactly these numbers: it is numerically chaotic
(a change of 3e-7 in one network output can flip an argmax on a saturated heatmap and the trace
drifts, see ``tests/test_onnx_runtime.py``), and the tracing and knot benchmarks were measured with
them. ``tests/test_image_ops.py`` pins the numbers, and checks the library calls these functions
match within the stated round-off.

>>> import numpy as np
>>> img = np.arange(12.0).reshape(1, 3, 4)   # one channel, 3 rows, 4 columns
>>> bilinear(img, np.array([1.5, -1.0]), np.array([1.0, 0.0]))   # between 5 and 6; outside
array([[5.5, 0. ]])
"""

from __future__ import annotations

import math

import numpy as np


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(C, *x.shape)`` float64 bilinear samples of ``img`` ``(C, H, W)`` at pixel ``(x, y)``.

    Pixel ``(i, j)``'s value sits at ``x = j, y = i``; neighbours outside the image count as zero,
    which is ``torch.nn.functional.grid_sample(..., mode="bilinear", padding_mode="zeros",
    align_corners=False)`` with the grid normalised as ``(2 x + 1) / W - 1``, and
    ``scipy.ndimage.map_coordinates(..., order=1, mode="grid-constant", cval=0, prefilter=False)``.

    Why not one of those calls: they agree with this to round-off but not bit for bit, and the
    learned tracer's crops must stay bit for bit what its benchmarks were measured with (measured
    over 409,600 samples of a simulator frame's features: ``map_coordinates`` sums the four
    neighbours in another order, up to 4.4e-16 apart; ``grid_sample`` in float64 goes through
    normalised coordinates, up to 8.9e-14 apart; ``cv2.remap`` places samples on a 1/32 px
    fixed-point grid, up to 0.036 apart, which changes traces). Per call the cost is a few numpy
    gathers: for one 32 x 32 crop per tracer step this is faster than ``grid_sample``'s set-up.

    Args:
        img: ``(C, H, W)`` array (any real dtype; sums are taken in float64).
        x, y: sample positions in pixels, any shape (the same for both).

    Returns:
        ``(C, *x.shape)`` float64. The four neighbours are weighted ``(1 - fx)(1 - fy)``,
        ``fx (1 - fy)``, ``(1 - fx) fy``, ``fx fy`` and summed in that order (this order is part of
        the numbers the tracer reproduces).
    """
    img = np.asarray(img)
    if img.ndim != 3:
        raise ValueError(f"img must have shape (C, H, W), got {img.shape}")
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same shape, got {x.shape} and {y.shape}")
    c, h, w = img.shape
    x0f, y0f = np.floor(x), np.floor(y)
    fx, fy = x - x0f, y - y0f
    x0, y0 = x0f.astype(np.intp), y0f.astype(np.intp)
    flat = img.reshape(c, -1)
    out = np.zeros((c, *x.shape), dtype=np.float64)
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        yi = y0 + dy
        oky = (yi >= 0) & (yi < h)
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi = x0 + dx
            ok = oky & (xi >= 0) & (xi < w)
            out += flat[:, np.where(ok, yi * w + xi, 0)] * (wx * wy * ok)
    return out


def rotated_grid(
    centre: np.ndarray | tuple[float, float], angle: float, u: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Image pixels ``(x, y)`` under a crop rotated by ``angle`` (radians) around ``centre``.

    ``u`` (along the crop's +x) and ``v`` (along its +y) are crop offsets from the centre already
    in image pixels (crop pixels times the scale): the crop's +x axis runs along
    ``(cos angle, sin angle)`` in the image. The tracer's and the classifier's crops both come from
    here; the arithmetic is the tracer's, ``x = cx + cos a * u - sin a * v`` (its crops must stay
    bit for bit; see :func:`bilinear`). ``cv2.getRotationMatrix2D`` + ``cv2.warpAffine`` would
    sample on a fixed-point grid (see :func:`bilinear`), so the positions are computed here and
    sampled with :func:`bilinear`.
    """
    ca, sa = math.cos(angle), math.sin(angle)
    return centre[0] + ca * u - sa * v, centre[1] + sa * u + ca * v
