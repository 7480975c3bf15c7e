"""Signed Gauss codes: the combinatorial data of a knot diagram, and its planar structure.

A closed knot diagram with ``n`` crossings is, for every purpose here, the sequence of its ``2n``
crossing visits in trace order (which crossing, over or under) plus the sign of each crossing. That
is a *signed Gauss code*. Geometry is not needed for the invariants, but the *planar structure* is:
the sign and the over/under flag fix the counter-clockwise order of the four strand ends at every
crossing, so the code determines the faces of the drawing. Counting faces (Euler: ``F = n + 2``)
tells a real planar diagram from an inconsistent ("virtual") code, and the faces are what closing an
open cable above everything, and the Reidemeister moves in :mod:`ltodo.topology.simplify`, work on.

Conventions (used throughout :mod:`ltodo.topology`):

* Edge ``k`` runs from visit ``k`` to visit ``k + 1`` (mod ``2n``).
* Sign: ``+1`` (right-handed) when, seen from above (z towards the viewer, x right, y up), the under
  strand passes from right to left under the over strand: ``sign = sign(cross(h_over, h_under))``
  for the two headings. All crossings of the usual right-handed trefoil are ``+1``.
* PD convention (as in KnotTheory/KnotInfo): a crossing is the 4-tuple of edges met counter-clockwise
  starting at the incoming under edge: ``(u_in, o_out, u_out, o_in)`` if positive and
  ``(u_in, o_in, u_out, o_out)`` if negative.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class GaussCode:
    """A closed knot diagram as a signed Gauss code.

    Attributes:
        crossing: crossing id of each visit in trace order, ``2n`` entries with values ``0..n-1``,
            each id exactly twice.
        over: whether each visit passes over; the two visits of a crossing differ.
        signs: sign (+1 / -1) of each crossing, indexed by crossing id.

    Planarity is not checked on construction (it costs a face count); call :meth:`is_planar`.

    >>> trefoil = GaussCode((0, 1, 2, 0, 1, 2), (True, False, True, False, True, False), (1, 1, 1))
    >>> trefoil.n, trefoil.writhe, trefoil.is_planar()
    (3, 3, True)
    """

    crossing: tuple[int, ...]
    over: tuple[bool, ...]
    signs: tuple[int, ...]
    _over_visit: tuple[int, ...] = field(init=False, repr=False, compare=False)
    _under_visit: tuple[int, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        crossing = tuple(int(c) for c in self.crossing)
        over = tuple(bool(o) for o in self.over)
        signs = tuple(int(s) for s in self.signs)
        object.__setattr__(self, "crossing", crossing)
        object.__setattr__(self, "over", over)
        object.__setattr__(self, "signs", signs)
        n = len(signs)
        if len(crossing) != 2 * n or len(over) != 2 * n:
            raise ValueError(
                f"a Gauss code with {n} signs needs {2 * n} visits, "
                f"got {len(crossing)} ids and {len(over)} flags"
            )
        if any(s not in (1, -1) for s in signs):
            raise ValueError(f"crossing signs must be +1 or -1, got {sorted(set(signs))}")
        over_visit = [-1] * n
        under_visit = [-1] * n
        for k, (c, o) in enumerate(zip(crossing, over, strict=True)):
            if not 0 <= c < n:
                raise ValueError(f"visit {k}: crossing id {c} outside 0..{n - 1}")
            slot = over_visit if o else under_visit
            if slot[c] != -1:
                kind = "over" if o else "under"
                raise ValueError(f"crossing {c} is visited {kind} twice (visits {slot[c]} and {k})")
            slot[c] = k
        object.__setattr__(self, "_over_visit", tuple(over_visit))
        object.__setattr__(self, "_under_visit", tuple(under_visit))

    # basic data ------------------------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of crossings."""
        return len(self.signs)

    @property
    def writhe(self) -> int:
        """Sum of the crossing signs (changes under Reidemeister I only)."""
        return sum(self.signs)

    def over_visit(self, c: int) -> int:
        return self._over_visit[c]

    def under_visit(self, c: int) -> int:
        return self._under_visit[c]

    def partner(self, k: int) -> int:
        """The other visit of the crossing met at visit ``k``."""
        c = self.crossing[k]
        return self._under_visit[c] if self.over[k] else self._over_visit[c]

    def pd(self) -> list[tuple[int, int, int, int]]:
        """PD code: per crossing, its four edges counter-clockwise from the incoming under edge."""
        m = 2 * self.n
        out = []
        for c in range(self.n):
            ko, ku = self._over_visit[c], self._under_visit[c]
            ui, uo, oi, oo = (ku - 1) % m, ku, (ko - 1) % m, ko
            out.append((ui, oo, uo, oi) if self.signs[c] > 0 else (ui, oi, uo, oo))
        return out

    # transformations -------------------------------------------------------------------------------

    def mirror(self) -> GaussCode:
        """Mirror image through the table plane (z -> -z): over/under swapped, every sign negated."""
        return GaussCode(self.crossing, tuple(not o for o in self.over), tuple(-s for s in self.signs))

    def reverse(self) -> GaussCode:
        """The same diagram traced the other way (signs do not change when both strands reverse)."""
        return GaussCode(self.crossing[::-1], self.over[::-1], self.signs).canonical()

    def canonical(self) -> GaussCode:
        """Renumber crossings 0, 1, ... in order of first visit."""
        new_id: dict[int, int] = {}
        for c in self.crossing:
            if c not in new_id:
                new_id[c] = len(new_id)
        signs = [0] * self.n
        for old, new in new_id.items():
            signs[new] = self.signs[old]
        return GaussCode(tuple(new_id[c] for c in self.crossing), self.over, tuple(signs))

    def without(self, removed: set[int] | frozenset[int]) -> GaussCode:
        """Delete the given crossings (both visits) and renumber the rest by first visit."""
        keep = [k for k, c in enumerate(self.crossing) if c not in removed]
        ids = [self.crossing[k] for k in keep]
        new_id: dict[int, int] = {}
        for c in ids:
            if c not in new_id:
                new_id[c] = len(new_id)
        signs = [0] * len(new_id)
        for old, new in new_id.items():
            signs[new] = self.signs[old]
        return GaussCode(tuple(new_id[c] for c in ids), tuple(self.over[k] for k in keep), tuple(signs))

    # planar structure ------------------------------------------------------------------------------

    def faces(self) -> tuple[list[int], int]:
        """Faces of the drawing: ``(face of each dart, number of faces)``.

        Dart ``2k`` is edge ``k`` traversed forwards, dart ``2k + 1`` backwards; the face of a dart is
        the face on its left. A crossing-free circle has two faces (inside and outside).
        """
        return _trace_faces(self.crossing, self.over, self.signs, closed=True)

    def is_planar(self) -> bool:
        """True when the code is drawable in the plane (Euler: ``F = n + 2`` faces)."""
        if self.n == 0:
            return True
        return self.faces()[1] == self.n + 2


