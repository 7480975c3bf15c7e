"""The shared image operations reproduce the numbers of the copies they replaced.

Reference values were computed once from the code each operation replaced (branch ``lead`` at
bd3b22d): ``ltodo/perception/learned.py::_bilinear`` (the tracer's crops),
``ltodo/topology/classifier.py::_bilinear`` (the over/under classifier's crops),
``ltodo/perception/synth.py::_box_blur`` and ``synth.render`` (the procedural renderer). The tracer
is numerically chaotic, so its sampler is pinned bit for bit; library calls that match it to
round-off are checked too, so that a reader sees why they are not used instead.
"""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest
import torch
from scipy import ndimage
from torch.nn import functional as F

from ltodo.image_ops import bilinear, rotated_grid
from ltodo.perception.mask import cable_mask
from ltodo.perception.synth import render

IMG = (np.arange(2 * 4 * 5, dtype=np.float32).reshape(2, 4, 5) * np.float32(1.37)) % 7.3
X = np.array([0.0, 1.25, 3.999, 4.5, -0.5, 2.3, -1.2, 4.0])
Y = np.array([0.0, 0.75, 2.01, 1.5, 1.0, -0.4, 3.3, 3.0])

# learned.py's _bilinear(IMG, X, Y), float64 (corner, inside, near the last column, half outside
# to the right, half outside to the left, half outside at the top, wholly outside, last pixel)
TRACER_REF = [
    [0.0, 1.375000037252903, 4.574129924774169, 2.4024999141693115, 3.424999952316284,
     1.8906000280380248, 0.0, 4.130000114440918],
    [5.499999046325684, 5.049998998641968, 2.7741306667709353, 1.5024998188018799,
     2.5249996185302734, 0.8105993270874021, 0.0, 2.3299989700317383],
]  # fmt: skip
# classifier.py's _bilinear(U8, X, Y), float32, (H, W, C) layout
U8 = (np.arange(4 * 5 * 3).reshape(4, 5, 3) * 37 % 256).astype(np.uint8)
CLASSIFIER_REF = [
    [0.0, 37.0, 74.0], [123.0, 144.0, 181.0], [18.575000762939453, 55.57500076293945, 92.57244110107422],
    [62.25, 16.75, 35.25], [21.5, 40.0, 58.5], [107.0999984741211, 21.780000686645508, 43.97999954223633],
    [0.0, 0.0, 0.0], [61.0, 98.0, 135.0],
]  # fmt: skip

# synth.py's _box_blur(B, r) rows, B = (arange(30).reshape(5, 6) * 0.37) % 1
BLUR1_ROW0 = [0.19666666666666655, 0.4433333333333332, 0.4799999999999999, 0.5166666666666667,
              0.44222222222222235, 0.5777777777777781]  # fmt: skip
BLUR1_ROW4 = [0.5966666666666662, 0.5099999999999997, 0.5466666666666665, 0.583333333333333,
              0.6199999999999997, 0.5333333333333329]  # fmt: skip
BLUR2_ROW2 = [0.46199999999999974, 0.4839999999999997, 0.49999999999999983, 0.5099999999999998,
              0.5259999999999999, 0.508]  # fmt: skip


def test_bilinear_is_the_tracers_sampler_bit_for_bit():
    got = bilinear(IMG, X, Y)
    assert got.dtype == np.float64 and got.shape == (2, len(X))
    assert np.array_equal(got, np.array(TRACER_REF))


def test_bilinear_gives_the_classifiers_crops_bit_for_bit():
    """The classifier clipped its float64 sums to the neighbours' range before going to float32;
    for uint8 images that clip never changes the float32 value (the sums are within a few float64
    steps of a value in range, far less than half a float32 step), so it is gone."""
    got = np.moveaxis(bilinear(np.moveaxis(U8, 2, 0), X, Y), 0, -1).astype(np.float32)
    assert np.array_equal(got, np.array(CLASSIFIER_REF, dtype=np.float32))


