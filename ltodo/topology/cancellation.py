"""Crossing cancellation (appendix 7.3.3): Reidemeister I and II on the crossing sequence.

Given the corrected sequence ``X`` of crossing visits of one open cable in trace order,
:func:`cancel` removes, until none is left:

* **R1**: two consecutive visits ``c_i, c_{i+1}`` of the *same* crossing (a curl whose loop has no
  other crossing). Valid whatever the labels say.
* **R2**: two consecutive visits ``c_i, c_{i+1}`` of two *different* crossings ``a, b`` that are both
  over (or both under), whose other visits are also consecutive (in either order) and both under
  (respectively both over): one strand lies entirely on top of the other across the bigon, so the
  four visits go.

The moves alternate as in the appendix: all available R1 cancellations first (a stack pass, so a
cascade of nested curls goes at once), then the first R2 cancellation from the start of the
sequence, then R1 again, until no move applies; the result ``X'`` is what remains.

Fixes relative to the reference implementation (handloom-notes section 4): the R2 rule checks the
labels of the *partner* pair too instead of assuming they are opposite (so it is safe on uncorrected
labels), R1 matches crossings by id rather than by bit-identical pixel, and the result keeps each
visit's index into the *input* sequence (:attr:`Cancellation.kept`), so ranges found later map back
to the input without misalignment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from ltodo.topology.crossing import visits_by_id


class _Labelled(Protocol):
    id: int
    over: bool


@dataclass(frozen=True)
class Move:
    """One cancellation: ``kind`` is ``"R1"`` or ``"R2"``; ``removed`` are input indices."""

    kind: str
    removed: tuple[int, ...]


@dataclass(frozen=True)
class Cancellation:
    """The sequence ``X'`` after cancellation.

    Attributes:
        kept: indices into the input sequence of the visits that remain, increasing.
        crossings: those visits (the input objects themselves).
        moves: the cancellations, in the order they were applied.
    """

    kept: tuple[int, ...]
    crossings: tuple[_Labelled, ...]
    moves: tuple[Move, ...]

    def __len__(self) -> int:
        return len(self.kept)


def _r1_pass(seq: list[int], ids: Sequence[int], moves: list[Move]) -> list[int]:
    stack: list[int] = []
    for k in seq:
        if stack and ids[stack[-1]] == ids[k]:
            moves.append(Move("R1", (stack.pop(), k)))
        else:
            stack.append(k)
    return stack


def _first_r2(seq: list[int], ids: Sequence[int], over: Sequence[bool]) -> tuple[int, int, int, int] | None:
    pos = {}
    for p, k in enumerate(seq):
        pos.setdefault(ids[k], []).append(p)
    for p in range(len(seq) - 1):
        i, j = seq[p], seq[p + 1]
        a, b = ids[i], ids[j]
        if a == b or over[i] != over[j]:
            continue
        pa = next(q for q in pos[a] if q != p)
        pb = next(q for q in pos[b] if q != p + 1)
        if abs(pa - pb) != 1:
            continue
        if over[seq[pa]] == over[i] or over[seq[pb]] == over[i]:
            continue
        return p, p + 1, pa, pb
    return None


def cancel(crossings: Sequence[_Labelled]) -> Cancellation:
    """Cancel R1 and R2 pairs repeatedly (see the module docstring); returns ``X'`` with input indices.

    Args:
        crossings: visits in trace order with ``id`` and ``over`` (e.g. :class:`Crossing`); each id
            must occur exactly twice.

    Raises:
        ValueError: if an id does not occur exactly twice.

    >>> from ltodo.topology.crossing import Crossing
    >>> seq = [Crossing(0, True), Crossing(1, True), Crossing(1, False), Crossing(0, False)]
    >>> cancel(seq).kept   # a curl (1) inside a curl (0)
    ()
    """
    visits_by_id(crossings)  # type: ignore[arg-type]
    ids = [c.id for c in crossings]
    over = [bool(c.over) for c in crossings]
    seq = list(range(len(crossings)))
    moves: list[Move] = []
    while True:
        seq = _r1_pass(seq, ids, moves)
        hit = _first_r2(seq, ids, over)
        if hit is None:
            break
        drop = {seq[p] for p in hit}
        moves.append(Move("R2", tuple(sorted(drop))))
        seq = [k for k in seq if k not in drop]
    return Cancellation(tuple(seq), tuple(crossings[k] for k in seq), tuple(moves))
