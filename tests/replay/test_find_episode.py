"""``find_episode`` (services/policy/replay.py): where an episode sits in a recording, for the
replay and for the episode view (``ltodo viz`` / ``report``) alike, and how each says it is not
there."""

from __future__ import annotations

from pathlib import Path

import pytest

from ltodo_msgs import camera_pb2, policy_pb2, topology_pb2
from services.episode_view import TOPOLOGY_KEY, ViewError, episode_steps
from services.policy.replay import (
    CAPTURE_KEY,
    DECISION_KEY,
    EPISODE_KEY,
    NoEpisode,
    ReplayError,
    episode_from_recording,
    find_episode,
)
from services.recorder.reader import RecordedExchange, RecordedMessage, open_recording

EPISODES = sorted((Path(__file__).parent / "episodes").glob("*.mcap"))


class _Recording:
    """Just what find_episode reads of a recording."""

    path = Path("fake.mcap")
    metadata: dict = {}

    def __init__(self, exchanges: list[RecordedExchange], decisions: list[policy_pb2.PolicyDecision]):
        self._exchanges = exchanges
        self._decisions = decisions

    def exchanges(self, key: str) -> list[RecordedExchange]:
        return [x for x in self._exchanges if x.key == key]

    def messages(self, topic: str):
        assert topic == DECISION_KEY
        return [RecordedMessage(topic, 0, 0, d) for d in self._decisions]


def _x(key: str, t0: int, t1: int, reply, request=None) -> RecordedExchange:
    return RecordedExchange(key, request, reply, "" if reply is not None else "failed", t0, t1, "s", "s-1")


def _capture(t: int, stamp: int, seq: int = 0) -> RecordedExchange:
    frame = camera_pb2.Frame()
    frame.header.stamp_ns, frame.header.seq = stamp, seq
    return _x(CAPTURE_KEY, t, t + 1, camera_pb2.CaptureReply(frame=frame))


def _two_episodes() -> _Recording:
    """Episodes 1 (100..200 ns) and 2 (300..400 ns), each one observed frame; around them a
    capture outside both and queries that were not answered."""
    ep = [
        _x(EPISODE_KEY, 100, 200, policy_pb2.EpisodeStatus(episode_id=1), policy_pb2.EpisodeRequest(seed=1)),
        _x(EPISODE_KEY, 250, 260, None),  # an error reply: no episode
        _x(EPISODE_KEY, 300, 400, policy_pb2.EpisodeStatus(episode_id=2), policy_pb2.EpisodeRequest(seed=2)),
    ]
    caps = [_capture(50, 5), _capture(110, 11), _x(CAPTURE_KEY, 120, 121, None), _capture(310, 31)]
    topo = [_x(TOPOLOGY_KEY, 115, 116, topology_pb2.TopologyReply()), _x(TOPOLOGY_KEY, 320, 321, None)]
    decisions = [
        policy_pb2.PolicyDecision(episode_id=e, step=1, branch=b, frame_stamp_ns=s)
        for e, s in ((1, 11), (2, 31))
        for b in ("observe", "done")
    ]
    return _Recording(ep + caps + topo, decisions)


def test_the_last_episode_is_found_by_default_and_another_by_its_id():
    rec = _two_episodes()
    last, first = find_episode(rec), find_episode(rec, 1)
    assert last.exchange.reply.episode_id == 2 and last.exchange.request.seed == 2
    assert first.exchange.reply.episode_id == 1 and first.exchange.request.seed == 1
    assert [d.episode_id for d in first.decisions] == [1, 1] and [d.branch for d in last.decisions] == [
        "observe",
        "done",
    ]


def test_only_answered_queries_asked_while_the_episode_ran_are_its_own():
    run = find_episode(_two_episodes(), 1)
    assert [x.reply.frame.header.stamp_ns for x in run.captures()] == [11]
    assert [x.received_ns for x in run.during(TOPOLOGY_KEY)] == [115]
    assert find_episode(_two_episodes()).during(TOPOLOGY_KEY) == []  # episode 2's was not answered


def test_replay_and_view_read_the_same_episode():
    rec = _two_episodes()
    recorded, view = episode_from_recording(rec, 1), episode_steps(rec, 1)
    assert (
        [f.header.stamp_ns for f in recorded.frames] == [s.frame.header.stamp_ns for s in view.steps] == [11]
    )
    assert recorded.decisions == [d for s in view.steps for d in s.decisions]
    assert recorded.request == view.request and view.status.episode_id == 1
    assert len(view.steps[0].topology) == 1


