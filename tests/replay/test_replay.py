"""Replay tests: recorded episodes re-run through today's perception, topology and policy.

Each file in ``tests/replay/episodes/`` is a short episode recorded over the whole stack
(``bash scripts/record-replays.sh`` re-records them all, when a change of behaviour is intended).
Replaying plays the recorded frames as the camera and the recorded robot answers as the robot; the
real perception and topology services run in process. A change anywhere in that chain that changes
what the robot would be told fails here with a readable list of differences.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.policy.replay import diff_decisions, episode_from_recording, local_services, replay
from services.recorder.reader import open_recording

EPISODES = sorted((Path(__file__).parent / "episodes").glob("*.mcap"))


@pytest.fixture(scope="module")
def services_bus():
    bus = local_services()
    yield bus
    bus.close()


def test_there_are_recorded_episodes():
    assert len(EPISODES) >= 2, "tests/replay/episodes/ is empty: run bash scripts/record-replays.sh"
    for path in EPISODES:
        assert path.stat().st_size < 4_000_000, f"{path.name} is {path.stat().st_size / 1e6:.1f} MB"


@pytest.mark.parametrize("path", EPISODES, ids=[p.stem for p in EPISODES])
def test_replayed_decisions_match_the_recording(path, services_bus):
    recorded = episode_from_recording(open_recording(path))
    result = replay(recorded, services_bus)
    assert result.same, (
        f"{path.name}: the decisions changed:\n"
        + "\n".join(result.differences)
        + "\n(a change of behaviour you intended: bash scripts/record-replays.sh. On a machine of another "
        "CPU type than the one that recorded them, torch picks other kernels and the tracer carries "
        "their last-bit differences into other traces: re-record there, see README)"
    )
    assert len(result.decisions) == len(recorded.decisions)


class _ShiftedPerception:
    """Perception that moves every traced point 6 px right: what a subtly broken tracer does."""

    def __init__(self, bus) -> None:
        self.bus = bus

    def __getattr__(self, name):
        return getattr(self.bus, name)

    def query(self, key, request, reply_type, timeout=5.0, all_replies=False):
        replies = self.bus.query(key, request, reply_type, timeout, all_replies)
        if key.startswith("ltodo/perception/trace"):  # the key or one replica's
            for reply in replies:
                for t in reply.traces:
                    for p in t.points:
                        p.pixel.x += 6.0
        return replies


def test_a_perturbed_perception_is_caught_with_a_readable_diff(services_bus):
    recorded = episode_from_recording(open_recording(EPISODES[0]))
    result = replay(recorded, _ShiftedPerception(services_bus))
    assert not result.same
    text = "\n".join(result.differences)
    assert "decision 1 (step 1, observe): traces[0]" in text and "recorded" in text and "replayed" in text


class _NoKnotTopology(_ShiftedPerception):
    """Topology that never sees a knot: a broken classifier or cancellation."""

    def query(self, key, request, reply_type, timeout=5.0, all_replies=False):
        replies = self.bus.query(key, request, reply_type, timeout, all_replies)
        if key.startswith("ltodo/topology/analyze"):
            for reply in replies:
                reply.knotted = False
                reply.knot_type = "0_1"
                del reply.knots[:]
                del reply.grasps[:]
        return replies


def test_a_perturbed_topology_changes_the_decision_and_is_caught(services_bus):
    knotted = [
        p
        for p in EPISODES
        if any(d.branch == "knot" for d in episode_from_recording(open_recording(p)).decisions)
    ]
    assert knotted, "no recorded episode acts on a knot"
    recorded = episode_from_recording(open_recording(knotted[0]))
    result = replay(recorded, _NoKnotTopology(services_bus))
    assert not result.same
    # with no knot seen, the policy goes to verification where it acted on the knot
    assert any("branch: recorded" in line and "replayed 'verify'" in line for line in result.differences), (
        result.differences
    )
    assert any(line.startswith("replay stopped: primitive 1: recorded") for line in result.differences)


def test_diff_names_the_field_and_both_values():
    from ltodo_msgs import policy_pb2

    a = policy_pb2.PolicyDecision(step=2, branch="knot", reason="3_1 at crossing 4")
    b = policy_pb2.PolicyDecision(step=2, branch="knot", reason="3_1 at crossing 5")
    lines = diff_decisions([a], [b])
    assert lines == [
        "decision 1 (step 2, knot): reason: recorded '3_1 at crossing 4', replayed '3_1 at crossing 5'"
    ]
    assert diff_decisions([a], [a]) == []
    assert "1 decisions recorded, 0 replayed" in diff_decisions([a], [])


def test_float_noise_is_not_a_difference():
    from ltodo_msgs import policy_pb2

    def with_point(x):
        d = policy_pb2.PolicyDecision(step=1, branch="observe")
        d.traces.add().points.add().pixel.x = x
        return d

    assert diff_decisions([with_point(100.0)], [with_point(100.0 + 1e-7)]) == []
    assert diff_decisions([with_point(100.0)], [with_point(100.5)]) != []
