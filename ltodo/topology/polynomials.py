"""Exact polynomial invariants of a closed knot diagram: Alexander, Kauffman bracket, Jones.

Everything here is computed from the signed Gauss code (:class:`~ltodo.topology.gauss.GaussCode`) and
is exact: integer coefficients, no floating point.

Variable conventions:

* Alexander polynomial: variable ``t``, returned normalised as a tuple of integer coefficients from
  ``t^0`` upward, symmetric, with a positive leading coefficient (trefoil ``(1, -1, 1)``).
* Kauffman bracket: variable ``A``, with ``<O> = 1`` (one crossing-free circle), a crossing equal to
  ``A`` times its A-smoothing plus ``A^-1`` times its B-smoothing, and each extra circle a factor
  ``d = -A^2 - A^-2``. The A-smoothing joins the two regions swept when the over strand turns
  counter-clockwise (PD ``X[a, b, c, d]`` -> ``A P[a, b] P[c, d] + A^-1 P[a, d] P[b, c]``).
* Jones polynomial: variable ``t``, ``V(t) = (-A^3)^(-writhe) <K>`` with ``A = t^(-1/4)``, so that
  the right-handed trefoil (all crossings positive) has ``V = t + t^3 - t^4`` and the mirror image
  of a knot has ``V(1/t)``.
"""

from __future__ import annotations

import itertools

import numpy as np

from ltodo.topology.gauss import GaussCode
from ltodo.topology.laurent import Laurent

# Primes just below 2^31: products of two residues fit in int64, which numpy multiplies exactly.
_PRIMES = (
    2147483647, 2147483629, 2147483587, 2147483579, 2147483563, 2147483549,
    2147483543, 2147483497, 2147483489, 2147483477, 2147483423, 2147483399,
)  # fmt: skip


# Alexander polynomial ----------------------------------------------------------------------------


def alexander_matrix(code: GaussCode) -> tuple[np.ndarray, np.ndarray]:
    """The ``n x n`` Alexander matrix ``M0 + t * M1`` from the Wirtinger relations (Fox calculus).

    Arcs run from one under visit to the next. At a crossing with over arc ``k``, incoming under arc
    ``i`` and outgoing under arc ``j`` the row is ``(1 - t) x_k + t x_i - x_j`` if the crossing is
    positive and ``(1 - t) x_k - x_i + t x_j`` if negative (each row is determined up to a unit
    ``+-t^m``, which only changes the determinant by a unit).
    """
    n = code.n
    m = 2 * n
    arc_of_edge = [0] * m
    first_under = next(k for k in range(m) if not code.over[k])
    arc = -1
    for step in range(m):
        k = (first_under + step) % m
        if not code.over[k]:
            arc += 1
        arc_of_edge[k] = arc
    m0 = np.zeros((n, n), dtype=np.int64)
    m1 = np.zeros((n, n), dtype=np.int64)
    for c in range(n):
        ko, ku = code.over_visit(c), code.under_visit(c)
        over_arc = arc_of_edge[ko]
        arc_in = arc_of_edge[(ku - 1) % m]
        arc_out = arc_of_edge[ku]
        m0[c, over_arc] += 1
        m1[c, over_arc] -= 1
        if code.signs[c] > 0:
            m1[c, arc_in] += 1
            m0[c, arc_out] -= 1
        else:
            m0[c, arc_in] -= 1
            m1[c, arc_out] += 1
    return m0, m1


