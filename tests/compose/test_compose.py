"""The docker compose deployment, for real: images built by scripts/build-images.sh, compose.yaml
as users run it (`docker-compose`), each test in a compose project of its own on a free port.

Run by `bash scripts/test-compose.sh` (which builds the images first; `.ci/run` calls it when a
Docker engine is present), not by the default test command: marker ``compose``. Skipped with the
reason when no engine answers or the images are missing, unless LTODO_REQUIRE_COMPOSE=1 (CI), which
turns that skip into a failure.
"""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time

import pytest

from ltodo_msgs import motion_pb2, trace_pb2
from services import launcher
from services.compose import Compose, docker_ready
from tests.conftest import answered_twice

pytestmark = pytest.mark.compose

HOME = motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))
SERVICES = ("router", "executor", "simulator", "perception", "topology", "policy", "recorder")


@pytest.fixture(scope="module", autouse=True)
def _engine():
    why = docker_ready()
    if why:
        if os.environ.get("LTODO_REQUIRE_COMPOSE") == "1":
            pytest.fail(f"compose tests required here: {why}")
        pytest.skip(why)


@pytest.fixture
def project(tmp_path, request):
    """A compose project of its own (name, port, recordings dir), always taken down."""
    port = launcher.free_port()
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    name = re.sub(r"[^a-z0-9]", "", request.node.name.lower())[:40]
    compose = Compose(
        f"ltodotest{name}{os.getpid()}",
        env={"LTODO_PORT": str(port), "LTODO_RECORDINGS": str(recordings), "LTODO_CONFIG_DIR": str(tmp_path)},
    )
    compose.port = port  # type: ignore[attr-defined]
    compose.recordings = recordings  # type: ignore[attr-defined]
    yield compose
    print(compose.logs()[-8000:])  # pytest shows it only when the test failed
    compose.down()


def _episode(compose: Compose, timeout: float = 1500.0) -> subprocess.CompletedProcess:
    """`docker-compose up --exit-code-from episode`: the whole deployment, one episode, then down."""
    return compose.run(
        "up", "--no-build", "--exit-code-from", "episode", *SERVICES, "episode", timeout=timeout, check=False
    )


def _bus(compose: Compose, env: dict[str, str] | None = None):
    from services.runtime.bus import ZenohBus

    return ZenohBus.open("client", [f"tcp/127.0.0.1:{compose.port}"], [], env=env or {})  # type: ignore[attr-defined]


def test_compose_up_runs_one_episode_and_leaves_its_recording_and_report(project):
    project.env["LTODO_MAX_ACTIONS"] = "4"
    proc = _episode(project)
    out = proc.stdout + proc.stderr
    assert "ground truth:" in out, out[-6000:]  # the episode ran to its end and was scored
    policy_line = next(line for line in out.splitlines() if "policy: " in line and " after " in line)
    assert re.search(r"after \d+ actions", policy_line), policy_line
    (mcap,) = list(project.recordings.glob("ltodo-*-ep*.mcap"))
    assert mcap.with_suffix(".html").exists(), "the recorder wrote the episode's report on the host"
    from services.recorder.reader import open_recording

    rec = open_recording(mcap)
    assert rec.exchanges("ltodo/perception/trace"), "the recording holds the episode's traces"
    assert rec.exchanges("ltodo/sim/capture"), "and its frames"


def test_replicas_share_trace_requests_each_served_once(project):
    from benchmarks.scaling import measure, trace_request

    project.up(["router", "perception"], scale={"perception": 2})
    project.wait_healthy(["perception"], timeout=300)
    bus = _bus(project)
    try:
        cpu = {c[:12]: (lambda c=c: project.cpu_seconds(c)) for c in project.containers("perception")}
        row = measure(bus, trace_request(5), 2, 12, 2, cpu)
    finally:
        bus.close()
    assert sum(row["served"].values()) == 12 and len(row["served"]) == 2, row
    assert min(row["served"].values()) >= 3, row  # both replicas took a share
    assert min(row["cpu_s"].values()) > 0.2 * max(row["cpu_s"].values()), row  # both did work, none all


def test_router_restart_every_service_reconnects_by_itself(project):
    project.up(["router", "perception", "topology"])
    project.wait_healthy(["perception", "topology"], timeout=300)
    (router,) = project.containers("router")
    subprocess.run(["docker", "restart", "-t", "2", router], check=True, capture_output=True)
    t0 = time.monotonic()
    # the healthchecks ask through the router: healthy again only once each service is back on it
    time.sleep(6)
    project.wait_healthy(["router", "perception", "topology"], timeout=180)
    bus = _bus(project)
    try:
        from benchmarks.scaling import trace_request

        (reply,) = bus.query("ltodo/perception/trace", trace_request(5), trace_pb2.TraceReply, timeout=120)
        assert reply.traces, "perception answers through the restarted router"
    finally:
        bus.close()
    print(f"services healthy again {time.monotonic() - t0:.1f} s after the router restart")


