"""Scoring of inspection answers (ltodo/experiments/inspection.py): modes I, II, III and the summary."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.experiments import inspection as I


def straight(a, b, n=60) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


# Two cables, plugged end first: cable 0 along y = 100 with its adapter at (70, 100); cable 1 along
# y = 300 with its adapter at (70, 300). Their free ends are at x = 600.
CABLES = [
    I.TrueCable(straight((100, 100), (600, 100)), np.array([70.0, 100.0])),
    I.TrueCable(straight((100, 300), (600, 300)), np.array([70.0, 300.0])),
]
RIGHT_PATH = straight((600, 100), (95, 100), 50)


def test_the_right_adapter_on_the_true_path_is_a_success():
    s = I.score_answer(np.array([72.0, 98.0]), RIGHT_PATH, CABLES, 0)
    assert s.success and s.mode == "" and s.answered_cable == 0
    assert s.off_fraction == 0.0 and s.skipped_fraction == 0.0


def test_no_adapter_reached_is_mode_I():
    assert I.score_answer(None, RIGHT_PATH[:30], CABLES, 0).mode == "I"
    # an answered pixel far from every adapter names none
    far = I.score_answer(np.array([400.0, 200.0]), RIGHT_PATH, CABLES, 0)
    assert far.mode == "I" and far.answered_cable is None


def test_the_other_cables_adapter_is_mode_II():
    crossed = np.vstack([straight((600, 100), (350, 100), 25), straight((340, 110), (95, 300), 25)])
    s = I.score_answer(np.array([70.0, 300.0]), crossed, CABLES, 0)
    assert s.mode == "II" and s.answered_cable == 1


def test_the_right_adapter_on_a_wrong_path_is_mode_III():
    # a detour: 20 % of the path runs 40 px off the cable before coming back
    detour = np.vstack(
        [
            straight((600, 100), (400, 100), 20),
            straight((400, 140), (300, 140), 10),
            straight((300, 100), (95, 100), 20),
        ]
    )
    s = I.score_answer(np.array([70.0, 100.0]), detour, CABLES, 0)
    assert s.mode == "III" and s.off_fraction > I.WRONG_FRACTION
    # a skipped loop: the cable of interest makes a 150 px loop that the path cuts across
    loop = np.vstack(
        [straight((100, 100), (300, 100), 40), straight((300, 100), (300, 250), 30),
         straight((300, 250), (310, 250), 3), straight((310, 250), (310, 100), 30),
         straight((310, 100), (600, 100), 60)]
    )  # fmt: skip
    cables = [I.TrueCable(loop, np.array([70.0, 100.0])), CABLES[1]]
    s = I.score_answer(np.array([70.0, 100.0]), RIGHT_PATH, cables, 0)
    assert s.mode == "III" and s.skipped_fraction > I.WRONG_FRACTION and s.off_fraction == 0.0


def test_a_few_points_off_at_a_crossing_are_not_a_wrong_path():
    wobble = RIGHT_PATH.copy()
    wobble[25] += (0, 20)  # one point of 50 strays 20 px: well under 5 % of the path's length
    assert I.score_answer(np.array([70.0, 100.0]), wobble, CABLES, 0).success


def test_the_plug_and_the_adapter_count_as_the_cable():
    into_the_box = np.vstack([RIGHT_PATH, straight((95, 100), (60, 100), 5)])
    assert I.score_answer(np.array([70.0, 100.0]), into_the_box, CABLES, 0).success


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="not one of the 2 cables"):
        I.score_answer(None, RIGHT_PATH, CABLES, 2)
    with pytest.raises(ValueError, match="at least 2"):
        I.TrueCable(np.zeros((1, 2)))
    with pytest.raises(I.UnknownTier, match="A1, A2, A3"):
        I.scenario_for("A4")


def result(first: str, final: str, answer: str = "adapter", looks: int = 2) -> I.InspectResult:
    def sc(mode):
        return None if mode == "none" else I.AnswerScore(mode, 0 if mode in ("", "III") else 1, 0.0, 0.0)

    return I.InspectResult(
        "A1",
        "multi2",
        3000,
        0,
        "learned",
        answer,
        "answered",
        sc(final),
        sc(first),
        looks=looks,
        perturbations=looks - 1,
    )


def test_the_summary_says_what_looking_again_changed():
    results = [
        result("", "", looks=1),  # right at once
        result("II", ""),  # fixed by looking again
        result("I", "I", answer="unsure"),  # a wrong answer avoided
        result("", "", answer="unsure"),  # a right answer lost
        result("", "II"),  # made wrong
        result("III", "III", looks=1),  # confidently wrong path
    ]
    s = I.summarise("A1", "learned", results)
    assert s.first == {"success": 3, "II": 1, "I": 1, "III": 1}
    assert s.final == {"success": 2, "unsure": 2, "II": 1, "III": 1}
    assert (s.looked_again, s.fixed, s.declined_wrong, s.declined_right, s.broke) == (4, 1, 1, 1, 1)
    assert s.perturbations == 4
    text = I.table([s])
    assert "| A1 | learned | 6 | 27/30 | 3/6 |" in text and "**2/6**" in text


def test_the_cable_of_interest_cycles_over_the_cables():
    assert [I.cable_for(s, 3) for s in range(3000, 3004)] == [0, 1, 2, 0]
    with pytest.raises(ValueError):
        I.cable_for(1, 0)