def _det_mod_batch(mats: np.ndarray, mods: np.ndarray) -> list[int]:
    """Determinants of a batch of integer matrices, each modulo its own prime below 2^31.

    Division-free Gaussian elimination (``row_i <- pivot * row_i - a_ik * row_k``) keeps every
    product below 2^62, exact in int64; each such step multiplies the determinant by the pivot,
    and the accumulated factor is divided out once at the end.
    """
    a = mats % mods[:, None, None]
    batch, size, _ = a.shape
    num = np.ones(batch, dtype=np.int64)  # product of the pivots (and the sign of the swaps)
    den = np.ones(batch, dtype=np.int64)  # factor introduced by the row operations
    rows = np.arange(batch)
    mmat = mods[:, None, None]
    for k in range(size):
        nonzero = a[:, k:, k] != 0
        has = nonzero.any(axis=1)
        piv = k + nonzero.argmax(axis=1)
        swap = has & (piv != k)
        if swap.any():
            idx = rows[swap]
            top = a[idx, k, :].copy()
            a[idx, k, :] = a[idx, piv[swap], :]
            a[idx, piv[swap], :] = top
            num[idx] = (mods[idx] - num[idx]) % mods[idx]
        pivot = np.where(has, a[:, k, k], 1)
        num = np.where(has, num * pivot % mods, 0)
        if k + 1 < size:
            below = a[:, k + 1 :, k:]
            factor = below[:, :, :1]
            scaled = below * pivot[:, None, None] % mmat
            a[:, k + 1 :, k:] = (scaled - factor * a[:, None, k, k:] % mmat) % mmat
            den = den * _pow_mod_vec(pivot, size - k - 1, mods) % mods
    return [
        int(x) * pow(int(d), -1, int(p)) % int(p)
        for x, d, p in zip(num.tolist(), den.tolist(), mods.tolist(), strict=True)
    ]


def _pow_mod_vec(base: np.ndarray, exponent: int, mods: np.ndarray) -> np.ndarray:
    """Elementwise ``base ** exponent mod p`` for a shared small exponent."""
    result = np.ones_like(base)
    b = base % mods
    while exponent:
        if exponent & 1:
            result = result * b % mods
        b = b * b % mods
        exponent >>= 1
    return result


def _interpolate_mod(ys: list[int], p: int) -> list[int]:
    """Coefficients (low to high) of the polynomial of degree < len(ys) with value ``ys[i]`` at
    ``x = i + 1``, mod p (Newton divided differences; the point spacings are 1..n-1)."""
    n = len(ys)
    inv = [0] + [pow(j, p - 2, p) for j in range(1, n)]
    coef = list(ys)
    for j in range(1, n):
        inv_j = inv[j]
        for i in range(n - 1, j - 1, -1):
            coef[i] = (coef[i] - coef[i - 1]) * inv_j % p
    poly = [0] * n
    for i in range(n - 1, -1, -1):  # Horner on the Newton form, x_i = i + 1
        x = i + 1
        poly = [((poly[k - 1] if k else 0) - x * poly[k]) % p for k in range(n)]
        poly[0] = (poly[0] + coef[i]) % p
    return poly


def _crt(residues: list[int], primes: list[int]) -> int:
    """The integer in the symmetric range congruent to each residue."""
    value, modulus = 0, 1
    for r, p in zip(residues, primes, strict=True):
        step = (r - value) * pow(modulus, p - 2, p) % p
        value += modulus * step
        modulus *= p
    return value - modulus if value > modulus // 2 else value


def _alexander_rows(code: GaussCode) -> list[dict[int, dict[int, int]]]:
    """The rows of :func:`alexander_matrix` as sparse ``{arc: {exponent: coefficient}}``."""
    m0, m1 = alexander_matrix(code)
    rows = []
    for r in range(code.n):
        row: dict[int, dict[int, int]] = {}
        for a in np.flatnonzero(m0[r] | m1[r]).tolist():
            entry = {e: int(c) for e, c in ((0, m0[r, a]), (1, m1[r, a])) if c}
            row[a] = entry
        rows.append(row)
    return rows