def test_in_a_secure_deployment_only_the_policy_commands_the_executor(project, tmp_path):
    from services.access import write_users
    from services.runtime.bus import NoReply

    users = write_users(tmp_path / "zenoh-users.txt", ["executor", *launcher.PYTHON_SERVICES, "operator"])
    os.chmod(tmp_path / "zenoh-users.txt", 0o644)  # read by the router container's own user
    project.env.update(
        {
            "LTODO_USERS": "/etc/ltodo/zenoh-users.txt",
            "LTODO_PACE": "realtime",  # no simulator here: the executor streams on the wall clock
            "LTODO_EXECUTOR_USER": "executor",
            "LTODO_EXECUTOR_PASSWORD": users["executor"],
        }
    )
    project.up(["router", "executor"])
    login = {n: {"LTODO_ZENOH_USER": n, "LTODO_ZENOH_PASSWORD": p} for n, p in users.items()}
    opened = []
    try:
        deadline = time.monotonic() + 120
        while True:  # the executor is up once it answers the policy
            try:
                policy = _bus(project, login["policy"])
                opened.append(policy)
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(2)
        watcher = _bus(project, login["simulator"])
        opened.append(watcher)
        moved: list[motion_pb2.JointSetpoint] = []
        got = threading.Event()
        watcher.subscribe(
            "ltodo/executor/setpoint", motion_pb2.JointSetpoint, lambda m, _k: (moved.append(m), got.set())
        )
        rogue = _bus(project, login["recorder"])
        opened.append(rogue)
        for _ in range(60):
            try:
                from ltodo_msgs import health_pb2

                if policy.query("ltodo/status/executor/*", None, health_pb2.ServiceStatus, timeout=2.0):
                    break
            except Exception:
                time.sleep(2)
        with pytest.raises(NoReply):
            rogue.query("ltodo/executor/command", HOME, motion_pb2.CommandAck, timeout=3.0)
        time.sleep(1.0)
        assert moved == [], "nothing moved on the rogue's command"
        (ack,) = policy.query("ltodo/executor/command", HOME, motion_pb2.CommandAck, timeout=10.0)
        assert ack.accepted, ack
        assert got.wait(10), "the policy's command moved the robot"
        with pytest.raises(Exception, match="connect"):
            opened.append(_bus(project, {"LTODO_ZENOH_USER": "policy", "LTODO_ZENOH_PASSWORD": "guess"}))
    finally:
        for bus in opened:
            bus.close()


def test_an_episode_completes_when_a_perception_replica_is_killed_in_it(project):
    """Two perception replicas; the one that answers the episode's first trace (its tap) is
    SIGKILLed then; the episode still runs to its end, and its recording shows every trace
    answered once, none by the dead replica after the kill."""
    from services.recorder.reader import open_recording

    project.env["LTODO_MAX_ACTIONS"] = "2"
    project.up(list(SERVICES), scale={"perception": 2})
    project.wait_healthy(["simulator", "perception", "topology", "policy", "recorder"], timeout=400)
    # the replica that answers the episode's first trace is killed (which one does is the
    # balancer's choice), so the rest of the episode's traces must go to the other
    by_host = {project.inspect(c, "{{.Config.Hostname}}"): c for c in project.containers("perception")}
    bus = _bus(project)
    killed_at: list[int] = []
    victim_instance: list[str] = []

    def on_exchange(_data: bytes, key: str, received_ns: int) -> None:
        if not killed_at:
            instance = key.rsplit("/", 1)[-1]
            project.kill(by_host[instance.removeprefix("perception-").rsplit("-", 1)[0]])
            killed_at.append(received_ns)
            victim_instance.append(instance)

    bus.subscribe_raw("ltodo/tap/perception/*", on_exchange)
    try:
        # a one-off episode container on the running deployment (`up` would stop everything
        # when the killed replica exits)
        proc = project.run("run", "--rm", "episode", timeout=1500, check=False)
        out = proc.stdout + proc.stderr
    finally:
        bus.close()
    assert killed_at, "a perception replica answered a trace and was killed"
    assert "ground truth:" in out, out[-6000:]
    (path,) = list(project.recordings.glob("ltodo-*-ep*.mcap"))
    traces = open_recording(path).exchanges("ltodo/perception/trace")
    assert all(x.error == "" for x in traces)
    after = [x for x in traces if x.received_ns > killed_at[0]]
    assert after and victim_instance[0] not in {x.instance for x in after}
    assert answered_twice(traces) == [], "a request answered twice"


