"""Replicas share the queries of a scalable key: each query is answered by exactly one replica
(services.runtime.balance), on fakes and over a real router."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from ltodo_msgs import common_pb2
from services import launcher
from services.runtime.balance import BalancedQuerier, balanced, replica_key
from services.runtime.bus import BusError, NoReply, ZenohBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import Service, ServiceContext, start
from services.runtime.registry import DEFAULT_REGISTRY, Declaration, Registry
from tests.conftest import answered_twice

KEY = "test/work"


class _Replicas:
    """Fake bus side: replicas by name, each answering on its replica key, counting its work."""

    def __init__(self, names: list[str]) -> None:
        self.alive = {n: True for n in names}
        self.work: dict[str, int] = dict.fromkeys(names, 0)
        self.fail_with: dict[str, type[Exception]] = {}
        self.hold = threading.Event()
        self.hold.set()
        self.plain = 0

    def tokens(self) -> list[str]:
        return [f"ltodo/alive/worker/{n}" for n, up in self.alive.items() if up]

    def query(self, key, request, reply_type, timeout=5.0):
        if key == KEY:
            self.plain += 1
            return [common_pb2.KeyValue(key="plain")]
        name = key.rsplit("/", 1)[-1]
        if name in self.fail_with:
            raise self.fail_with[name](f"{name} failed")
        self.work[name] += 1
        self.hold.wait(5)
        return [common_pb2.KeyValue(key=name)]

    def querier(self, refresh: float = 60.0, patience: float = 0.0, **kw) -> BalancedQuerier:
        return BalancedQuerier(
            KEY, self.query, self.tokens, NoReply, refresh=refresh, patience=patience, **kw
        )


def test_sequential_queries_take_turns():
    r = _Replicas(["w-1", "w-2", "w-3"])
    q = r.querier()
    answers = [q.query(None, common_pb2.KeyValue).key for _ in range(12)]
    assert r.work == {"w-1": 4, "w-2": 4, "w-3": 4}
    assert sorted(answers) == sorted(["w-1", "w-2", "w-3"] * 4) and q.answered == r.work


def test_concurrent_queries_go_to_the_least_busy_replica():
    r = _Replicas(["w-1", "w-2"])
    r.hold.clear()  # every query holds its replica until released
    q = r.querier()
    with ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(q.query, None, common_pb2.KeyValue) for _ in range(2)]
        deadline = time.monotonic() + 5
        while sum(r.work.values()) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert r.work == {"w-1": 1, "w-2": 1}, "two at once: one each, not both on one"
        r.hold.set()
        assert sorted(f.result().key for f in futures) == ["w-1", "w-2"]


def test_a_replica_that_does_not_answer_is_skipped_and_the_query_answered_once_elsewhere():
    r = _Replicas(["w-1", "w-2"])
    r.fail_with["w-1"] = NoReply  # died: its queryable is gone
    q = r.querier()
    replies = [q.query(None, common_pb2.KeyValue).key for _ in range(4)]
    assert replies == ["w-2"] * 4 and r.work == {"w-1": 0, "w-2": 4}
    assert q.retried == 1, "tried once, then left out"
    r.alive["w-1"] = False  # its token goes too
    assert [q.query(None, common_pb2.KeyValue).key for _ in range(3)] == ["w-2"] * 3
    assert q.retried == 1 and q.instances(fresh=True) == ["w-2"]


def test_an_error_reply_is_an_answer_and_is_not_retried():
    r = _Replicas(["w-1", "w-2"])
    r.fail_with = {"w-1": BusError, "w-2": BusError}
    with pytest.raises(BusError, match="failed") as info:
        r.querier().query(None, common_pb2.KeyValue)
    assert not isinstance(info.value, NoReply)
    assert sum(r.work.values()) == 0


def test_no_replica_answering_at_all_says_which_were_tried():
    r = _Replicas(["w-1", "w-2"])
    r.fail_with = {"w-1": NoReply, "w-2": NoReply}
    with pytest.raises(NoReply, match="tried w-1, w-2"):
        r.querier().query(None, common_pb2.KeyValue)


class _Clock:
    """A clock that only moves when the querier sleeps."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def test_tokens_that_vanish_for_a_moment_are_waited_for_within_the_patience():
    """A router mesh stalls when a cut-off host's link times out, and the live replicas' tokens
    can be missing for seconds: the query waits for one to show again instead of failing."""
    r = _Replicas(["w-1", "w-2"])
    r.fail_with = {"w-1": NoReply}
    clock = _Clock()
    missing_until = 3.0

    def tokens() -> list[str]:  # after w-1's silence, no token at all for 3 s, then w-2's
        if "w-1" in r.fail_with and clock.now < missing_until and clock.now > 0:
            return []
        return r.tokens()

    q = BalancedQuerier(
        KEY, r.query, tokens, NoReply, refresh=60.0, clock=clock, sleep=clock.sleep, patience=10.0
    )
    q.instances()  # seen: w-1 and w-2
    r.alive["w-2"] = True
    q._turn = iter([0] * 100)  # w-1 first
    clock.now = 0.5
    assert q.query(None, common_pb2.KeyValue).key == "w-2"
    assert r.work == {"w-1": 0, "w-2": 1} and r.plain == 0, "answered once, never on the plain key"
    assert clock.now >= missing_until