def _eliminate_unit_pivots(
    rows: list[dict[int, dict[int, int]]], max_fill: int = 4
) -> list[dict[int, dict[int, int]]]:
    """Exact sparse elimination over Z[t, 1/t] with unit pivots (``+-t^k``), while the fill is small.

    Pivoting on a unit entry at ``(row p, column a)`` multiplies the determinant by a unit only, so
    the remaining minor has the same determinant up to ``+-t^k``. Every Wirtinger row has two unit
    entries (its under arcs), so most columns can go; each step costs and fills at most
    ``(rows in column - 1) * (entries in pivot row - 1)`` entries, kept below ``max_fill``. The
    smaller minor is what the numeric determinant then works on.
    """
    rows = [dict(r) for r in rows]
    alive = set(range(len(rows)))
    col_rows: dict[int, set[int]] = {}
    for r, row in enumerate(rows):
        for a in row:
            col_rows.setdefault(a, set()).add(r)
    while True:
        best: tuple[int, int, int] | None = None
        for a, rs in col_rows.items():
            for r in rs:
                entry = rows[r][a]
                if len(entry) == 1 and abs(next(iter(entry.values()))) == 1:
                    cost = (len(rs) - 1) * (len(rows[r]) - 1)
                    if cost <= max_fill and (best is None or cost < best[0]):
                        best = (cost, a, r)
            if best is not None and best[0] == 0:
                break
        if best is None or len(alive) == 1:
            break
        _, a, p = best
        pivot_row = rows[p]
        ((pe, pc),) = pivot_row[a].items()
        for r in list(col_rows[a]):
            if r == p:
                continue
            target = rows[r]
            # factor = target[a] / pivot: divide by the unit pc * t^pe
            factor = {e - pe: c * pc for e, c in target.pop(a).items()}
            for b, src in pivot_row.items():
                if b == a:
                    continue
                acc = target.get(b)
                if acc is None:
                    acc = {}
                    target[b] = acc
                    col_rows[b].add(r)
                for fe, fc in factor.items():
                    for se, sc in src.items():
                        k = fe + se
                        v = acc.get(k, 0) - fc * sc
                        if v:
                            acc[k] = v
                        else:
                            acc.pop(k, None)
                if not acc:
                    del target[b]
                    col_rows[b].discard(r)
        for b in pivot_row:
            col_rows[b].discard(p)
        del col_rows[a]
        for b in [b for b, rs in col_rows.items() if not rs]:
            del col_rows[b]
        alive.discard(p)
        rows[p] = {}
    return [rows[r] for r in sorted(alive)]


def alexander(code: GaussCode) -> tuple[int, ...]:
    """Normalised Alexander polynomial: coefficients from ``t^0``, symmetric, leading coefficient > 0.

    Exact, in three steps: (1) the Alexander matrix minor (one row and one column deleted) is
    shrunk by exact sparse elimination on unit pivots (:func:`_eliminate_unit_pivots`); (2) each
    row is multiplied by a power of ``t`` to make it a polynomial, and the determinant, a
    polynomial of degree at most the sum of the rows' degrees, is evaluated at that many plus one
    integer points modulo enough primes to exceed twice the bound ``prod(row l1 norms)`` on its
    coefficients; (3) it is interpolated and reconstructed by the Chinese remainder theorem.

    Raises:
        ValueError: if the result is not an Alexander polynomial of a knot (not symmetric, or
            ``|Delta(1)| != 1``), which happens only for codes that are not planar.
    """
    n = code.n
    if n <= 1:
        return (1,)
    rows = _alexander_rows(code)[:-1]
    last_arc = n - 1
    for row in rows:
        row.pop(last_arc, None)
    rows = _eliminate_unit_pivots(rows)
    cols = sorted({a for row in rows for a in row})
    if len(cols) != len(rows):
        raise ValueError("the Alexander matrix is singular: the Gauss code is not a planar knot diagram")
    size = len(rows)
    if size == 0:
        return (1,)
    col_index = {a: i for i, a in enumerate(cols)}
    lows = [min(e for entry in row.values() for e in entry) for row in rows]
    degrees = [
        max(e for entry in row.values() for e in entry) - lo for row, lo in zip(rows, lows, strict=True)
    ]
    n_points = sum(degrees) + 1
    bound = 1
    for row in rows:
        bound *= sum(abs(c) for entry in row.values() for c in entry.values())
    n_primes = 1
    product = _PRIMES[0]
    while product <= 2 * bound:
        n_primes += 1
        if n_primes > len(_PRIMES):
            raise ValueError(f"{n} crossings is too many for the exact Alexander polynomial")
        product *= _PRIMES[n_primes - 1]
    primes = list(_PRIMES[:n_primes])
    coeff = np.zeros((max(degrees) + 1, size, size), dtype=object)
    for i, (row, lo) in enumerate(zip(rows, lows, strict=True)):
        for a, entry in row.items():
            for e, c in entry.items():
                coeff[e - lo, i, col_index[a]] += c
    xs = np.arange(1, n_points + 1, dtype=np.int64)
    mats = []
    mods = []
    for p in primes:
        cp = np.array([[[int(v) % p for v in r] for r in layer] for layer in coeff], dtype=np.int64)
        acc = np.zeros((n_points, size, size), dtype=np.int64)
        power = np.ones(n_points, dtype=np.int64)
        for layer in cp:
            acc = (acc + layer[None] * power[:, None, None]) % p
            power = power * xs % p
        mats.append(acc)
        mods.append(np.full(n_points, p, dtype=np.int64))
    dets = _det_mod_batch(np.concatenate(mats), np.concatenate(mods))
    per_prime = [_interpolate_mod(dets[i * n_points : (i + 1) * n_points], p) for i, p in enumerate(primes)]
    coeffs = [_crt([pp[k] for pp in per_prime], primes) for k in range(n_points)]
    while coeffs and coeffs[-1] == 0:
        coeffs.pop()
    while coeffs and coeffs[0] == 0:
        coeffs.pop(0)
    if not coeffs:
        raise ValueError("the Alexander matrix is singular: the Gauss code is not a planar knot diagram")
    if coeffs[-1] < 0:
        coeffs = [-c for c in coeffs]
    if coeffs != coeffs[::-1] or abs(sum(coeffs)) != 1:
        raise ValueError(f"not a knot's Alexander polynomial ({coeffs}): the Gauss code is not planar")
    return tuple(coeffs)