def test_image_sizes_and_no_cuda_in_the_serving_image():
    sizes = {}
    for image in ("ltodo-python:dev", "ltodo-executor:dev"):
        out = subprocess.run(
            ["docker", "image", "inspect", "-f", "{{.Size}}", image],
            capture_output=True,
            text=True,
            check=True,
        )
        sizes[image] = int(out.stdout) / 1e6
    print(f"image sizes (MB): {sizes}")
    listing = subprocess.run(
        [
            "docker",
            "run",
            "--rm",
            "--entrypoint",
            "sh",
            "ltodo-python:dev",
            "-c",
            "find / -xdev \\( -name 'libcuda*' -o -name 'libcudart*' -o -name 'libcudnn*' "
            "-o -name 'libtorch*' \\) -print",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert listing.strip() == "", f"CUDA or torch libraries in the serving image:\n{listing}"
    assert sizes["ltodo-executor:dev"] < 120, sizes


def test_an_executor_container_killed_mid_primitive_and_started_again_the_episode_goes_on(project):
    """The executor container is SIGKILLed 300 setpoints into the episode's first primitive and
    started again (docker start): the policy sees the executor lost, waits, looks afresh (a new
    frame) and the episode runs to its end; the new executor's first setpoint is the measured
    state (no jump), as in tests/test_executor_restart.py for the local stack."""
    import numpy as np

    from ltodo_msgs import policy_pb2

    def joints(msg) -> np.ndarray:
        return np.array([*msg.left_position.values, *msg.right_position.values])

    project.env["LTODO_MAX_ACTIONS"] = "2"
    project.up(list(SERVICES))
    project.wait_healthy(
        ["executor", "simulator", "perception", "topology", "policy", "recorder"], timeout=400
    )
    (executor,) = project.containers("executor")
    bus = _bus(project)
    lock = threading.Lock()
    first: list[int] = []
    streamed = [0]
    killed = threading.Event()
    measured: list[tuple[int, np.ndarray]] = []
    after: list[tuple[int, motion_pb2.JointSetpoint]] = []
    decisions: list[policy_pb2.PolicyDecision] = []

    def on_setpoint(msg: motion_pb2.JointSetpoint, _key: str) -> None:
        with lock:
            if killed.is_set():
                after.append((time.time_ns(), msg))
                return
            first[:] = first or [msg.command_id]
            if msg.command_id == first[0]:
                streamed[0] += 1
                if streamed[0] == 300:
                    project.kill(executor)
                    killed.set()

    def on_state(msg: motion_pb2.RobotState, _key: str) -> None:
        with lock:
            measured.append((time.time_ns(), joints(msg)))

    def restart_when_killed() -> None:
        if killed.wait(900):
            subprocess.run(["docker", "start", executor], check=True, capture_output=True)

    bus.subscribe("ltodo/executor/setpoint", motion_pb2.JointSetpoint, on_setpoint)
    bus.subscribe("ltodo/sim/robot_state", motion_pb2.RobotState, on_state)
    bus.subscribe("ltodo/policy/decision", policy_pb2.PolicyDecision, lambda m, _k: decisions.append(m))
    restarter = threading.Thread(target=restart_when_killed, daemon=True)
    restarter.start()
    try:
        proc = project.run("run", "--rm", "episode", timeout=1500, check=False)
        out = proc.stdout + proc.stderr
    finally:
        bus.close()
    assert killed.is_set(), "the first primitive streamed 300 setpoints and the executor was killed"
    assert "ground truth:" in out, out[-6000:]
    branches = [d.branch for d in decisions]
    assert "executor_lost" in branches and "resume" in branches, branches
    resume = branches.index("resume")
    assert branches[resume + 1] == "observe", branches[resume:]
    assert decisions[resume + 1].frame_stamp_ns > decisions[branches.index("executor_lost")].frame_stamp_ns
    mine = [(t, sp) for t, sp in after if sp.command_id != first[0]]
    assert mine, "the restarted executor streamed the next primitive"
    t_first, sp = mine[0]
    where = [q for t, q in measured if t < t_first][-1]
    jump = float(np.max(np.abs(joints(sp) - where)))
    print(f"first setpoint after the restart: {jump:.6f} rad from the measured state")
    assert jump < 1e-3, jump
