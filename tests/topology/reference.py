"""Slow, simple reference implementations the fast topology code is checked against."""

from __future__ import annotations

import numpy as np

from ltodo.topology.curves import (
    bridge_unknot,
    random_closed_curve,
    random_rotation,
    random_walk,
    rotate,
)
from ltodo.topology.diagram import close_above, crossings_from_polyline
from ltodo.topology.gauss import GaussCode
from ltodo.topology.laurent import Laurent
from ltodo.topology.polynomials import alexander_matrix


def alexander_bareiss(code: GaussCode) -> tuple[int, ...]:
    """Alexander polynomial by fraction-free (Bareiss) elimination over Z[t] on the dense minor."""
    n = code.n
    if n <= 1:
        return (1,)
    m0, m1 = alexander_matrix(code)
    size = n - 1
    mat = [[Laurent(0, (int(m0[i, j]), int(m1[i, j]))) for j in range(size)] for i in range(size)]
    sign = 1
    prev = Laurent.one()
    for k in range(size):
        piv = next((r for r in range(k, size) if not mat[r][k].is_zero()), None)
        assert piv is not None, "singular Alexander minor"
        if piv != k:
            mat[k], mat[piv] = mat[piv], mat[k]
            sign = -sign
        for i in range(k + 1, size):
            for j in range(k + 1, size):
                q = (mat[i][j] * mat[k][k] - mat[i][k] * mat[k][j]).divide_exact(prev)
                assert q is not None
                mat[i][j] = q
        prev = mat[k][k]
    coeffs = list((mat[size - 1][size - 1] * sign).coeffs)
    if coeffs[-1] < 0:
        coeffs = [-c for c in coeffs]
    return tuple(coeffs)


def random_codes(seed: int, count: int, max_crossings: int, min_crossings: int = 1) -> list[GaussCode]:
    """Planar Gauss codes of random curves (unsimplified: kinks, bigons and all)."""
    rng = np.random.default_rng(seed)
    out: list[GaussCode] = []
    attempts = 0
    while len(out) < count:
        attempts += 1
        assert attempts < 200 * count, "random curves too rarely have the wanted number of crossings"
        kind = attempts % 3
        if kind == 0:
            curve = rotate(random_closed_curve(rng, int(rng.integers(2, 6)), 400), random_rotation(rng))
            d = crossings_from_polyline(curve, closed=True)
        elif kind == 1:
            d = close_above(random_walk(rng, int(rng.integers(20, 80)), n=300))
        else:
            d = crossings_from_polyline(rotate(bridge_unknot(rng, 4, 300), random_rotation(rng)), closed=True)
        if min_crossings <= d.n_crossings <= max_crossings:
            out.append(d.gauss_code())
    return out
