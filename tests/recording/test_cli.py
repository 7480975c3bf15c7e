"""``ltodo record``, ``ltodo replay`` and ``ltodo inspect`` as a user runs them."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from ltodo_msgs import common_pb2, motion_pb2, policy_pb2, recorder_pb2, sim_pb2
from services.recorder.reader import open_recording
from services.recorder.writer import RecordingWriter
from services.runtime.bus import ZenohBus
from services.runtime.config import RuntimeConfig
from services.runtime.node import start
from tests.conftest import REPO
from tests.recording.conftest import ECHO_KEY, Echo

LTODO = [sys.executable, "-m", "services.cli"]


def ltodo(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*LTODO, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO)


@pytest.fixture
def recording(tmp_path):
    """A small episode file: statuses, setpoints 0.2 s apart, a decision, one exchange."""
    writer = RecordingWriter(tmp_path, "rec-t")
    t0 = time.time_ns()
    start_status = policy_pb2.EpisodeStatus(
        episode_id=1,
        outcome=policy_pb2.EPISODE_OUTCOME_RUNNING,
        details=[
            common_pb2.KeyValue(key="scenario", value="overhand"),
            common_pb2.KeyValue(key="seed", value="3"),
        ],
    )
    writer.offer_publication("ltodo/policy/status", start_status, t0)
    for i in range(4):
        sp = motion_pb2.JointSetpoint(command_id=1, index=i)
        writer.offer_publication("ltodo/executor/setpoint", sp, t0 + (i + 1) * 200_000_000)
    writer.offer_publication("ltodo/policy/decision", policy_pb2.PolicyDecision(branch="done"), t0 + 10**9)
    writer.offer_exchange(
        recorder_pb2.QueryExchange(
            header=common_pb2.Header(seq=0),
            key="ltodo/sim/step",
            request_type="ltodo_msgs.StepRequest",
            request=sim_pb2.StepRequest(steps=5).SerializeToString(),
            reply_type="ltodo_msgs.StepReply",
            reply=sim_pb2.StepReply().SerializeToString(),
            received_ns=t0 + 1,
            replied_ns=t0 + 2,
            service="simulator",
            instance="sim-1",
        )
    )
    files = writer.close()
    return files[-1]


def test_inspect_prints_keys_counts_times_metadata_and_dropped(recording):
    proc = ltodo("inspect", str(recording))
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "ltodo.episode: episode_id=1, scenario=overhand, seed=3" in out
    row = next(line for line in out.splitlines() if line.startswith("ltodo/executor/setpoint"))
    assert row.split()[:4] == ["ltodo/executor/setpoint", "publication", "ltodo_msgs.JointSetpoint", "4"]
    assert row.split()[4:] == ["0.200", "0.800"], "first/last seconds from the file's start"
    assert any(line.split()[:2] == ["ltodo/sim/step", "exchange"] for line in out.splitlines())
    assert "dropped: 0" in out and "ltodo.code: commit=" in out
    js = ltodo("inspect", "--json", str(recording))
    import json

    summary = json.loads(js.stdout)
    assert summary["topics"]["ltodo/policy/status"]["count"] == 1 and summary["dropped"] == 0


@pytest.mark.parametrize("command", ["inspect", "replay"])
def test_bad_files_get_one_clear_line_and_exit_2(tmp_path, recording, command):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path, needle in [
        (tmp_path / "missing.mcap", "no such file"),
        (text, "not an MCAP file"),
        (empty, "not an MCAP file"),
        (truncated, "not a complete MCAP file"),
    ]:
        extra = ["--port", "1"] if command == "replay" else []  # the file is refused before any bus
        proc = ltodo(command, str(path), *extra)
        assert proc.returncode == 2, (path, proc.stdout, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and str(path) in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr


def test_replay_republishes_on_the_original_keys_at_the_recorded_times(router, recording):
    got: list[tuple[str, object, float]] = []
    bus = ZenohBus.open("client", [router], [])
    try:
        for key, cls in [
            ("ltodo/executor/setpoint", motion_pb2.JointSetpoint),
            ("ltodo/policy/status", policy_pb2.EpisodeStatus),
            ("ltodo/policy/decision", policy_pb2.PolicyDecision),
        ]:
            bus.subscribe(key, cls, lambda m, k: got.append((k, m, time.monotonic())))
        time.sleep(0.5)
        proc = ltodo("replay", str(recording), "--connect", router, "--speed", "2", "--quiet")
        assert proc.returncode == 0, proc.stderr
        assert "replayed 6 of 6 messages on 3 keys" in proc.stdout
        deadline = time.monotonic() + 10
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.05)
        expected = [(m.topic, m.message) for m in open_recording(recording).messages()]

        def per_key(pairs) -> dict[str, list]:
            # one key's messages keep their order; across keys Zenoh (and this bus's one worker
            # per subscription) promise none, so a --fast replay may interleave them
            out: dict[str, list] = {}
            for k, m, *_ in pairs:
                out.setdefault(k, []).append(m)
            return out

        assert per_key(got) == per_key(expected), "paced: each key in the recorded order"
        # 0.6 s from the first setpoint to the last in the file; at twice the speed, 0.3 s (less
        # the arrival jitter of a loaded machine, which may delay the first more than the last; a
        # replay that did not wait takes milliseconds)
        times = [t for k, _m, t in got if k == "ltodo/executor/setpoint"]
        assert times[-1] - times[0] > 0.15, times
        # --fast: the same messages, no waiting
        got.clear()
        proc = ltodo("replay", str(recording), "--connect", router, "--fast", "--quiet", "--settle", "0.2")
        assert proc.returncode == 0, proc.stderr
        deadline = time.monotonic() + 10
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert per_key(got) == per_key(expected)
    finally:
        bus.close()


def test_record_records_a_live_system_until_the_duration(router, tmp_path, echo_registry):
    """A recorder process on a router while a service answers queries and a clock publishes."""
    served = ZenohBus.open("client", [router], [])
    client = ZenohBus.open("client", [router], [])
    stop = threading.Event()

    def traffic() -> None:
        # the clock is a batched key (registry): its producer publishes it in batches too, and
        # the recorder records it from those
        clock = client.publisher("ltodo/sim/clock", sim_pb2.SimClock, batch=client.stream_batcher("sim", "t"))
        i = 0
        while not stop.wait(0.1):
            i += 1
            clock.put(sim_pb2.SimClock(step=i))
            client.query(ECHO_KEY, common_pb2.KeyValue(key=str(i), value="v"), common_pb2.KeyValue)

    try:
        start(Echo(), RuntimeConfig(instance="echo-r"), served, echo_registry)
        thread = threading.Thread(target=traffic, daemon=True)
        thread.start()
        out = tmp_path / "rec"
        proc = ltodo("record", "--connect", router, "--out", str(out), "--duration", "4", "--quiet")
        stop.set()
        thread.join(5)
        assert proc.returncode == 0, proc.stderr
        (path,) = out.glob("*.mcap")
        assert f"wrote {path}" in proc.stdout and "dropped 0" in proc.stdout
        rec = open_recording(path)
        steps = [m.message.step for m in rec.messages("ltodo/sim/clock")]
        assert len(steps) >= 10 and steps == sorted(steps)
        exchanges = rec.exchanges(ECHO_KEY)
        assert len(exchanges) >= 10
        assert all(x.reply.key == "v" and x.reply.value == x.request.key for x in exchanges)
        assert {x.instance for x in exchanges} == {"echo-r"}
        assert rec.metadata["ltodo.recording"]["dropped"] == "0"
    finally:
        stop.set()
        client.close()
        served.close()


def test_record_refuses_a_bad_duration():
    proc = ltodo("record", "--duration", "0")
    assert proc.returncode == 2 and "--duration must be > 0" in proc.stderr
