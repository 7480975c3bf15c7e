"""Reidemeister I/II crossing cancellation on hand-made sequences (appendix 7.3.3)."""

from __future__ import annotations

import pytest

from ltodo.topology.cancellation import cancel
from tests.topology.state_cases import seq


def kept_text(text: str) -> str:
    s = seq(text)
    c = cancel(s)
    return " ".join(("O" if x.over else "U") + str(x.id) for x in c.crossings)


@pytest.mark.parametrize(
    ("text", "left"),
    [
        ("", ""),
        ("O0 U0", ""),  # a trivial loop (R1)
        ("U0 O0", ""),
        ("U0 O1 U1 O0", ""),  # a curl inside a loop: R1 twice
        ("O0 U1 O2 U2 O1 U0", ""),  # nested curls cascade
        ("O0 O1 U1 U0", ""),  # R2 bigon, partners in reverse order
        ("O0 O1 U0 U1", ""),  # R2 bigon, partners in the same order
        ("U0 U1 O0 O1", ""),  # both under
        ("O0 U1 U0 O1", "O0 U1 U0 O1"),  # a clasp: mixed labels, not an R2 bigon
        ("U0 O1 U2 O0 U1 O2", "U0 O1 U2 O0 U1 O2"),  # overhand: nothing cancels
        ("O9 U9 U0 O1 U2 O0 U1 O2", "U0 O1 U2 O0 U1 O2"),  # trivial loop before an overhand
        ("O7 O8 U0 O1 U2 O0 U1 O2 U8 U7", "U0 O1 U2 O0 U1 O2"),  # R2 pair around an overhand
        ("O5 O6 U6 O7 U7 U5", ""),  # R1, R1, then R1 again
        ("O3 O4 U5 O5 U4 U3", ""),  # R1 exposes an R2 bigon
    ],
)
def test_cancellation(text, left):
    assert kept_text(text) == left


def test_kept_indices_point_into_the_input():
    s = seq("O9 U9 U0 O1 U2 O0 U1 O2")
    c = cancel(s)
    assert c.kept == (2, 3, 4, 5, 6, 7)
    assert all(s[k] is x for k, x in zip(c.kept, c.crossings, strict=True))
    assert [m.kind for m in c.moves] == ["R1"] and c.moves[0].removed == (0, 1)
    assert len(c) == 6


def test_r2_checks_the_partner_pair_too():
    # the classifier called both visits of 1 "over": the partners (U0, O1) are not both under, so no R2
    # (the reference cancels here because it only looks at the current pair)
    assert kept_text("O0 O1 U0 O1") == "O0 O1 U0 O1"
    # with consistent labels the same shape cancels
    assert kept_text("O0 O1 U0 U1") == ""


def test_r1_ignores_labels():
    assert kept_text("O0 O0") == ""


def test_r2_moves_are_recorded_with_input_indices():
    c = cancel(seq("U0 O1 O2 U3 O3 U1 U2 O0"))
    assert [(m.kind, m.removed) for m in c.moves] == [("R1", (3, 4)), ("R2", (1, 2, 5, 6)), ("R1", (0, 7))]


def test_every_id_must_occur_twice():
    with pytest.raises(ValueError, match="occurs 1 times"):
        cancel(seq("O0 U1 O1"))
