"""An independent knot invariant for open 3D curves closed above everything.

The curve's ends are joined by an arc that passes above every strand (the appendix's "imaginary
cable segment above the manipulation surface"). Projected onto the table (xy), that arc is the
straight chord between the ends and is the over-strand at every crossing it makes. From that
diagram we build the Alexander matrix (one row per crossing, one column per arc between
under-crossings, from the Wirtinger relations), take a first minor's determinant as a polynomial in
``t`` and name it from a small table of prime knots and their connected sums.

The Alexander polynomial does not see chirality (Rolfsen's names do not either) and a few large knots
share the unknot's polynomial (the smallest has 11 crossings); a settled scene of our tiers cannot
form those by accident. ``ltodo.topology`` computes knot types its own way; the scenario tests compare
the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Alexander polynomials (lowest power first, leading coefficient positive) of prime knots.
PRIME_KNOTS: dict[tuple[int, ...], str] = {
    (1,): "0_1",
    (1, -1, 1): "3_1",
    (1, -3, 1): "4_1",
    (1, -1, 1, -1, 1): "5_1",
    (2, -3, 2): "5_2",
    (2, -5, 2): "6_1",
    (1, -3, 3, -3, 1): "6_2",
    (1, -3, 5, -3, 1): "6_3",
    (1, -1, 1, -1, 1, -1, 1): "7_1",
}


@dataclass(frozen=True)
class DiagramCrossing:
    """A crossing of the closed diagram: positions along the curve (segment index + fraction)."""

    over: float
    under: float
    sign: int  # +1 right-handed, -1 left-handed


def _segment_intersections(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray):
    """Parameters (s, t) in [0, 1) of intersections of 2D segments a[i] and b[j], all pairs.

    Returns index arrays (i, j) and parameter arrays (s, t)."""
    da = a1 - a0
    db = b1 - b0
    denom = da[:, None, 0] * db[None, :, 1] - da[:, None, 1] * db[None, :, 0]
    diff = b0[None, :, :] - a0[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (diff[..., 0] * db[None, :, 1] - diff[..., 1] * db[None, :, 0]) / denom
        t = (diff[..., 0] * da[:, None, 1] - diff[..., 1] * da[:, None, 0]) / denom
    ok = (np.abs(denom) > 1e-15) & (s >= 0) & (s < 1) & (t >= 0) & (t < 1)
    i, j = np.nonzero(ok)
    return i, j, s[i, j], t[i, j]


def closed_diagram(points: np.ndarray) -> list[DiagramCrossing]:
    """Crossings of the open polyline ``points`` (N, 3) closed by a chord above everything.

    Positions count segments of the closed polygon: segment ``k < N - 1`` joins point k and k + 1;
    segment ``N - 1`` is the closing chord from the last point back to the first."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"need an (N >= 2, 3) polyline, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("polyline has non-finite points")
    n = len(pts)
    ring = np.vstack([pts, pts[:1]])  # closed polygon, n segments
    p0, p1 = ring[:-1, :2], ring[1:, :2]
    i, j, s, t = _segment_intersections(p0, p1, p0, p1)
    keep = i < j
    # neighbouring segments share an endpoint: not a crossing
    adjacent = (j - i == 1) | ((i == 0) & (j == n - 1))
    keep &= ~adjacent
    i, j, s, t = i[keep], j[keep], s[keep], t[keep]
    out = []
    for a, b, sa, tb in zip(i, j, s, t, strict=True):
        za = np.inf if a == n - 1 else pts[a, 2] + sa * (pts[(a + 1) % n, 2] - pts[a, 2])
        zb = np.inf if b == n - 1 else pts[b, 2] + tb * (pts[(b + 1) % n, 2] - pts[b, 2])
        if za == zb:
            raise ValueError("degenerate diagram: two strands cross at the same height")
        over, under = (a, b) if za > zb else (b, a)
        so, su = (sa, tb) if za > zb else (tb, sa)
        d_over = p1[over] - p0[over]
        d_under = p1[under] - p0[under]
        cross = d_over[0] * d_under[1] - d_over[1] * d_under[0]
        out.append(DiagramCrossing(over + so, under + su, 1 if cross > 0 else -1))
    return out


def alexander_matrix(crossings: list[DiagramCrossing]) -> list[list[tuple[int, int]]]:
    """Rows of (constant, t-coefficient) pairs per arc column, from the Wirtinger relations."""
    n = len(crossings)
    unders = sorted(range(n), key=lambda k: crossings[k].under)
    under_pos = [crossings[k].under for k in unders]

    def arc_at(position: float) -> int:
        # Arc m starts at the m-th under-crossing and runs to the next; before the first: the last.
        idx = int(np.searchsorted(under_pos, position, side="right")) - 1
        return idx % n

    rows = []
    for k in range(n):
        c = crossings[k]
        rank = unders.index(k)
        incoming, outgoing = (rank - 1) % n, rank
        over_arc = arc_at(c.over)
        row = [(0, 0)] * n

        def add(col: int, const: int, lin: int, row=row) -> None:
            a, b = row[col]
            row[col] = (a + const, b + lin)

        add(over_arc, 1, -1)  # 1 - t
        if c.sign > 0:
            add(incoming, 0, 1)  # t
            add(outgoing, -1, 0)  # -1
        else:
            add(incoming, -1, 0)
            add(outgoing, 0, 1)
        rows.append(row)
    return rows


