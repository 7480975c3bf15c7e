"""The cable-state pipeline of issue 5, from traces (and over/under probabilities) to knots and grasps.

::

    traces --crossings_from_traces--> visits --classifier--> p_over --correct_crossings--> X
      X --analyze_knots--> X', potential knots, exact verdict --cage_pinch_points--> pinch, cage

:func:`analyze_traces` runs it for one cable of interest; the over/under probabilities come from an
:class:`OverUnderClassifier` (the trained CNN of :mod:`ltodo.topology.classifier`) or are given
directly, so the pipeline is usable (and tested) without a model. :func:`analyze_crossings` starts
from an already labelled sequence.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ltodo.topology.correction import correct_crossings
from ltodo.topology.crossing import Crossing
from ltodo.topology.grasps import Grasp, GraspParameters, cage_pinch_points, rasterize_traces
from ltodo.topology.knots import KnotAnalysis, analyze_knots
from ltodo.topology.trace_crossings import CrossingParameters, TraceVisit, crossings_from_traces


class OverUnderClassifier(Protocol):
    """Anything that says, per crossing visit, how likely its strand is on top.

    ``p_over(image, trace, visits)`` gets the ``(H, W, C)`` image (or ``None``), the visit's
    ``(N, 2)`` trace and the visits of that trace, and returns one probability per visit.
    """

    def p_over(self, image: np.ndarray | None, trace: np.ndarray, visits: Sequence[TraceVisit]) -> np.ndarray:
        """Probability that each visit is over, shape ``(len(visits),)``."""
        ...


@dataclass(frozen=True)
class CableState:
    """The state of the cable of interest.

    Attributes:
        visits: the geometric visits of every trace (``crossings_from_traces``).
        crossings: the labelled, corrected self-crossing visits of the cable of interest (``X``).
        analysis: cancellation, potential knots and exact verdicts on ``X``.
        grasps: ``(pinch, cage)`` for the first knot in ``analysis.knots``; ``None`` without a knot
            or without a trace to place them on.
    """

    visits: tuple[tuple[TraceVisit, ...], ...]
    crossings: tuple[Crossing, ...]
    analysis: KnotAnalysis
    grasps: tuple[Grasp, Grasp] | None


ProbabilitySource = Sequence[float] | Callable[[Sequence[TraceVisit]], Sequence[float]] | OverUnderClassifier


def analyze_crossings(
    crossings: Sequence[Crossing],
    trace: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    grasp_params: GraspParameters | None = None,
    other_crossings: np.ndarray | None = None,
    correct: bool = True,
) -> CableState:
    """Correction (two visits combined into one posterior), knots and grasps from labelled visits.

    With ``correct`` (the default, for per-visit classifier outputs) the labels are re-derived by
    :func:`~ltodo.topology.correction.correct_crossings` from each visit's ``over`` and
    ``confidence`` (a consistent pair keeps its labels and gets the combined posterior as confidence;
    a contradictory pair is resolved). Pass ``correct=False`` for a sequence that is already
    corrected: correcting twice would count the evidence twice. Grasps need the ``trace`` (and use
    ``mask``, or a mask drawn from the trace when it is ``None``).
    """
    fixed = correct_crossings(crossings) if correct else tuple(crossings)
    analysis = analyze_knots(fixed)
    grasps = None
    if trace is not None and analysis.knots:
        pts = np.asarray(trace, dtype=float)
        if mask is None:
            size = np.ceil(pts.max(axis=0)).astype(int) + 21
            mask = rasterize_traces([pts], (int(size[1]), int(size[0])))
        grasps = cage_pinch_points(pts, mask, fixed, analysis.knots[0], grasp_params, other_crossings)
    return CableState((), fixed, analysis, grasps)


def analyze_traces(
    traces: Sequence[np.ndarray],
    p_over: ProbabilitySource,
    cable: int = 0,
    image: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    crossing_params: CrossingParameters | None = None,
    grasp_params: GraspParameters | None = None,
) -> CableState:
    """The state of cable ``cable`` among the traced cables.

    Args:
        traces: one ``(N_i, 2)`` pixel polyline per cable.
        p_over: over probabilities of the cable's *self-crossing* visits in trace order: a sequence,
            a function of those visits, or an :class:`OverUnderClassifier` (given ``image``).
        mask: cable mask for graspability; drawn from all traces when ``None``.

    Crossings with other cables do not enter the knot analysis of this cable (it is closed above on
    its own, appendix 7.3.1); they are kept away from when grasping.
    """
    visits = crossings_from_traces(traces, crossing_params)
    if not 0 <= cable < len(visits):
        raise ValueError(f"cable {cable} is not one of the {len(visits)} traces")
    own = [v for v in visits[cable] if v.other_cable == cable]
    others = np.array([v.xy for v in visits[cable] if v.other_cable != cable], dtype=float).reshape(-1, 2)
    trace = np.asarray(traces[cable], dtype=float)
    if hasattr(p_over, "p_over"):
        probs = p_over.p_over(image, trace, own)  # type: ignore[union-attr]
    elif callable(p_over):
        probs = p_over(own)
    else:
        probs = p_over
    labelled = correct_crossings(own, probs)
    if mask is None:
        every = np.concatenate([np.asarray(t, dtype=float) for t in traces])
        size = np.ceil(every.max(axis=0)).astype(int) + 21
        mask = rasterize_traces(traces, (int(size[1]), int(size[0])))
    state = analyze_crossings(labelled, trace, mask, grasp_params, others, correct=False)
    return CableState(visits, state.crossings, state.analysis, state.grasps)