def alexander_laurent(code: GaussCode) -> Laurent:
    """:func:`alexander` as a :class:`Laurent` in ``t`` (lowest power ``t^0``)."""
    return Laurent(0, alexander(code))


def determinant(code: GaussCode) -> int:
    """Knot determinant ``|Delta(-1)|`` (3 for the trefoil, 5 for the figure-eight)."""
    return abs(sum(c * (-1) ** i for i, c in enumerate(alexander(code))))


# Kauffman bracket --------------------------------------------------------------------------------

_A_PAIRS = ((0, 1), (2, 3))
_B_PAIRS = ((0, 3), (1, 2))


def _loop_factor_powers(k: int) -> list[Laurent]:
    d = Laurent(-2, (-1, 0, 0, 0, -1))  # -A^-2 - A^2
    powers = [Laurent.one()]
    for _ in range(k):
        powers.append(powers[-1] * d)
    return powers


def _decode_counts(counts: dict[tuple[int, int], int], n: int) -> Laurent:
    """``sum count * A^(a - b) * d^(loops - 1)`` over states with ``a`` A-smoothings of ``n``."""
    max_loops = max((loops for _, loops in counts), default=1)
    powers = _loop_factor_powers(max_loops)
    by_loops: dict[int, dict[int, int]] = {}
    for (n_a, loops), c in counts.items():
        if c:
            terms = by_loops.setdefault(loops, {})
            e = 2 * n_a - n
            terms[e] = terms.get(e, 0) + c
    total = Laurent(0, ())
    for loops, terms in by_loops.items():
        total = total + Laurent.from_terms(terms) * powers[loops - 1]
    return total


def bracket_bruteforce(code: GaussCode) -> Laurent:
    """Kauffman bracket by the plain ``2^n`` state sum: the reference the fast version is tested on."""
    n = code.n
    if n == 0:
        return Laurent.one()
    if n > 16:
        raise ValueError(f"the brute-force state sum over 2^{n} states is too slow")
    pd = code.pd()
    counts: dict[tuple[int, int], int] = {}
    for choice in itertools.product((True, False), repeat=n):
        parent = list(range(2 * n))

        def find(x: int, parent: list[int] = parent) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for c, use_a in enumerate(choice):
            ends = pd[c]
            for i, j in _A_PAIRS if use_a else _B_PAIRS:
                ri, rj = find(ends[i]), find(ends[j])
                if ri != rj:
                    parent[ri] = rj
        loops = sum(1 for e in range(2 * n) if find(e) == e)
        key = (sum(choice), loops)
        counts[key] = counts.get(key, 0) + 1
    return _decode_counts(counts, n)


