"""Fault test over the real local stack: the executor is SIGKILLed while it streams a primitive and
a new executor process is started. The policy waits for it, looks afresh and goes on to the end of
the episode; the new executor starts from the robot's measured state, so its first setpoint is
where the arms are (no jump to home), and the interrupted primitive is not resent as it was."""

from __future__ import annotations

import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from ltodo import yumi
from ltodo_msgs import motion_pb2
from services import launcher
from services.runtime.bus import ZenohBus

#: setpoints of the episode's first primitive streamed before the kill: well into its motion
#: (a grasp's approach alone is several hundred) and well before its end
KILL_AFTER = 300
#: the executor's default state tolerance, rad: a first setpoint further than this is a jump
TOLERANCE = 0.05


def _joints(msg) -> np.ndarray:
    return np.array([*msg.left_position.values, *msg.right_position.values])


@pytest.mark.slow
def test_an_executor_killed_mid_primitive_is_restarted_and_the_episode_goes_on(
    tmp_path, executor_bin, monkeypatch
):
    from services.experiment import EpisodeRunner
    from services.recorder.reader import open_recording

    monkeypatch.setenv("LTODO_TIME_LIMIT", "7200")
    stack = launcher.Stack(run_dir=tmp_path, port=launcher.free_port())
    stack.start(timeout=180.0)
    bus = ZenohBus.open("client", [stack.endpoint], [])
    lock = threading.Lock()
    first_command: list[int] = []
    streamed = [0]
    kill_now = threading.Event()
    killed_at: list[int] = []  # wall ns
    # (wall ns, joints) of every measured state, and the setpoints after the restart, in order
    measured: list[tuple[int, np.ndarray]] = []
    after: list[tuple[int, motion_pb2.JointSetpoint]] = []

    def on_setpoint(msg: motion_pb2.JointSetpoint, _key: str) -> None:
        with lock:
            if killed_at:
                after.append((time.time_ns(), msg))
                return
            if not first_command:
                first_command.append(msg.command_id)
            if msg.command_id == first_command[0]:
                streamed[0] += 1
                if streamed[0] == KILL_AFTER:
                    kill_now.set()

    def on_state(msg: motion_pb2.RobotState, _key: str) -> None:
        with lock:
            measured.append((time.time_ns(), _joints(msg)))

    try:
        bus.subscribe("ltodo/executor/setpoint", motion_pb2.JointSetpoint, on_setpoint)
        bus.subscribe("ltodo/sim/robot_state", motion_pb2.RobotState, on_state)
        with ThreadPoolExecutor(1) as pool:
            episode = pool.submit(EpisodeRunner(bus).run, "-", "overhand", 1, max_actions=2, timeout=1200)
            assert kill_now.wait(600), "the first primitive never streamed"
            with lock:
                killed_at.append(time.time_ns())
            new = stack.restart("executor-1", signal.SIGKILL, timeout=180.0)
            result, status, decisions = episode.result(timeout=1500)
        log = (tmp_path / "logs" / "executor-1.log").read_text(errors="replace")
    finally:
        bus.close()
        stack.stop()
    assert new.pid and result.error == "" and status.error.code == 0, result.error

    # The policy saw the loss, waited, and looked afresh before it decided anything else.
    branches = [d.branch for d in decisions]
    assert "executor_lost" in branches and "resume" in branches, branches
    lost = branches.index("executor_lost")
    resume = branches.index("resume")
    assert branches[lost - 1] == "outcome" and decisions[lost - 1].outcome == "executor_lost"
    assert decisions[lost - 1].command.WhichOneof("primitive") not in (None, "home")
    assert branches[resume + 1] == "observe", branches[resume:]
    assert decisions[resume + 1].frame_stamp_ns > decisions[lost].frame_stamp_ns, "a new frame"
    # the episode went on: another primitive ran on the new executor and the episode ended
    assert status.actions == 2 and branches[-1] in ("stop", "done"), branches

    # The new executor started from the measured state, and its first setpoint is where the arms were.
    assert "starting from the robot's measured state" in log, log[-3000:]
    # (setpoints of the killed stream still on their way at the kill are not the new executor's)
    after = [(t, sp) for t, sp in after if sp.command_id != first_command[0]]
    assert after, "the new executor streamed nothing"
    t_first, first = after[0]
    before = [q for t, q in measured if t < t_first]
    assert before, "no measured state before the new executor's first setpoint"
    where = before[-1]
    jump = float(np.max(np.abs(_joints(first) - where)))
    home = np.array([*yumi.HOME["left"], *yumi.HOME["right"]])
    away = float(np.max(np.abs(where - home)))
    print(
        f"first setpoint after the restart: {jump:.6f} rad from the measured state, {away:.3f} rad from home"
    )
    # one control period of a jerk-limited start from rest: micro-radians (far inside the tolerance)
    assert jump < 1e-3, f"first setpoint {jump:.4f} rad from the measured state"
    assert away > 2 * TOLERANCE, f"the arms were only {away:.4f} rad from home: the kill proves nothing"

    # The recording: after the kill, a capture (the fresh look) came before the first command,
    # and that command went to the new executor.
    (path,) = list((tmp_path / "recordings").glob("*-ep1-*.mcap"))
    rec = open_recording(path)
    captures = [x.received_ns for x in rec.exchanges("ltodo/sim/capture") if x.received_ns > killed_at[0]]
    commands = [x for x in rec.exchanges("ltodo/executor/command") if x.received_ns > killed_at[0]]
    assert commands and captures and min(captures) < commands[0].received_ns
    assert commands[0].instance == "executor-1" and commands[0].reply is not None