def test_replicas_seen_before_and_gone_for_longer_than_the_patience_fail_the_query():
    r = _Replicas(["w-1"])
    clock = _Clock()
    q = r.querier(refresh=0.0, patience=5.0, clock=clock, sleep=clock.sleep)
    assert q.query(None, common_pb2.KeyValue).key == "w-1"
    r.alive["w-1"] = False  # its token is gone: not asked, and not the plain key either
    with pytest.raises(NoReply, match="no replica of test/work live for 5.0 s"):
        q.query(None, common_pb2.KeyValue, timeout=5.0)
    assert 5.0 <= clock.now < 6.0 and r.plain == 0


def test_without_replica_tokens_the_key_itself_is_queried():
    r = _Replicas([])
    assert r.querier().query(None, common_pb2.KeyValue).key == "plain" and r.plain == 1


class Worker(Service):
    """Answers ``test/work`` with its instance name, counting what it did."""

    name = "worker"
    declarations = [Declaration(KEY, "queryable")]

    def run(self, ctx: ServiceContext) -> None:
        self.instance, self.done = ctx.instance, 0
        ctx.queryable(KEY, self.answer)

    def answer(self, req: common_pb2.KeyValue) -> common_pb2.KeyValue:
        self.done += 1
        time.sleep(0.02)  # work that takes a while, so queries overlap
        return common_pb2.KeyValue(key=self.instance, value=req.value)


@pytest.fixture
def work_registry(tmp_path) -> Registry:
    data = json.loads(DEFAULT_REGISTRY.read_text())
    data["entries"].append(
        {
            "key": KEY,
            "kind": "queryable",
            "producer": "worker",
            "request": "ltodo_msgs.KeyValue",
            "reply": "ltodo_msgs.KeyValue",
            "scalable": True,
        }
    )
    path = tmp_path / "registry.json"
    path.write_text(json.dumps(data))
    return Registry.load(path)