def test_bilinear_matches_the_library_samplers_to_round_off():
    """scipy's map_coordinates and torch's grid_sample (float64) sample the same points; they
    differ from the pinned numbers only by round-off (the reason they are not used is that the
    tracer needs those exact numbers), and cv2.remap's 1/32 px positions differ visibly."""
    rng = np.random.default_rng(0)
    img = rng.random((2, 30, 40)).astype(np.float32)
    x, y = rng.uniform(-2, 42, (16, 16)), rng.uniform(-2, 32, (16, 16))
    ours = bilinear(img, x, y)
    mc = np.stack(
        [
            ndimage.map_coordinates(c, [y, x], order=1, mode="grid-constant", cval=0.0, prefilter=False,
                                    output=np.float64)
            for c in img
        ]
    )  # fmt: skip
    assert np.abs(mc - ours).max() < 1e-12
    grid = torch.from_numpy(np.stack([(2 * x + 1) / 40 - 1, (2 * y + 1) / 30 - 1], -1))[None]
    gs = F.grid_sample(torch.from_numpy(img).double()[None], grid, padding_mode="zeros", align_corners=False)
    assert np.abs(gs[0].numpy() - ours).max() < 1e-12
    rm = cv2.remap(img[0], x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
    assert np.abs(rm - ours[0]).max() > 1e-4  # fixed-point positions: not the same numbers


def test_bilinear_rejects_bad_shapes():
    with pytest.raises(ValueError, match="C, H, W"):
        bilinear(np.zeros((4, 5)), X, Y)
    with pytest.raises(ValueError, match="same shape"):
        bilinear(IMG, X, Y[:3])


def test_rotated_grid_is_the_tracers_crop_geometry():
    """The tracer computed ``x = cx + cos a * u - sin a * v``, ``y = cy + sin a * u + cos a * v``
    (its numbers, computed with that code, for a = 0.7 rad around (47.5, 40.2), u, v in
    {-1.5, 2.25})."""
    u, v = np.meshgrid([-1.5, 2.25], [-1.5, 2.25])
    x, y = rotated_grid((47.5, 40.2), 0.7, u, v)
    assert np.array_equal(x, [[47.319063249929805, 50.18722145224663], [44.90324692278847, 47.7714051251053]])
    assert np.array_equal(y, [[38.08641018821674, 40.502226515358075], [40.95456839053357, 43.3703847176749]])


def test_cv2_blur_is_the_old_box_blur():
    """synth's cumulative-sum box blur (edges repeated) replaced by cv2.blur; its numbers for
    radii 1 and 2 on a 5 x 6 ramp, to float64 round-off (the rendered uint8 images are the same)."""
    b = (np.arange(5 * 6).reshape(5, 6) * 0.37) % 1.0
    r1 = cv2.blur(b, (3, 3), borderType=cv2.BORDER_REPLICATE)
    r2 = cv2.blur(b, (5, 5), borderType=cv2.BORDER_REPLICATE)
    assert np.abs(r1[0] - BLUR1_ROW0).max() < 1e-12
    assert np.abs(r1[4] - BLUR1_ROW4).max() < 1e-12
    assert np.abs(r2[2] - BLUR2_ROW2).max() < 1e-12


@pytest.mark.parametrize(
    ("seed", "digest"),
    [
        (3, "b4d2f53ada8a8ba94895983c6bda9b5e219937607aa3c0c0d2cb16be21022966"),
        (11, "219d932dc741795234f763e464aae7f2949df928c4037b36664d2d35589821fa"),
    ],
)
def test_procedural_renders_are_unchanged(seed, digest):
    """The renderer's noise stretch (now :func:`bilinear`) and box blur (now cv2.blur) give the
    same uint8 images as before, byte for byte (sha256 of the old code's renders)."""
    assert hashlib.sha256(render(seed).rgb.tobytes()).hexdigest() == digest


def test_pin_hole_closing_counts_four_neighbours():
    """cable_mask's closing (cv2.filter2D with a 4-neighbour cross) turns on a pixel with 3 or 4
    of its 4 neighbours on, counting beyond the border as off: the pixels the old padded-sum rule
    turned on in this pattern (computed with it once), written out."""
    on = np.zeros((6, 7), bool)
    on[1, 1:4] = on[3, 1:4] = True  # a pin-hole at (2, 2) between two bars, closed by its column
    on[2, 1] = on[2, 3] = True  # (2, 2): all four neighbours on
    on[0, 5] = on[1, 6] = True  # (0, 6): two on-neighbours (left, below) in the corner: stays off
    on[5, 0] = on[4, 1] = on[5, 2] = True  # (5, 1): three on-neighbours at the bottom edge
    # (4, 2) has three too: (3, 2) above, (4, 1) left, (5, 2) below
    dist = np.where(on, 100.0, 0.0).astype(np.float32)
    want = on.copy()
    want[2, 2] = want[4, 2] = want[5, 1] = True
    assert np.array_equal(cable_mask(np.zeros((6, 7, 3), np.uint8), dist=dist), want)