def _processing_order(pd: list[tuple[int, int, int, int]], n: int, tries: int = 8) -> list[int]:
    """An order of the crossings that keeps the processed region's boundary short.

    Greedy: always take the crossing with the most strand ends already on the boundary (so it
    closes the most boundary edges), from several start crossings; keep the order whose boundary
    sizes ``b`` minimise ``sum 2^b`` (a proxy for the number of partial states).
    """
    ends_at: dict[int, list[int]] = {}
    for c, ends in enumerate(pd):
        for e in ends:
            ends_at.setdefault(e, []).append(c)
    neighbours = []
    for c, ends in enumerate(pd):
        nb = []
        for e in ends:
            a, b = ends_at[e]
            other = b if a == c else a
            if other != c:
                nb.append(other)
        neighbours.append(nb)
    starts = sorted(range(n), key=lambda c: -len(set(neighbours[c])))[: min(n, tries)]
    best_order: list[int] = []
    best_cost = float("inf")
    for start in starts:
        done = [False] * n
        touch = [0] * n
        order = []
        boundary = 0
        cost = 0.0
        current = start
        for _ in range(n):
            done[current] = True
            order.append(current)
            closing = touch[current]
            loops = 4 - len(neighbours[current])
            boundary += 4 - loops - 2 * closing
            cost += 2.0**boundary
            for other in neighbours[current]:
                if not done[other]:
                    touch[other] += 1
            if len(order) == n:
                break
            best_next, best_key = -1, None
            for c in range(n):
                if not done[c]:
                    key = (touch[c], -len(neighbours[c]))
                    if best_key is None or key > best_key:
                        best_next, best_key = c, key
            current = best_next
            if cost >= best_cost:
                break
        if len(order) == n and cost < best_cost:
            best_cost, best_order = cost, order
    return best_order


MAX_STATES = 20_000
"""Default cap on the partial states the bracket keeps at once (each holds ~``n^3`` bits)."""


