"""The simulator service on the FakeBus: scenarios, capture, ground truth, lockstep, errors."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from ltodo_msgs import camera_pb2, common_pb2, motion_pb2, sim_pb2
from services.runtime.bus import FakeBus
from services.runtime.config import load_config
from services.runtime.node import start
from services.runtime.registry import Registry
from services.simulator.service import Simulator, SimulatorConfig

W, H = 160, 120


def boot(**settings):
    argv = []
    for key, value in {
        "scenario": "loops",
        "seed": 1,
        "camera_width": W,
        "camera_height": H,
        **settings,
    }.items():
        argv += [f"--{key.replace('_', '-')}", str(value)]
    cfg = load_config(SimulatorConfig, argv, env={})
    bus = FakeBus()
    service = Simulator()
    ctx = start(service, cfg, bus, Registry.load())
    assert service.loaded.wait(60)
    return service, bus, ctx


@pytest.fixture(scope="module")
def sim():
    service, bus, ctx = boot()
    yield service, bus, ctx
    service.stop()
    bus.close()


def q(bus, key, request, reply_type):
    (reply,) = bus.query(key, request, reply_type)
    return reply


def test_registry_and_status(sim):
    service, bus, ctx = sim
    Registry.load().check(Simulator.name, Simulator.declarations)
    assert ctx.details["scenario"] == "loops/1"
    assert "capture" in ctx.status().capabilities


def test_scenario_load_and_reload(sim):
    _service, bus, _ = sim
    reply = q(
        bus, "ltodo/sim/scenario", sim_pb2.ScenarioRequest(name="overhand", seed=4), sim_pb2.ScenarioReply
    )
    assert reply.error.code == common_pb2.ERROR_CODE_OK
    assert (reply.name, reply.seed, reply.cable_count, list(reply.knot_types)) == ("overhand", 4, 1, ["3_1"])
    again = q(bus, "ltodo/sim/scenario", sim_pb2.ScenarioRequest(seed=4), sim_pb2.ScenarioReply)
    assert again.name == "overhand" and list(again.knot_types) == ["3_1"]


def test_unknown_scenario_is_a_clear_error(sim):
    _service, bus, _ = sim
    reply = q(bus, "ltodo/sim/scenario", sim_pb2.ScenarioRequest(name="nope"), sim_pb2.ScenarioReply)
    assert reply.error.code == common_pb2.ERROR_CODE_MALFORMED
    assert "unknown scenario 'nope'" in reply.error.message and "overhand" in reply.error.message


def test_capture_sizes_and_bytes(sim):
    _service, bus, _ = sim
    reply = q(
        bus,
        "ltodo/sim/capture",
        camera_pb2.CaptureRequest(with_depth=True, with_segmentation=True),
        camera_pb2.CaptureReply,
    )
    assert reply.error.code == common_pb2.ERROR_CODE_OK
    f = reply.frame
    assert (f.camera.width, f.camera.height) == (W, H)
    assert (f.rgb.width, f.rgb.height, f.rgb.step, len(f.rgb.data)) == (W, H, 3 * W, W * H * 3)
    assert f.rgb.format == camera_pb2.PIXEL_FORMAT_RGB8
    assert len(f.depth.data) == W * H * 4 and f.depth.format == camera_pb2.PIXEL_FORMAT_DEPTH32F
    assert len(f.segmentation.data) == W * H * 4 and f.segmentation.format == camera_pb2.PIXEL_FORMAT_SEG32
    depth = np.frombuffer(f.depth.data, "<f4").reshape(H, W)
    seg = np.frombuffer(f.segmentation.data, "<i4").reshape(H, W)
    assert 0.9 < float(np.median(depth)) < 1.01  # the table, about 1 m below the camera
    assert len(np.unique(seg)) > 3
    rgb_only = q(bus, "ltodo/sim/capture", camera_pb2.CaptureRequest(), camera_pb2.CaptureReply)
    assert not rgb_only.frame.HasField("depth") and len(rgb_only.frame.rgb.data) == W * H * 3
    assert f.camera.world_from_camera.orientation.w != 0 or f.camera.world_from_camera.orientation.x != 0


def test_ground_truth_decodes(sim):
    _service, bus, _ = sim
    q(
        bus,
        "ltodo/sim/scenario",
        sim_pb2.ScenarioRequest(name="knot_distractors", seed=2),
        sim_pb2.ScenarioReply,
    )
    reply = q(bus, "ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply)
    assert reply.error.code == common_pb2.ERROR_CODE_OK
    truth = reply.truth
    assert truth.scenario == "knot_distractors" and truth.seed == 2
    assert len(truth.cables) >= 2
    assert truth.cables[0].knot_type in ("3_1", "4_1")
    c = truth.cables[0]
    assert len(c.centreline) == len(c.pixels) == len(c.visible) > 10
    assert (c.endpoint_a.x, c.endpoint_a.y) == (c.pixels[0].x, c.pixels[0].y)
    assert len(truth.crossings) >= 3
    assert all(x.height_gap > 0 for x in truth.crossings)


def test_lockstep_step_and_setpoints_advance_the_clock_exactly(sim):
    service, bus, _ = sim
    clocks = []
    bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, lambda m, _k: clocks.append(m))
    states = []
    bus.subscribe("ltodo/sim/robot_state", motion_pb2.RobotState, lambda m, _k: states.append(m))
    before = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(steps=0), sim_pb2.StepReply).clock
    after = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(steps=25), sim_pb2.StepReply).clock
    assert after.step == before.step + 25
    assert after.sim_time_ns == before.sim_time_ns + 25 * 4_000_000
    assert clocks[-1].step == after.step
    home = service.world.robot_state()
    left = home["left"]["position"] + 0.01
    for i in range(10):
        sp = motion_pb2.JointSetpoint(command_id=7, index=i)
        sp.left_position.values.extend(left.tolist())
        bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint).put(sp)
    now = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock
    assert now.step == after.step + 10  # one control period (4 ms = 1 step at 250 Hz) per setpoint
    assert len(states) >= 11 and len(states[-1].left_position.values) == 7
    assert states[-1].left_gripper.grasp == motion_pb2.GRASP_KIND_STATE_OPEN
    bad = motion_pb2.JointSetpoint(command_id=8)
    bad.left_position.values.extend([0.0] * 6)
    bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint).put(bad)  # logged, ignored
    assert q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step == now.step


def test_gripper_command_rides_on_a_setpoint_and_closes_on_nothing_at_home(sim):
    service, bus, _ = sim
    before = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step
    sp = motion_pb2.JointSetpoint(command_id=9)
    sp.grippers.add(command_id=9, arm=motion_pb2.ARM_LEFT, action=motion_pb2.GRIPPER_ACTION_PINCH)
    bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint).put(sp)
    assert "left" not in service.world.grasps  # nothing within reach of the tool point at home
    after = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step
    assert after == before + service.substeps  # the setpoint itself still advanced physics


def _setpoints(service, command_id: int, n: int) -> list[motion_pb2.JointSetpoint]:
    left = service.world.robot_state()["left"]["position"]
    out = []
    for i in range(n):
        sp = motion_pb2.JointSetpoint(command_id=command_id, index=i)
        sp.left_position.values.extend(left.tolist())
        out.append(sp)
    return out


def test_step_after_a_motion_waits_for_its_last_setpoint(sim):
    service, bus, _ = sim
    pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
    stream = _setpoints(service, 21, 12)
    for sp in stream[:4]:
        pub.put(sp)
    clock = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock
    assert (clock.last_command_id, clock.setpoints_taken) == (21, 4)

    def late() -> None:  # the rest of the stream arrives while the step request waits
        time.sleep(0.3)
        for sp in stream[4:]:
            pub.put(sp)

    t = threading.Thread(target=late)
    t0 = time.monotonic()  # before the thread starts, so its 0.3 s sleep is inside what is measured
    t.start()
    req = sim_pb2.StepRequest(steps=5, after_command_id=21, after_setpoints=12, wait_timeout=30)
    reply = q(bus, "ltodo/sim/step", req, sim_pb2.StepReply)
    waited = time.monotonic() - t0
    t.join()
    assert not reply.error.code, reply.error.message
    assert waited >= 0.25  # it did wait for the late setpoints
    assert (reply.clock.last_command_id, reply.clock.setpoints_taken) == (21, 12)
    assert reply.clock.step == clock.step + 8 * service.substeps + 5  # the rest, then the 5 asked for


def test_step_after_a_motion_times_out_without_stepping(sim):
    service, bus, _ = sim
    pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
    for sp in _setpoints(service, 22, 3):
        pub.put(sp)
    before = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step
    req = sim_pb2.StepRequest(steps=5, after_command_id=22, after_setpoints=4, wait_timeout=0.2)
    reply = q(bus, "ltodo/sim/step", req, sim_pb2.StepReply)
    assert reply.error.code == common_pb2.ERROR_CODE_TIMEOUT
    assert "3 of 4 setpoints of command 22" in reply.error.message
    assert q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step == before


def test_a_clock_follows_every_setpoint_taken_and_counts_it(sim):
    """The executor's lockstep pace keeps a window ahead of these counts: each setpoint taken,
    applied or refused, is followed by a clock that already counts it, and setpoint 0 restarts the
    count (a command id used again is a new stream)."""
    service, bus, _ = sim
    clocks: list[sim_pb2.SimClock] = []
    bus.subscribe("ltodo/sim/clock", sim_pb2.SimClock, lambda m, _k: clocks.append(m))
    pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
    stream = _setpoints(service, 23, 5)
    del stream[3].left_position.values[1:]  # a refused setpoint is taken (and counted) too
    for sp in stream:
        pub.put(sp)
    mine = [(c.last_command_id, c.setpoints_taken) for c in clocks if c.last_command_id == 23]
    assert mine == [(23, k) for k in range(1, 6)]
    clocks.clear()
    for sp in _setpoints(service, 23, 2):  # the same id again, from setpoint 0
        pub.put(sp)
    assert [c.setpoints_taken for c in clocks] == [1, 2]


@pytest.mark.parametrize(
    ("wait", "code"),
    [
        (float("nan"), common_pb2.ERROR_CODE_NOT_FINITE),
        (-1.0, common_pb2.ERROR_CODE_MALFORMED),
        (1e6, common_pb2.ERROR_CODE_MALFORMED),
    ],
)
def test_a_bad_wait_is_refused(sim, wait, code):
    _service, bus, _ = sim
    before = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step
    req = sim_pb2.StepRequest(steps=5, after_command_id=1, after_setpoints=1, wait_timeout=wait)
    assert q(bus, "ltodo/sim/step", req, sim_pb2.StepReply).error.code == code
    assert q(bus, "ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply).clock.step == before


def test_too_many_steps_is_refused(sim):
    _service, bus, _ = sim
    reply = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(steps=10**6), sim_pb2.StepReply)
    assert reply.error.code == common_pb2.ERROR_CODE_MALFORMED


def test_zero_size_camera_gets_an_error_reply():
    service, bus, _ctx = boot(camera_width=0, scenario="")
    try:
        reply = q(bus, "ltodo/sim/capture", camera_pb2.CaptureRequest(), camera_pb2.CaptureReply)
        assert reply.error.code == common_pb2.ERROR_CODE_BAD_IMAGE
        assert "positive" in reply.error.message
        truth = q(bus, "ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply)
        assert truth.error.code == common_pb2.ERROR_CODE_BAD_IMAGE
    finally:
        service.stop()
        bus.close()


def test_free_running_mode_refuses_step_requests():
    service, bus, _ctx = boot(lockstep="false", scenario="")
    try:
        reply = q(bus, "ltodo/sim/step", sim_pb2.StepRequest(steps=1), sim_pb2.StepReply)
        assert reply.error.code == common_pb2.ERROR_CODE_UNSUPPORTED
    finally:
        service.stop()
        bus.close()