def _visit_darts(k: int, n_visits: int, closed: bool) -> tuple[int, int]:
    """(incoming dart, outgoing dart) at visit ``k``; see :func:`_trace_faces` for the numbering."""
    if closed:
        return 2 * ((k - 1) % n_visits) + 1, 2 * k
    return 2 * k + 1, 2 * (k + 1)


def _trace_faces(
    crossing: Sequence[int], over: Sequence[bool], signs: Sequence[int], closed: bool
) -> tuple[list[int], int]:
    """Orbits of ``dart -> rotation_predecessor(opposite dart)``: the faces, each on its darts' left.

    Closed: edge ``k`` runs from visit ``k`` to ``k + 1`` (mod ``2n``). Open (a cable with two free
    ends): edge ``j`` runs from visit ``j - 1`` to visit ``j`` for ``j = 0..2n``, where visit ``-1``
    is the start point and visit ``2n`` the end point; the ends are degree-one vertices. Dart
    ``2j`` leaves the tail of edge ``j`` forwards, dart ``2j + 1`` leaves its head backwards.
    """
    m = len(crossing)
    n = len(signs)
    n_darts = 2 * m if closed else 2 * (m + 1)
    if n_darts == 0:
        return [], 2
    prev_ccw = list(range(n_darts))  # degree-one vertices: the predecessor of a dart is itself
    over_v = [-1] * n
    under_v = [-1] * n
    for k, (c, o) in enumerate(zip(crossing, over, strict=True)):
        (over_v if o else under_v)[c] = k
    for c in range(n):
        oi, oo = _visit_darts(over_v[c], m, closed)
        ui, uo = _visit_darts(under_v[c], m, closed)
        ring = (oo, uo, oi, ui) if signs[c] > 0 else (oo, ui, oi, uo)  # counter-clockwise
        for a in range(4):
            prev_ccw[ring[a]] = ring[a - 1]
    face = [-1] * n_darts
    count = 0
    for start in range(n_darts):
        if face[start] != -1:
            continue
        d = start
        while face[d] == -1:
            face[d] = count
            d = prev_ccw[d ^ 1]
        count += 1
    return face, count


def open_code_is_planar(crossing: Sequence[int], over: Sequence[bool], signs: Sequence[int]) -> bool:
    """True when the crossing sequence of an open cable (two free ends) is drawable in the plane."""
    n = len(signs)
    return _trace_faces(crossing, over, signs, closed=False)[1] == n + 1


