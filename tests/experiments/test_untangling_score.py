"""Scoring untangling episodes from ground truth (ltodo.experiments.untangling)."""

from __future__ import annotations

import pytest

from ltodo.experiments import untangling as U


def result(
    initial, final, reason="untangled", verified=True, health=None, actions=5, **kw
) -> U.EpisodeResult:
    return U.EpisodeResult(
        "D1",
        "overhand",
        0,
        initial,
        final,
        health or U.Health(grasps_made=10),
        reason,
        verified,
        actions,
        60.0,
        90.0,
        [0.5],
        **kw,
    )


def test_tiers_are_the_simulator_tiers():
    assert [U.scenario_for("D1", k) for k in range(4)] == ["overhand", "figure8", "overhand", "figure8"]
    assert U.scenario_for("D2", 3) == "knot_distractors" and U.scenario_for("D3", 0) == "two_knots"
    with pytest.raises(U.UnknownTier, match="D1, D2, D3"):
        U.scenario_for("D4", 0)


def test_knot_names():
    assert (
        U.knot_components("0_1") == 0 and U.knot_components("3_1") == 1 and U.knot_components("3_1#4_1") == 2
    )
    assert U.crossing_number("3_1#4_1") == 7 and U.crossing_number("0_1") == 0


def test_untied_and_stopped_is_a_success():
    s = U.score(result(["3_1"], ["0_1"]))
    assert s.mode == "" and s.first_knot and s.knots_undone == 1 and not s.false_termination


def test_stopping_with_a_knot_left_is_false_termination():
    s = U.score(result(["3_1"], ["3_1"]))
    assert s.mode == "5" and s.false_termination and not s.first_knot


def test_a_torn_chain_is_invalid_never_untied():
    s = U.score(result(["3_1"], ["0_1"], health=U.Health(max_joint_gap=0.013)))
    assert s.mode == "invalid" and not s.first_knot and "joint gap 13.0 mm" in s.note
    s = U.score(result(["3_1"], ["0_1"], health=U.Health(max_cage_offset=0.03)))
    assert s.mode == "invalid"


def test_two_knots_first_and_second():
    one = U.score(result(["3_1#4_1"], ["4_1"], reason="action_limit", verified=False))
    assert one.first_knot and not one.second_knot and one.mode == "7"
    both = U.score(result(["3_1#3_1"], ["0_1"]))
    assert both.first_knot and both.second_knot and both.mode == ""


def test_distractors_do_not_count_and_knotting_one_is_mode_1():
    ok = U.score(result(["0_1", "3_1", "0_1"], ["0_1", "0_1", "0_1"]))
    assert ok.mode == "" and ok.knots_at_start == 1
    worse = U.score(result(["0_1", "3_1"], ["3_1", "0_1"], reason="action_limit", verified=False))
    assert worse.mode == "1"


def test_mode_precedence_workspace_robot_grasps_timeout():
    assert (
        U.score(result(["3_1"], ["3_1"], reason="action_limit", health=U.Health(cable_off_table=True))).mode
        == "3"
    )
    assert (
        U.score(result(["3_1"], ["3_1"], reason="action_limit", health=U.Health(cable_on_robot=True))).mode
        == "4"
    )
    missed = U.Health(grasps_missed=4, grasps_made=6)
    assert U.score(result(["3_1"], ["3_1"], reason="action_limit", health=missed)).mode == "2"
    assert U.score(result(["3_1"], ["3_1"], reason="manipulation_failure")).mode == "6"
    assert U.score(result(["3_1"], ["3_1"], reason="time_limit")).mode == "7"
    assert U.score(result(["3_1"], ["0_1"], reason="action_limit", verified=False)).mode == "7"


def test_summary_and_table():
    rs = [
        result(["3_1"], ["0_1"], actions=4),
        result(["3_1"], ["3_1"], reason="action_limit", verified=False, actions=12),
    ]
    s = U.summarise("D1", rs)
    assert s.first == 1 and s.trials == 2 and s.verified == 1 and s.modes["7"] == 1
    assert s.actions_per_knot == pytest.approx(16.0) and s.sim_minutes_per_knot == pytest.approx(2.0)
    text = U.table([s])
    assert "| D1 | 2 | 1/2 (50 %) |" in text and "12/15" in text and "(7) timeout" in text
