"""The whole stack untangles a loose overhand knot: router, Rust executor and every service as
separate processes on loopback (the local launcher), the episode asked of the policy over Zenoh,
scored by the simulator's final ground truth (which the policy never reads)."""

from __future__ import annotations

import pytest

from ltodo.experiments import untangling as U
from ltodo_msgs import motion_pb2, policy_pb2
from services.experiment import EpisodeRunner, ExperimentError

pytestmark = pytest.mark.slow

# A loose overhand knot the policy undoes (scenario seeds below 1000 are the tuning seeds).
SCENE = ("overhand", 1)


@pytest.fixture(scope="module")
def runner(stack_runner, tmp_path_factory):
    with stack_runner(tmp_path_factory.mktemp("stack"), EpisodeRunner) as r:
        yield r


def test_the_stack_untangles_a_loose_overhand_knot(runner):
    result, status, decisions = runner.run("D1", *SCENE, max_actions=12, timeout=7500)
    score = U.score(result)
    assert result.initial_types == ["3_1"]
    assert result.final_types == ["0_1"], (result, [d.reason for d in decisions])
    assert not result.health.invalid(), result.health
    assert status.outcome == policy_pb2.EPISODE_OUTCOME_SUCCEEDED and result.stop_reason == "untangled"
    assert score.mode == "" and result.verified
    # every decision was on the bus, in order, ending with the stop
    branches = [d.branch for d in decisions]
    assert branches[0] == "observe" and branches[-1] == "done"
    assert "knot" in branches and "verify" in branches
    assert [d.actions for d in decisions] == sorted(d.actions for d in decisions)
    assert all(d.HasField("command") for d in decisions if d.branch in ("knot", "verify"))


def test_bad_requests_move_nothing(runner):
    results: list = []
    runner.bus.subscribe("ltodo/executor/result", motion_pb2.MotionResult, lambda m, _k: results.append(m))
    with pytest.raises(ExperimentError, match="at least one action"):
        runner.run("D1", "overhand", 0, max_actions=0)
    with pytest.raises(ExperimentError, match="unknown scenario"):
        runner.run("D1", "no-such-scene", 0, max_actions=3)
    (status,) = runner.bus.query(
        "ltodo/policy/episode", policy_pb2.EpisodeRequest(task="juggle"), policy_pb2.EpisodeStatus, timeout=30
    )
    assert (
        status.outcome == policy_pb2.EPISODE_OUTCOME_FAILED
        and "unknown task 'juggle'" in status.error.message
    )
    assert status.actions == 0
    assert results == [], "a bad request moved the robot"