def test_no_episode_at_all_is_said_by_each_in_its_own_words():
    rec = _Recording([_capture(1, 1)], [])
    with pytest.raises(NoEpisode) as exc:
        find_episode(rec)
    assert exc.value.recorded == []
    with pytest.raises(
        ReplayError, match=r"^fake.mcap: no policy episode was recorded \(no ltodo/policy/episode"
    ):
        episode_from_recording(rec)
    with pytest.raises(ViewError, match=r"^fake.mcap: no policy episode was recorded$"):
        episode_steps(rec)


def test_a_missing_episode_id_is_said_by_each_in_its_own_words():
    rec = _two_episodes()
    with pytest.raises(NoEpisode) as exc:
        find_episode(rec, 7)
    assert exc.value.recorded == [1, 2]
    with pytest.raises(ReplayError, match=r"^fake.mcap: no episode 7 \(recorded: 1, 2\)$"):
        episode_from_recording(rec, 7)
    with pytest.raises(ViewError, match=r"^fake.mcap: no episode 7$"):
        episode_steps(rec, 7)


def test_an_episode_without_decisions_or_frames_cannot_be_replayed_but_can_be_viewed():
    rec = _two_episodes()
    rec._decisions = [d for d in rec._decisions if d.episode_id != 1]
    with pytest.raises(ReplayError, match="episode 1 has no recorded decisions"):
        episode_from_recording(rec, 1)
    assert episode_steps(rec, 1).steps == []
    rec = _two_episodes()
    rec._exchanges = [x for x in rec._exchanges if not (x.key == CAPTURE_KEY and x.received_ns == 110)]
    with pytest.raises(ReplayError, match="episode 1 has no recorded frames"):
        episode_from_recording(rec, 1)
    assert episode_steps(rec, 1).steps == []


@pytest.mark.parametrize("path", EPISODES, ids=[p.stem for p in EPISODES])
def test_a_recorded_episode_is_found_with_its_frames(path):
    rec = open_recording(path)
    run = find_episode(rec)
    recorded = episode_from_recording(rec)
    assert run.decisions == recorded.decisions and run.decisions
    assert {d.episode_id for d in run.decisions} == {run.exchange.reply.episode_id}
    observed = {d.frame_stamp_ns for d in run.decisions if d.branch == "observe"}
    assert [f.header.stamp_ns for f in recorded.frames] == [
        x.reply.frame.header.stamp_ns for x in run.captures() if x.reply.frame.header.stamp_ns in observed
    ]
    assert all(s.frame in recorded.frames for s in episode_steps(rec).steps)


def test_two_observations_of_one_step_on_frames_of_one_stamp_are_each_on_their_own_frame():
    """Lockstep: no motion between two captures, so both carry the same sim-time stamp; each
    observation is still drawn on the capture it was made on, with the decisions and topology
    answers that followed it."""
    ep = [_x(EPISODE_KEY, 100, 200, policy_pb2.EpisodeStatus(episode_id=1), policy_pb2.EpisodeRequest())]
    caps = [_capture(110, 0, seq=1), _capture(130, 0, seq=2)]
    topo = [
        _x(TOPOLOGY_KEY, t, t + 1, topology_pb2.TopologyReply(knot_type=k))
        for t, k in ((115, "a"), (135, "b"))
    ]
    decisions = [
        policy_pb2.PolicyDecision(episode_id=1, step=1, branch=b, frame_stamp_ns=0)
        for b in ("observe", "working_end", "observe", "knot")
    ]
    view = episode_steps(_Recording(ep + caps + topo, decisions), 1)
    assert [s.frame.header.seq for s in view.steps] == [1, 2]
    assert [[d.branch for d in s.decisions] for s in view.steps] == [
        ["observe", "working_end"],
        ["observe", "knot"],
    ]
    assert [[t.knot_type for t in s.topology] for s in view.steps] == [["a"], ["b"]]
    assert view.before == []


def test_each_recorded_observation_is_drawn_on_the_frame_it_was_made_on():
    """knot_distractors-1: step 1 observes twice (before and after choosing the working end) on
    two captures that both carry stamp 0."""
    rec = open_recording(Path(__file__).parent / "episodes" / "knot_distractors-1.mcap")
    run = find_episode(rec)
    caps = [x.reply.frame for x in run.captures()]
    observations = [d for d in run.decisions if d.branch == "observe"]
    assert [f.header.stamp_ns for f in caps] == [0, 0] and [d.step for d in observations] == [1, 1]
    view = episode_steps(rec)
    assert [s.observe for s in view.steps] == observations
    assert [s.frame for s in view.steps] == caps  # step 1's first observation: the first capture
    assert [s.frame.header.seq for s in view.steps] == [caps[0].header.seq, caps[1].header.seq]
    assert [d.branch for d in view.steps[0].decisions] == ["observe", "working_end"]
    assert [d for s in view.steps for d in s.decisions] == run.decisions and view.before == []
    assert all(s.topology for s in view.steps)
