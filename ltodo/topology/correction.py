"""Probabilistic crossing correction: one consistent over/under label per crossing from two visits.

The classifier looks at each visit of a crossing separately and returns ``p`` = P(this visit is
over). Exactly one of the two visits is over, so under independence of the two readings::

    P(A over | both readings) = pA (1 - pB) / (pA (1 - pB) + (1 - pA) pB)

:func:`posterior_over` computes it; :func:`correct_crossings` labels the more probable assignment
(A over and B under when the posterior is ``>= 0.5``; a tie therefore puts the *first* visit in the
sequence on top) and gives *both* visits ``confidence = max(P, 1 - P)``, the posterior probability
that the crossing's labels are right. The reference implementation makes the same decision (it
reduces to comparing the two confidences) but copies the stronger visit's confidence instead of
storing the posterior, and only acts when the two labels agree.

Probabilities are clipped to ``[1e-9, 1 - 1e-9]`` so two contradictory certainties (``pA = pB = 1``)
give a posterior of 0.5 instead of 0/0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from ltodo.topology.crossing import Crossing, visits_by_id

_EPS = 1e-9


class _VisitLike(Protocol):
    id: int
    xy: tuple[float, float]
    heading: tuple[float, float]


def posterior_over(p_a: float, p_b: float) -> float:
    """P(visit A is over) given both visits' independent probabilities of being over.

    >>> round(posterior_over(0.9, 0.2), 4)
    0.973
    >>> posterior_over(0.7, 0.7)
    0.5
    """
    for name, p in (("p_a", p_a), ("p_b", p_b)):
        if not (isinstance(p, (int, float, np.floating)) and 0.0 <= p <= 1.0):
            raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
    a = min(max(float(p_a), _EPS), 1 - _EPS)
    b = min(max(float(p_b), _EPS), 1 - _EPS)
    num = a * (1 - b)
    return num / (num + (1 - a) * b)


def p_over_from_label(over: bool, confidence: float) -> float:
    """A visit's probability of being over from a hard label and its confidence (``[0.5, 1]`` or any
    probability of the label being right): ``confidence`` if over, else ``1 - confidence``."""
    if not (isinstance(confidence, (int, float)) and 0.0 <= confidence <= 1.0):
        raise ValueError(f"confidence must be in [0, 1], got {confidence!r}")
    return float(confidence) if over else 1.0 - float(confidence)


def correct_crossings(
    visits: Sequence[_VisitLike], p_over: Sequence[float] | None = None
) -> tuple[Crossing, ...]:
    """Consistent over/under labels with posterior confidences, in the given (trace) order.

    Args:
        visits: crossing visits in trace order, each id exactly twice: :class:`TraceVisit`
            (``ltodo.topology.trace_crossings``) or :class:`Crossing` records; ``xy``, ``heading``,
            ``index``/``trace_index`` and ``cable`` are carried over when present.
        p_over: per-visit probability of being over; when ``None`` it is read from each visit's
            ``p_over`` attribute, or for :class:`Crossing` from ``over`` and ``confidence``
            (:func:`p_over_from_label`).

    Raises:
        ValueError: if an id does not occur exactly twice, a probability is missing or outside
            ``[0, 1]``, or the lengths differ.
    """
    n = len(visits)
    if p_over is None:
        probs = []
        for k, v in enumerate(visits):
            p = getattr(v, "p_over", None)
            if p is None and isinstance(v, Crossing):
                p = p_over_from_label(v.over, v.confidence)
            if p is None:
                raise ValueError(f"visit {k} (crossing {v.id}) has no over/under probability")
            probs.append(float(p))
    else:
        probs = [float(p) for p in np.asarray(p_over, dtype=float).reshape(-1)]
        if len(probs) != n:
            raise ValueError(f"got {len(probs)} probabilities for {n} visits")
    for k, p in enumerate(probs):
        if not (0.0 <= p <= 1.0):
            raise ValueError(f"visit {k}: probability of being over must be in [0, 1], got {p}")
    where = visits_by_id(visits)  # type: ignore[arg-type]
    over = [False] * n
    conf = [0.5] * n
    for a, b in where.values():
        post = posterior_over(probs[a], probs[b])
        a_over = post >= 0.5
        over[a], over[b] = a_over, not a_over
        conf[a] = conf[b] = max(post, 1.0 - post)
    out = []
    for k, v in enumerate(visits):
        index = getattr(v, "index", getattr(v, "trace_index", math.nan))
        out.append(
            Crossing(
                id=int(v.id),
                over=over[k],
                confidence=conf[k],
                xy=tuple(map(float, v.xy)),  # type: ignore[arg-type]
                heading=tuple(map(float, v.heading)),  # type: ignore[arg-type]
                trace_index=float(index),
                cable=int(getattr(v, "cable", 0)),
            )
        )
    return tuple(out)