def kauffman_bracket(code: GaussCode, max_states: int = MAX_STATES) -> Laurent:
    """Kauffman bracket ``<K>`` in ``A`` by a dynamic programme over boundary matchings.

    The crossings are added one at a time (:func:`_processing_order`). The strands already
    processed form a tangle whose loose ends lie on the boundary edges (edges with one end done);
    a partial state is the way its smoothings pair those ends up, and all partial states with the
    same pairing are summed. The cost is the number of distinct pairings, which stays small when
    every new crossing is next to the processed region, instead of ``2^n``.

    Weights are packed into one Python integer per pairing: the count of partial states with
    ``a`` A-smoothings and ``l`` closed loops sits in bit field ``a + (n + 1) * l``. All counts are
    non-negative and below ``2^n``, so fields never overflow into each other and an A-smoothing or
    a closed loop is a shift.

    Diagrams of 30 crossings take milliseconds; the number of states grows with the length of the
    boundary, so very large diagrams (many tens of crossings that do not simplify) get slow.

    Raises:
        ValueError: if more than ``max_states`` partial states would be needed at once.
    """
    n = code.n
    if n == 0:
        return Laurent.one()
    pd = code.pd()
    order = _processing_order(pd, n)
    width = n + 2
    loop_shift = (n + 1) * width
    states: dict[tuple[int, ...], int] = {(): 1}
    boundary: list[int] = []
    for c in order:
        ends = pd[c]
        pos = {e: i for i, e in enumerate(boundary)}
        at_c = set(ends)
        kept = [i for i, e in enumerate(boundary) if e not in at_c]
        remap = [-1] * len(boundary)
        for new_i, old_i in enumerate(kept):
            remap[old_i] = new_i
        new_edges: list[int] = []
        slot_new_index = [-1] * 4
        slot_old_pos = [-1] * 4
        slot_loop_mate = [-1] * 4
        for j, e in enumerate(ends):
            if e in pos:
                slot_old_pos[j] = pos[e]
            else:
                others = [jj for jj in range(4) if jj != j and ends[jj] == e]
                if others:
                    slot_loop_mate[j] = others[0]
                else:
                    slot_new_index[j] = len(kept) + len(new_edges)
                    new_edges.append(e)
        old_slots = [j for j in range(4) if slot_old_pos[j] >= 0]
        slot_of_pos = {slot_old_pos[j]: j for j in old_slots}
        new_boundary = [boundary[i] for i in kept] + new_edges
        tail = [-1] * len(new_edges)
        new_states: dict[tuple[int, ...], int] = {}
        for pairs, shift_a in ((_A_PAIRS, width), (_B_PAIRS, 0)):
            mate = [0] * 4
            for i, j in pairs:
                mate[i], mate[j] = j, i
            cache: dict[tuple[int, ...], tuple[list[tuple[int, int]], int]] = {}
            for key, weight in states.items():
                local = tuple(key[slot_old_pos[j]] for j in old_slots)
                hit = cache.get(local)
                if hit is None:
                    hit = _walk(local, old_slots, slot_of_pos, slot_loop_mate, slot_new_index, remap, mate)
                    cache[local] = hit
                links, loops = hit
                nk = [remap[key[i]] for i in kept] + tail
                for a, b in links:
                    nk[a] = b
                    nk[b] = a
                nkt = tuple(nk)
                w = weight << (shift_a + loops * loop_shift)
                prev = new_states.get(nkt)
                new_states[nkt] = w if prev is None else prev + w
        if len(new_states) > max_states:
            raise ValueError(
                f"the diagram is too complex for the Jones polynomial: more than {max_states} partial "
                f"states on a boundary of {len(new_boundary)} strands ({n} crossings)"
            )
        states = new_states
        boundary = new_boundary
    (total,) = states.values()
    mask = (1 << width) - 1
    counts: dict[tuple[int, int], int] = {}
    field = 0
    while total:
        c = total & mask
        if c:
            counts[(field % (n + 1), field // (n + 1))] = c
        total >>= width
        field += 1
    return _decode_counts(counts, n)


def _walk(
    local: tuple[int, ...],
    old_slots: list[int],
    slot_of_pos: dict[int, int],
    slot_loop_mate: list[int],
    slot_new_index: list[int],
    remap: list[int],
    mate: list[int],
) -> tuple[list[tuple[int, int]], int]:
    """Join the four strand ends of a crossing to the boundary pairing; see :func:`kauffman_bracket`.

    ``local[i]`` is the boundary position paired (through the processed tangle) with old slot
    ``old_slots[i]``. Returns the new pairs of boundary indices and the number of closed loops.
    """
    # edge link of each slot: ("slot", s) continues through another slot of this crossing,
    # ("end", index) stops at a boundary index of the new boundary.
    link_slot = [-1] * 4
    link_end = [-1] * 4
    for i, j in enumerate(old_slots):
        q = local[i]
        if q in slot_of_pos:
            link_slot[j] = slot_of_pos[q]
        else:
            link_end[j] = remap[q]
    for j in range(4):
        if slot_loop_mate[j] >= 0:
            link_slot[j] = slot_loop_mate[j]
        elif slot_new_index[j] >= 0:
            link_end[j] = slot_new_index[j]
    seen = [False] * 4
    links: list[tuple[int, int]] = []
    for j in range(4):
        if link_end[j] < 0 or seen[j]:
            continue
        seen[j] = True
        s = mate[j]
        while True:
            seen[s] = True
            if link_end[s] >= 0:
                links.append((link_end[j], link_end[s]))
                break
            t = link_slot[s]
            seen[t] = True
            s = mate[t]
    loops = 0
    for j in range(4):
        if seen[j]:
            continue
        loops += 1
        s = j
        while not seen[s]:
            seen[s] = True
            t = mate[s]
            seen[t] = True
            s = link_slot[t]
    return links, loops


def jones_from_bracket(bracket: Laurent, writhe: int) -> Laurent:
    """``V(t) = (-A^3)^(-w) <K>`` with ``A = t^(-1/4)``."""
    f = bracket.shift(-3 * writhe) * (-1 if writhe % 2 else 1)
    terms = {}
    for e, c in f.terms().items():
        if e % 4:
            raise ValueError("bracket exponents are not a multiple of 4 apart: not a knot diagram")
        terms[-e // 4] = c
    return Laurent.from_terms(terms)


def jones(code: GaussCode) -> Laurent:
    """Jones polynomial in ``t`` (right-handed trefoil: ``t + t^3 - t^4``)."""
    return jones_from_bracket(kauffman_bracket(code), code.writhe)