def close_open_code(
    crossing: Sequence[int], over: Sequence[bool], signs: Sequence[int]
) -> tuple[GaussCode, tuple[int, ...]]:
    """Close an open cable's crossing sequence by an arc above everything, without geometry.

    An arc high above the table can be moved anywhere above without changing the knot, so any
    planar route from the end point to the start point gives the same knot; this takes the route
    through the fewest faces (breadth-first search in the dual graph). Each edge it passes gets a
    new crossing, over for the closing arc. Crossing the edge from its left face to its right face
    is a positive crossing (the closing arc travels from the end back to the start).

    Returns the closed code and, per visit of it, the index of the input visit it came from, or -1
    for the visits of the new crossings (the under visit lies on the cable, the over visit on the
    closing arc, which comes after the last input visit).

    Raises:
        ValueError: if the open sequence is not drawable in the plane.
    """
    m = len(crossing)
    n = len(signs)
    face, n_faces = _trace_faces(crossing, over, signs, closed=False)
    if n_faces != n + 1:
        raise ValueError(
            "the crossing sequence cannot be drawn in the plane as one open cable "
            f"({n_faces} faces, expected {n + 1}): some over/under flags or headings are inconsistent"
        )
    start_face = face[0]
    end_face = face[2 * m + 1]
    # dual graph over the inner edges j = 1..m-1
    adjacency: dict[int, list[tuple[int, int, int]]] = {}
    for j in range(1, m):
        left, right = face[2 * j], face[2 * j + 1]
        if left != right:
            adjacency.setdefault(left, []).append((right, j, +1))
            adjacency.setdefault(right, []).append((left, j, -1))
    came: dict[int, tuple[int, int, int]] = {end_face: (-1, -1, 0)}
    queue = deque([end_face])
    while queue and start_face not in came:
        f = queue.popleft()
        for g, j, s in adjacency.get(f, ()):
            if g not in came:
                came[g] = (f, j, s)
                queue.append(g)
    path: list[tuple[int, int]] = []  # (edge, sign) from the end point to the start point
    f = start_face
    while f != end_face:
        prev, j, s = came[f]
        path.append((j, s))
        f = prev
    path.reverse()
    new_on_edge = {j: n + i for i, (j, _) in enumerate(path)}
    out_c: list[int] = []
    out_o: list[bool] = []
    origin: list[int] = []
    for k in range(m):
        out_c.append(crossing[k])
        out_o.append(over[k])
        origin.append(k)
        if k + 1 in new_on_edge:  # edge k+1 runs from visit k to visit k+1
            out_c.append(new_on_edge[k + 1])
            out_o.append(False)
            origin.append(-1)
    for i in range(len(path)):
        out_c.append(n + i)
        out_o.append(True)
        origin.append(-1)
    code = GaussCode(tuple(out_c), tuple(out_o), tuple(signs) + tuple(s for _, s in path))
    return code, tuple(origin)


# Dowker-Thistlethwaite codes ---------------------------------------------------------------------


def dt_unsigned(dt: Sequence[int]) -> tuple[tuple[int, ...], tuple[bool, ...]]:
    """Crossing ids and over flags of the visits of a DT code (labels 1..2n are visits 0..2n-1).

    Crossing ``i`` pairs odd label ``2i + 1`` with ``|dt[i]|``. A positive even entry means the odd
    label passes under (the usual convention up to mirror image, which the caller ignores or fixes).
    """
    n = len(dt)
    labels = [abs(int(a)) for a in dt]
    if sorted(labels) != list(range(2, 2 * n + 1, 2)):
        raise ValueError(
            f"DT code {tuple(dt)} must be a permutation of the even labels 2..{2 * n} (with signs)"
        )
    crossing = [0] * (2 * n)
    over = [False] * (2 * n)
    for i, a in enumerate(dt):
        odd, even = 2 * i, abs(int(a)) - 1
        crossing[odd] = crossing[even] = i
        over[odd] = a < 0
        over[even] = a > 0
    return tuple(crossing), tuple(over)


def planar_sign_assignments(crossing: Sequence[int], over: Sequence[bool]) -> list[tuple[int, ...]]:
    """Every sign vector (first sign +1) that makes the code planar; for small codes only (2^(n-1))."""
    n = len(crossing) // 2
    if n > 16:
        raise ValueError(f"sign search is exponential; {n} crossings is too many")
    found = []
    for rest in itertools.product((1, -1), repeat=max(n - 1, 0)):
        signs = (1, *rest)[:n]
        if GaussCode(tuple(crossing), tuple(over), signs).is_planar():
            found.append(signs)
    return found


def from_dt(dt: Sequence[int]) -> GaussCode:
    """The planar signed Gauss code of a DT code (one of the two mirror-image realisations).

    The DT code fixes which visits meet and over/under; the signs are the ones that make the code
    planar. For prime diagrams there are exactly two, mirror images of each other; this returns the
    one whose first crossing is positive.
    """
    crossing, over = dt_unsigned(dt)
    signs = planar_sign_assignments(crossing, over)
    if not signs:
        raise ValueError(f"DT code {tuple(dt)} has no planar realisation")
    return GaussCode(crossing, over, signs[0])
