"""The whole stack inspects an A1 scene (two cables plugged into adapters, crossing): router, Rust
executor and every service as separate processes on loopback (the local launcher), the episode
asked of the policy over Zenoh from the plug's pixel, the answer checked against the simulator's
ground truth (which the policy never reads)."""

from __future__ import annotations

import numpy as np
import pytest

from ltodo.experiments import inspection as I
from ltodo_msgs import common_pb2, motion_pb2, policy_pb2
from services.experiment import ExperimentError, InspectRunner, _truth, true_cables

pytestmark = pytest.mark.slow

SEED = 500  # an A1 (multi2) scene of the tuning seeds (below 1000)


@pytest.fixture(scope="module")
def runner(stack_runner, tmp_path_factory):
    with stack_runner(tmp_path_factory.mktemp("stack"), InspectRunner) as r:
        yield r


def test_the_stack_says_which_adapter_the_plugs_cable_reaches(runner):
    result, status, decisions = runner.inspect("A1", SEED, "learned", max_actions=2, timeout=7500)
    truth = true_cables(_truth(runner.bus))
    assert result.answer == "adapter", (result, [d.reason for d in decisions])
    assert status.outcome == policy_pb2.EPISODE_OUTCOME_SUCCEEDED
    details = {kv.key: kv.value for kv in status.details}
    answered = np.array([float(v) for v in details["adapter_pixel"].split(",")])
    nearest = int(np.argmin([np.linalg.norm(c.adapter - answered) for c in truth]))
    assert nearest == result.cable and np.linalg.norm(truth[nearest].adapter - answered) < I.ADAPTER_TOL
    assert result.final is not None and result.final.success, result.final
    # the answer was published as decisions, ending with the stop
    branches = [d.branch for d in decisions]
    assert branches[0] == "look" and branches[-2:] == ["answer", "done"]
    answer = next(d for d in decisions if d.branch == "answer")
    assert {kv.key: kv.value for kv in answer.details}["adapter_pixel"] == details["adapter_pixel"]
    assert len(answer.traces) == 1 and len(answer.traces[0].points) > 10


def test_bad_inspection_requests_move_nothing(runner):
    results: list = []
    runner.bus.subscribe("ltodo/executor/result", motion_pb2.MotionResult, lambda m, _k: results.append(m))
    with pytest.raises(ExperimentError, match="at least one action"):
        runner.inspect("A1", SEED, max_actions=0)
    with pytest.raises(ExperimentError, match="tracer"):
        runner.inspect("A1", SEED, tracer="psychic")

    def ask(**fields) -> policy_pb2.EpisodeStatus:
        (status,) = runner.bus.query(
            "ltodo/policy/episode",
            policy_pb2.EpisodeRequest(task="inspect", max_actions=2, **fields),
            policy_pb2.EpisodeStatus,
            timeout=120,
        )
        return status

    def reason(status) -> str:
        return {kv.key: kv.value for kv in status.details}.get("reason", "")

    no_plug = ask()
    assert no_plug.outcome == policy_pb2.EPISODE_OUTCOME_FAILED and reason(no_plug) == "bad_request"
    assert "plug pixel" in no_plug.error.message
    off_image = ask(plug_pixel=common_pb2.Vector2(x=5000.0, y=10.0))
    assert reason(off_image) == "bad_request" and "outside" in off_image.error.message
    unknown = ask(plug_pixel=common_pb2.Vector2(x=3.0, y=3.0))  # the table's corner: no cable end there
    assert reason(unknown) == "no_plug" and "nothing moved" in unknown.error.message
    assert all(s.actions == 0 for s in (no_plug, off_image, unknown))
    assert results == [], "a bad request moved the robot"