_PRIME = (1 << 61) - 1  # coefficients are recovered modulo this prime, then made symmetric


def _det_at(rows: list[list[tuple[int, int]]], t: int) -> int:
    """Determinant of the first minor (drop last row and column) at integer ``t``, modulo the prime."""
    m = len(rows) - 1
    if m <= 0:
        return 1
    p = _PRIME
    mat = [[(rows[r][c][0] + rows[r][c][1] * t) % p for c in range(m)] for r in range(m)]
    det = 1
    for col in range(m):
        pivot = next((r for r in range(col, m) if mat[r][col]), None)
        if pivot is None:
            return 0
        if pivot != col:
            mat[col], mat[pivot] = mat[pivot], mat[col]
            det = -det
        det = det * mat[col][col] % p
        inv = pow(mat[col][col], p - 2, p)
        pivot_row = mat[col]
        for r in range(col + 1, m):
            f = mat[r][col] * inv % p
            if f:
                mat[r] = [(x - f * y) % p for x, y in zip(mat[r], pivot_row, strict=True)]
    return det % p


def alexander_polynomial(crossings: list[DiagramCrossing]) -> tuple[int, ...]:
    """Normalised Alexander polynomial: coefficients lowest power first, no zero ends, leading > 0."""
    n = len(crossings)
    if n == 0:
        return (1,)
    rows = alexander_matrix(crossings)
    xs = list(range(2, n + 2))  # the minor's determinant has degree <= n - 1
    ys = [_det_at(rows, x) for x in xs]
    coeffs = _interpolate(xs, ys)
    while coeffs and coeffs[-1] == 0:
        coeffs.pop()
    while coeffs and coeffs[0] == 0:
        coeffs.pop(0)
    if not coeffs:
        return (0,)
    if coeffs[-1] < 0:
        coeffs = [-c for c in coeffs]
    return tuple(coeffs)


def _interpolate(xs: list[int], ys: list[int]) -> list[int]:
    """Coefficients (lowest first) of the polynomial through the points, modulo the prime (Newton
    form), mapped to the symmetric range (-p/2, p/2]."""
    p = _PRIME
    k = len(xs)
    table = [y % p for y in ys]
    newton = [table[0]]
    for level in range(1, k):
        table = [
            (table[i + 1] - table[i]) * pow(xs[i + level] - xs[i], p - 2, p) % p for i in range(k - level)
        ]
        newton.append(table[0])
    coeffs = [0] * k
    basis = [1]  # product of (t - x_j)
    for level in range(k):
        for d, b in enumerate(basis):
            coeffs[d] = (coeffs[d] + newton[level] * b) % p
        nxt = [0] * (len(basis) + 1)
        for d, b in enumerate(basis):
            nxt[d + 1] = (nxt[d + 1] + b) % p
            nxt[d] = (nxt[d] - xs[level] * b) % p
        basis = nxt
    return [c - p if c > p // 2 else c for c in coeffs]


def _divide(num: tuple[int, ...], den: tuple[int, ...]) -> tuple[int, ...] | None:
    """Exact quotient of integer polynomials (lowest power first), or None."""
    rem = list(num)
    q = [0] * (len(num) - len(den) + 1)
    if len(q) <= 0:
        return None
    for i in range(len(q) - 1, -1, -1):
        lead = rem[i + len(den) - 1]
        if lead % den[-1]:
            return None
        f = lead // den[-1]
        q[i] = f
        for j, d in enumerate(den):
            rem[i + j] -= f * d
    if any(rem):
        return None
    if q[-1] < 0:
        q = [-c for c in q]
    return tuple(q)


def name_polynomial(poly: tuple[int, ...], max_factors: int = 3) -> str:
    """Rolfsen name of a normalised Alexander polynomial: prime, ``a#b`` (sorted) or ``unknown:...``."""
    if poly in PRIME_KNOTS:
        return PRIME_KNOTS[poly]
    if max_factors > 1:
        for factor, name in PRIME_KNOTS.items():
            if name == "0_1":
                continue
            rest = _divide(poly, factor)
            if rest is not None:
                rest_name = name_polynomial(rest, max_factors - 1)
                if not rest_name.startswith("unknown"):
                    return "#".join(sorted([name, *rest_name.split("#")]))
    return "unknown:" + ",".join(str(c) for c in poly)


def knot_type(points: np.ndarray) -> str:
    """Knot type of an open curve (N, 3) with its ends joined above everything, e.g. "3_1"."""
    return name_polynomial(alexander_polynomial(closed_diagram(points)))
