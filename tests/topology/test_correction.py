"""Probabilistic crossing correction: the two-visit posterior and consistent labels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ltodo.topology.correction import correct_crossings, p_over_from_label, posterior_over
from ltodo.topology.crossing import Crossing
from ltodo.topology.trace_crossings import crossings_from_trace, with_probabilities

Z = np.array([[0.0, 0], [100, 100], [100, 0], [0, 100]])


@pytest.mark.parametrize(
    ("pa", "pb"), list(itertools.product([0.0, 0.1, 0.3, 0.5, 0.8, 0.99, 1.0], repeat=2))
)
def test_posterior_formula_and_symmetry(pa, pb):
    post = posterior_over(pa, pb)
    assert 0.0 <= post <= 1.0
    assert posterior_over(pb, pa) == pytest.approx(1 - post)  # B over is the complement
    den = pa * (1 - pb) + (1 - pa) * pb
    if den > 1e-6:
        assert post == pytest.approx(pa * (1 - pb) / den, abs=1e-6)


def test_posterior_examples():
    assert posterior_over(0.9, 0.2) == pytest.approx(0.72 / 0.74)
    assert posterior_over(0.7, 0.7) == 0.5
    assert posterior_over(1.0, 1.0) == 0.5  # contradictory certainties: no 0/0
    assert posterior_over(0.5, 0.5) == 0.5
    with pytest.raises(ValueError, match="p_b"):
        posterior_over(0.5, 1.2)


def test_labels_are_consistent_and_confidence_is_the_posterior():
    visits = crossings_from_trace(Z)
    a, b = correct_crossings(visits, [0.6, 0.9])  # both say "over": B is surer
    assert (a.over, b.over) == (False, True)
    post_b = posterior_over(0.9, 0.6)
    assert a.confidence == b.confidence == pytest.approx(post_b)
    assert a.trace_index == pytest.approx(0.5) and b.xy == pytest.approx((50, 50))


def test_agreeing_readings_reinforce_each_other():
    a, b = correct_crossings(crossings_from_trace(Z), [0.8, 0.3])
    assert a.over and not b.over
    # the reference would keep 0.8 / 0.7; the posterior is higher than either
    assert a.confidence == pytest.approx(0.8 * 0.7 / (0.8 * 0.7 + 0.2 * 0.3))
    assert a.confidence > 0.8


def test_a_tie_puts_the_first_visit_on_top():
    a, b = correct_crossings(crossings_from_trace(Z), [0.7, 0.7])
    assert a.over and not b.over and a.confidence == 0.5


def test_probabilities_can_come_from_the_visits_or_from_labels():
    v = with_probabilities(crossings_from_trace(Z), [0.2, 0.4])
    assert [c.over for c in correct_crossings(v)] == [False, True]
    labelled = [Crossing(0, True, 0.9), Crossing(0, True, 0.6)]  # classifier disagrees with itself
    a, b = correct_crossings(labelled)
    assert (a.over, b.over) == (True, False)
    assert a.confidence == pytest.approx(posterior_over(0.9, 0.6))
    assert p_over_from_label(False, 0.8) == pytest.approx(0.2)


def test_bad_input_is_refused():
    v = crossings_from_trace(Z)
    with pytest.raises(ValueError, match="no over/under probability"):
        correct_crossings(v)
    with pytest.raises(ValueError, match="1 probabilities for 2"):
        correct_crossings(v, [0.5])
    with pytest.raises(ValueError, match="occurs 1 times"):
        correct_crossings([Crossing(0, True), Crossing(1, False)])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        correct_crossings(v, [0.5, -0.1])