def test_two_replicas_over_a_router_each_do_half_and_one_stopping_loses_nothing(router, work_registry):
    buses = [ZenohBus.open("client", [router], []) for _ in range(3)]
    workers = [Worker(), Worker()]
    try:
        for w, bus, name in zip(workers, buses, ("worker-a", "worker-b"), strict=False):
            start(w, RuntimeConfig(instance=name, tap=False), bus, work_registry)
        client = buses[2]
        q = balanced(client, KEY, "worker")
        deadline = time.monotonic() + 10
        while len(q.instances(fresh=True)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert q.instances() == ["worker-a", "worker-b"]

        def ask(i: int) -> str:
            reply = q.query(common_pb2.KeyValue(value=str(i)), common_pb2.KeyValue, timeout=5.0)
            assert reply.value == str(i)
            return reply.key

        with ThreadPoolExecutor(2) as pool:  # 16 requests, 2 in flight
            served = list(pool.map(ask, range(16)))
        assert sorted(served) == ["worker-a"] * 8 + ["worker-b"] * 8
        assert [w.done for w in workers] == [8, 8], "every request was worked on exactly once"
        # a plain query on the key still reaches every replica: what balancing avoids
        assert len(client.query(KEY, common_pb2.KeyValue(), common_pb2.KeyValue, all_replies=True)) == 2
        assert replica_key(KEY, "worker-a") == "test/work/worker-a"

        buses[0].close()  # replica a stops: its queryables and token go
        served = [ask(100 + i) for i in range(6)]
        assert served == ["worker-b"] * 6
        assert workers[0].done == 9 and workers[1].done == 8 + 1 + 6  # the plain query, then 6
    finally:
        for bus in buses:
            bus.close()


class StuckWorker(Worker):
    """A replica that takes every query and answers none until released: alive, token and all,
    but past any timeout (a replica on a host that was cut off looks the same to a querier)."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def answer(self, req: common_pb2.KeyValue) -> common_pb2.KeyValue:
        self.done += 1
        self.release.wait(30)
        return common_pb2.KeyValue(key=self.instance, value=req.value)


def test_a_replica_stuck_past_the_timeout_is_no_reply_and_the_query_goes_to_another(router, work_registry):
    """Zenoh ends such a query with its own "Timeout" error reply; that is no answer, so the bus
    raises NoReply and the balanced querier retries elsewhere (an error reply would not be)."""
    buses = [ZenohBus.open("client", [router], []) for _ in range(3)]
    stuck, well = StuckWorker(), Worker()
    try:
        start(stuck, RuntimeConfig(instance="worker-a", tap=False), buses[0], work_registry)
        start(well, RuntimeConfig(instance="worker-b", tap=False), buses[1], work_registry)
        q = balanced(buses[2], KEY, "worker")
        deadline = time.monotonic() + 10
        while len(q.instances(fresh=True)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert q.instances() == ["worker-a", "worker-b"]
        kv = common_pb2.KeyValue
        with pytest.raises(NoReply):
            buses[2].query(replica_key(KEY, "worker-a"), kv(), kv, timeout=0.5)
        replies = [q.query(kv(value=str(i)), kv, timeout=1.0) for i in range(4)]
        assert [r.key for r in replies] == ["worker-b"] * 4
        assert [r.value for r in replies] == ["0", "1", "2", "3"]
        assert q.retried == 1 and q.answered == {"worker-b": 4}, "tried once, then left out"
        assert stuck.done == 1 and well.done == 4, "the second query waits behind the first, unanswered"
    finally:
        stuck.release.set()
        for bus in buses:
            bus.close()


@pytest.mark.slow
def test_a_perception_replica_killed_under_load_loses_no_request(tmp_path):
    """Two real perception processes (``ltodo up --scale perception=2``), trace requests two at a
    time through the policy's port, one replica SIGKILLed while it holds requests: every request
    is answered, by the survivor once the dead one is found out, and nothing is answered twice."""
    import os
    import signal

    from ltodo.perception.synth import SynthParams, render
    from ltodo.policy.camera_model import PinholeCamera
    from ltodo.policy.ports import Frame
    from services.policy.ports import BusPerception

    rgb = render(5, SynthParams(width=516, height=386)).rgb
    stack = launcher.Stack(
        run_dir=tmp_path,
        port=launcher.free_port(),
        services=("perception",),
        scale={"perception": 2},
        executor=False,
    )
    stack.start(timeout=180.0)
    bus = ZenohBus.open("client", [stack.endpoint], [])
    try:
        port = BusPerception(bus, timeout=60.0)
        deadline = time.monotonic() + 30
        while len(port.querier.instances(fresh=True)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert port.querier.instances() == ["perception-1", "perception-2"]
        h, w = rgb.shape[:2]
        camera = PinholeCamera(w, h, 500.0, 500.0, (w - 1) / 2, (h - 1) / 2)
        frame = Frame(rgb, np.ones((h, w), np.float32), camera)
        victim = next(c for c in stack.children if c.name == "perception-1")
        killed = threading.Event()

        def trace(i: int) -> int:
            if i == 6:  # mid-load, while both replicas hold requests
                os.kill(victim.pid, signal.SIGKILL)
                killed.set()
            return len(port.trace(frame).traces)

        with ThreadPoolExecutor(2) as pool:
            counts = list(pool.map(trace, range(16)))
        assert killed.is_set() and len(counts) == 16 and min(counts) > 0
        answered = port.querier.answered
        assert sum(answered.values()) == 16, answered
        assert answered["perception-2"] > answered.get("perception-1", 0)
        assert port.querier.retried >= 1, "the request the dead replica held went to the survivor"
        assert port.querier.instances(fresh=True) == ["perception-2"]
    finally:
        bus.close()
        stack.stop()


@pytest.mark.slow
def test_an_episode_completes_when_a_perception_replica_is_killed_in_it(tmp_path, executor_bin, monkeypatch):
    """The whole stack with two perception replicas; perception-1 is SIGKILLed right after it
    answered its first trace of the episode. The episode runs to its end on perception-2, and the
    recording shows every trace request answered once, none after the kill by the dead replica."""
    import os
    import signal

    from services.experiment import EpisodeRunner
    from services.recorder.reader import open_recording

    monkeypatch.setenv("LTODO_TIME_LIMIT", "7200")
    stack = launcher.Stack(run_dir=tmp_path, port=launcher.free_port(), scale={"perception": 2})
    stack.start(timeout=180.0)
    bus = ZenohBus.open("client", [stack.endpoint], [])
    killed_at: list[int] = []
    try:
        victim = next(c for c in stack.children if c.name == "perception-1")

        def on_exchange(_data: bytes, _key: str, received_ns: int) -> None:
            if not killed_at:
                os.kill(victim.pid, signal.SIGKILL)
                killed_at.append(received_ns)

        bus.subscribe_raw("ltodo/tap/perception/perception-1", on_exchange)
        result, status, decisions = EpisodeRunner(bus).run("-", "overhand", 1, max_actions=2, timeout=1200)
    finally:
        bus.close()
        stack.stop()
    assert killed_at, "perception-1 answered a trace and was killed"
    assert result.error == "" and status.error.code == 0, result.error
    assert result.actions >= 1 and decisions
    (path,) = [p for p in (tmp_path / "recordings").glob("*-ep1-*.mcap")]
    traces = open_recording(path).exchanges("ltodo/perception/trace")
    by = {x.instance for x in traces}
    assert by == {"perception-1", "perception-2"}, by
    assert all(x.error == "" for x in traces)
    after = [x for x in traces if x.received_ns > killed_at[0]]
    assert after and {x.instance for x in after} == {"perception-2"}
    assert answered_twice(traces) == [], "a request answered twice"
