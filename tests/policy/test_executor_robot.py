"""The robot port over the bus (services/policy/ports.py ``ExecutorRobot``) tells a lost executor
from a slow one: no reply to the command, its liveliness token gone, or another process answering
its health while a result is awaited is ``executor_lost``; ``wait_back`` waits for a ready, idle
executor. Played on the in-memory FakeBus with a scripted executor."""

from __future__ import annotations

import threading
import time

from ltodo.policy.actions import Home
from ltodo_msgs import common_pb2, health_pb2, motion_pb2
from services.policy.ports import ExecutorRobot
from services.runtime.bus import FakeBus

TOKEN = "ltodo/alive/executor/executor-1"


class FakeExecutor:
    """Accepts every command and never finishes one (the motion is "streaming"); answers health
    with ``pid`` and, while ``active`` is set, that command as running."""

    def __init__(self, bus: FakeBus, pid: int = 100) -> None:
        self.bus, self.pid, self.active = bus, pid, ""
        self.commands: list[motion_pb2.MotionCommand] = []
        bus.queryable("ltodo/executor/command", motion_pb2.MotionCommand, motion_pb2.CommandAck, self.command)
        bus.queryable(
            "ltodo/status/executor/executor-1",
            health_pb2.StatusRequest,
            health_pb2.ServiceStatus,
            self.status,
        )
        bus.liveliness_token(TOKEN)

    def command(self, cmd: motion_pb2.MotionCommand) -> motion_pb2.CommandAck:
        self.commands.append(cmd)
        self.active = str(cmd.command_id)
        return motion_pb2.CommandAck(command_id=cmd.command_id, accepted=True, planned_setpoints=100)

    def status(self, _req: health_pb2.StatusRequest) -> health_pb2.ServiceStatus:
        return health_pb2.ServiceStatus(
            service="executor",
            instance="executor-1",
            state=health_pb2.SERVICE_STATE_READY,
            pid=self.pid,
            details=[common_pb2.KeyValue(key="active_command_id", value=self.active)],
        )


def _robot(bus: FakeBus) -> ExecutorRobot:
    return ExecutorRobot(bus, lockstep=False, clear_view=False, timeout=60.0, watch=0.02)


def _run_then(robot: ExecutorRobot, action, event) -> object:
    """Run ``action`` on a thread; once the command is in, call ``event``; return the outcome."""
    out: list = []
    t = threading.Thread(target=lambda: out.append(robot.run(action)), daemon=True)
    t.start()
    time.sleep(0.1)
    event()
    t.join(timeout=30)
    assert not t.is_alive(), "the robot port hung"
    return out[0]


def test_a_token_lost_while_the_result_is_awaited_is_executor_lost():
    bus = FakeBus()
    executor = FakeExecutor(bus)
    outcome = _run_then(_robot(bus), Home(), lambda: bus.tokens.remove(TOKEN))
    assert len(executor.commands) == 1
    assert (outcome.status, outcome.code) == ("executor_lost", "UNAVAILABLE")
    assert "liveliness token is gone" in outcome.message


def test_a_restarted_executor_is_told_apart_by_its_pid():
    bus = FakeBus()
    executor = FakeExecutor(bus, pid=100)

    def restart() -> None:  # same instance name and token, another process
        executor.pid, executor.active = 200, ""

    outcome = _run_then(_robot(bus), Home(), restart)
    assert outcome.status == "executor_lost" and "restarted (pid 100 -> 200)" in outcome.message


def test_no_reply_to_the_command_is_executor_lost_and_a_slow_one_is_not():
    bus = FakeBus()
    outcome = _robot(bus).run(Home())
    assert (outcome.status, outcome.code) == ("executor_lost", "UNAVAILABLE")
    assert "no reply to the command" in outcome.message
    # there and streaming, only slow: the port keeps waiting until the result comes
    bus = FakeBus()
    FakeExecutor(bus)

    def finish() -> None:
        bus.publisher("ltodo/executor/result", motion_pb2.MotionResult).put(
            motion_pb2.MotionResult(
                command_id=int(_running_command(bus)), status=motion_pb2.MOTION_STATUS_SUCCEEDED
            )
        )

    assert _run_then(_robot(bus), Home(), finish).status == "succeeded"


def _running_command(bus: FakeBus) -> str:
    """The command id the fake executor says it runs."""
    (reply,) = bus.query("ltodo/status/executor/*", None, health_pb2.ServiceStatus)
    return {kv.key: kv.value for kv in reply.details}["active_command_id"]


def test_wait_back_needs_a_live_ready_idle_executor_and_is_bounded():
    bus = FakeBus()
    robot = _robot(bus)
    t0 = time.monotonic()
    assert robot.wait_back(0.3) is False and time.monotonic() - t0 >= 0.3
    executor = FakeExecutor(bus)
    executor.active = "12"  # still streaming an old command: it would refuse the next as BUSY
    assert robot.wait_back(0.3) is False
    executor.active = ""
    assert robot.wait_back(0.3) is True
    bus.tokens.remove(TOKEN)  # health answers but no token: not back
    assert robot.wait_back(0.2) is False
