"""Zenoh adapter of the simulator: the :class:`~services.simulator.world.World` on the bus.

| key | kind | what |
|---|---|---|
| ``ltodo/sim/scenario`` | queryable | load (or, with an empty name, reload) a scenario by name and seed |
| ``ltodo/sim/capture`` | queryable | render the overhead camera: RGB8, DEPTH32F (m), SEG32 + CameraModel |
| ``ltodo/sim/ground_truth`` | queryable | centrelines, pixels, visibility, crossings, knot types |
| ``ltodo/sim/step`` | queryable | lockstep only: advance ``steps`` fixed steps (after a motion, if named) |
| ``ltodo/sim/clock``, ``ltodo/sim/robot_state`` | publishers | after every advance of physics |
| ``ltodo/sim/robot_state`` | publisher | also every ``state_heartbeat`` s while physics is idle |
| ``ltodo/executor/setpoint`` | subscriber | joint setpoints; in lockstep each advances one control period |
| ``JointSetpoint.grippers`` | on the setpoints | OPEN / PINCH / CAGE at the tool point, before the setpoint |

In lockstep mode (the default) physics advances only on step requests and setpoints, so an episode
is deterministic whatever the machine's speed; otherwise a thread runs physics at wall-clock pace.
pybullet is not thread-safe and the bus runs each declaration's handler on its own thread: every
handler holds the one world lock.

At its real-time pace the executor streams setpoints at wall-clock pace whatever the simulator's
speed, so on a busy machine the simulator can run behind it: the executor's ``MotionResult`` may
arrive while setpoints are still queued here. The clock says which setpoints have been taken
(``last_command_id``, ``setpoints_taken``), and a step request can wait for a motion's last one
(``after_command_id``, ``after_setpoints``), so a capture or a measurement after a motion sees the
motion done.

At its lockstep pace (``executor-rs run --pace lockstep``) the executor instead streams as fast as
this service takes setpoints, keeping a small window ahead of what the clock reports taken; so a
clock is published after *every* setpoint taken (applied or refused), with the count already
including it, and the count of a command restarts at its setpoint 0 (a command id used again
must not look half-taken).

The measured robot state also goes out while physics stands still (in lockstep, between motions or
after an executor died mid-stream), every ``state_heartbeat`` seconds, as a robot driver streams
it whatever happens: an executor that starts takes its initial joint state from it, so a
restarted executor plans from where the arms are, not from home. These heartbeats repeat the last
header's sequence number (the same simulated instant) and never step physics, so a lockstep
episode stays the same whatever the wall clock does.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ltodo_msgs import camera_pb2, common_pb2, motion_pb2, sim_pb2
from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration
from services.runtime.replies import error_reply
from services.simulator.world import CameraModel, GraspError, PhysicsParams, ScenarioError, World
from services.simulator.world.grasp import quat_from_matrix
from services.simulator.world.health import Health, HealthMonitor, placement
from services.simulator.world.scenarios import SCENARIOS
from services.simulator.world.truth import GroundTruth

log = logging.getLogger(__name__)

MAX_STEPS_PER_REQUEST = 25_000  # 100 s at 250 Hz: longer requests would block the bus for minutes
DEFAULT_WAIT = 10.0  # s, a step request's wait for setpoints when it names none
MAX_WAIT = 600.0  # s, longest wait a step request may ask for
KEPT_COMMANDS = 64  # setpoint counts kept for this many recent commands
E = common_pb2


@dataclass
class SimulatorConfig(RuntimeConfig):
    """Settings of the simulator service."""

    scenario: str = setting("overhand", "scenario loaded at start (empty: an empty table)")
    seed: int = setting(0, "seed of the scenario loaded at start")
    lockstep: bool = setting(True, "advance physics only on step requests and setpoints")
    camera_width: int = setting(1032, "camera image width, pixels")
    camera_height: int = setting(772, "camera image height, pixels")
    physics_rate: float = setting(250.0, "physics steps per simulated second, Hz")
    control_period: float = setting(0.004, "executor control period, s (one setpoint in lockstep)")
    state_heartbeat: float = setting(
        0.2, "robot state published this often while physics is idle, s (0: only after each advance)"
    )


def _vec3(v) -> common_pb2.Vector3:
    return common_pb2.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _vec2(v) -> common_pb2.Vector2:
    return common_pb2.Vector2(x=float(v[0]), y=float(v[1]))


def camera_to_proto(cam: CameraModel) -> camera_pb2.CameraModel:
    q = quat_from_matrix(cam.world_from_camera[:3, :3])  # the simulator's own arithmetic: see grasp.py
    pose = common_pb2.Pose(
        position=_vec3(cam.world_from_camera[:3, 3]),
        orientation=common_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return camera_pb2.CameraModel(
        width=cam.width,
        height=cam.height,
        fx=cam.fx,
        fy=cam.fy,
        cx=cam.cx,
        cy=cam.cy,
        world_from_camera=pose,
        near=cam.near,
        far=cam.far,
    )


def health_to_proto(h: Health, off_table: bool, on_robot: bool, releases: int = 0) -> sim_pb2.SceneHealth:
    return sim_pb2.SceneHealth(
        max_joint_gap=h.max_joint_gap,
        max_penetration=h.max_penetration,
        max_cage_offset=h.max_cage_offset,
        samples=h.samples,
        cable_off_table=off_table,
        cable_on_robot=on_robot,
        max_grasp_force=h.max_grasp_force,
        grasps_missed=h.grasps_missed,
        grasps_made=h.grasps_made,
        tension_releases=releases,
    )


def truth_to_proto(truth: GroundTruth, header: common_pb2.Header) -> sim_pb2.GroundTruth:
    msg = sim_pb2.GroundTruth(header=header, scenario=truth.scenario, seed=truth.seed)
    for c in truth.cables:
        msg.cables.append(
            sim_pb2.CableTruth(
                cable_index=c.index,
                centreline=[_vec3(p) for p in c.centreline],
                pixels=[_vec2(p) for p in c.pixels],
                visible=[bool(v) for v in c.visible],
                endpoint_a=_vec2(c.endpoint_a),
                endpoint_b=_vec2(c.endpoint_b),
                knot_type=c.knot_type,
                segment_id_base=c.segment_id_base,
                adapter_pixel=None if c.adapter_pixel is None else _vec2(c.adapter_pixel),
            )
        )
    for x in truth.crossings:
        msg.crossings.append(
            sim_pb2.CrossingTruth(
                pixel=_vec2(x.pixel),
                over_cable=x.over_cable,
                over_segment=x.over_segment,
                under_cable=x.under_cable,
                under_segment=x.under_segment,
                height_gap=x.height_gap,
            )
        )
    return msg


class Simulator(Service):
    """The pybullet world behind the simulator's keys."""

    name = "simulator"
    config_class = SimulatorConfig
    declarations = [
        Declaration("ltodo/sim/capture", "queryable"),
        Declaration("ltodo/sim/scenario", "queryable"),
        Declaration("ltodo/sim/step", "queryable"),
        Declaration("ltodo/sim/ground_truth", "queryable"),
        Declaration("ltodo/sim/clock", "publisher"),
        Declaration("ltodo/sim/robot_state", "publisher"),
        Declaration("ltodo/executor/setpoint", "subscriber"),
    ]
    capabilities = ["capture", "scenarios", "lockstep", "ground_truth", "setpoints", "grippers"]

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.world: World | None = None
        self.camera_error = ""
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._seq = 0
        self._rtf = 0.0
        self.loaded = threading.Event()
        self._taken: OrderedDict[int, int] = OrderedDict()  # command id -> setpoints taken
        self._last_command = 0
        self._setpoint_taken = threading.Condition(self.lock)
        self._asked_steps = 0  # steps of the step request being run (0: setpoints move the world)
        self.health = HealthMonitor(during=self._what_moved)

    # --- setup ----------------------------------------------------------------------------------
    def run(self, ctx: ServiceContext) -> None:
        cfg: SimulatorConfig = ctx.cfg  # type: ignore[assignment]
        self.cfg = cfg
        self.ctx = ctx
        substeps = cfg.control_period * cfg.physics_rate
        if not cfg.physics_rate > 0 or abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"control_period x physics_rate must be a whole number of steps, got {cfg.control_period} x "
                f"{cfg.physics_rate}"
            )
        self.substeps = int(round(substeps))
        try:
            camera = CameraModel.overhead(cfg.camera_width, cfg.camera_height)
        except ValueError as exc:
            self.camera_error = f"camera misconfigured: {exc}"
            log.error("%s", self.camera_error)
            camera = CameraModel.overhead()
        self.world = World(camera, PhysicsParams(rate=cfg.physics_rate))
        self.clock_pub = ctx.publisher("ltodo/sim/clock")
        self.state_pub = ctx.publisher("ltodo/sim/robot_state")
        ctx.queryable("ltodo/sim/scenario", self.on_scenario)
        ctx.queryable("ltodo/sim/capture", self.on_capture)
        ctx.queryable("ltodo/sim/ground_truth", self.on_ground_truth)
        ctx.queryable("ltodo/sim/step", self.on_step)
        ctx.subscribe("ltodo/executor/setpoint", self.on_setpoint)
        ctx.details.update({"lockstep": str(cfg.lockstep), "physics_rate": str(cfg.physics_rate)})
        start = threading.Thread(target=self._initial_load, name="sim-load", daemon=True)
        start.start()
        self._threads.append(start)
        if not (math.isfinite(cfg.state_heartbeat) and cfg.state_heartbeat >= 0):
            raise ValueError(
                f"state_heartbeat must be a finite number of seconds >= 0, got {cfg.state_heartbeat}"
            )
        self._state_at = time.monotonic()
        if cfg.state_heartbeat > 0:
            beat = threading.Thread(target=self._heartbeat, name="sim-state-heartbeat", daemon=True)
            beat.start()
            self._threads.append(beat)
        if not cfg.lockstep:
            loop = threading.Thread(target=self._free_run, name="sim-free-run", daemon=True)
            loop.start()
            self._threads.append(loop)

    def _initial_load(self) -> None:
        try:
            if self.cfg.scenario:
                with self.lock:
                    info = self.world.load(self.cfg.scenario, self.cfg.seed)
                    self.health.reset()
                    self.ctx.details["scenario"] = f"{info.name}/{info.seed}"
        except ScenarioError as exc:
            log.error("start scenario not loaded: %s", exc)
        finally:
            self.loaded.set()

    def _free_run(self) -> None:
        """Wall-clock pace: step in small batches, sleep the rest of each batch's sim time."""
        self.loaded.wait()
        batch = max(1, int(self.cfg.physics_rate / 50))
        while not self._stop.is_set():
            t0 = time.monotonic()
            with self.lock:
                self._advance(batch)
            spare = batch / self.cfg.physics_rate - (time.monotonic() - t0)
            if spare > 0:
                self._stop.wait(spare)

    def _heartbeat(self) -> None:
        """Publish the measured robot state while physics is idle (see the module's docstring)."""
        self.loaded.wait()
        period = self.cfg.state_heartbeat
        while not self._stop.wait(period / 2):
            with self.lock:
                if self.world is None or self.world.robot is None:
                    continue
                if time.monotonic() - self._state_at < period:
                    continue
                header = common_pb2.Header(stamp_ns=self._sim_ns(), seq=self._seq, frame_id="yumi_base")
                self.state_pub.put(self._robot_state(header))
                self._state_at = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        with self.lock:
            if self.world is not None:
                self.world.close()
                self.world = None

    # --- helpers --------------------------------------------------------------------------------
    def _header(self, frame_id: str = "world") -> common_pb2.Header:
        self._seq += 1
        return common_pb2.Header(stamp_ns=self._sim_ns(), seq=self._seq, frame_id=frame_id)

    def _sim_ns(self) -> int:
        return int(round(self.world.steps * 1e9 / self.cfg.physics_rate))

    def _clock(self) -> sim_pb2.SimClock:
        return sim_pb2.SimClock(
            sim_time_ns=self._sim_ns(),
            step=self.world.steps,
            real_time_factor=self._rtf,
            last_command_id=self._last_command,
            setpoints_taken=self._taken.get(self._last_command, 0),
        )

    def _what_moved(self) -> str:
        """What is stepping physics now (lock held), for the health log: derived from the counts
        only when a check fails, so the 250 Hz setpoint path formats nothing."""
        c = self._last_command
        if self._asked_steps:
            return f"{self._asked_steps} steps asked after command {c}"
        return f"setpoint {self._taken.get(c, 0) - 1} of command {c}"

    def _advance(self, steps: int) -> None:
        """Step physics (lock held) and publish the clock and the robot state."""
        t0 = time.perf_counter()
        self.world.step(steps)
        self.health.stepped(self.world, steps)
        wall = time.perf_counter() - t0
        if wall > 0:
            self._rtf = steps / self.cfg.physics_rate / wall
        self.clock_pub.put(self._clock())
        self.state_pub.put(self._robot_state())
        self._state_at = time.monotonic()

    def _robot_state(self, header: common_pb2.Header | None = None) -> motion_pb2.RobotState:
        state = self.world.robot_state()
        kinds = {"open": 0, "pinch": 1, "cage": 2}
        msg = motion_pb2.RobotState(header=header if header is not None else self._header("yumi_base"))
        for arm in ("left", "right"):
            s = state[arm]
            getattr(msg, f"{arm}_position").values.extend(s["position"].tolist())
            getattr(msg, f"{arm}_velocity").values.extend(s["velocity"].tolist())
            g = getattr(msg, f"{arm}_gripper")
            g.opening = s["opening"]
            g.grasp = kinds[s["grasp"]]
        return msg

    # --- handlers -------------------------------------------------------------------------------
    def on_scenario(self, req: sim_pb2.ScenarioRequest) -> sim_pb2.ScenarioReply:
        with self.lock:
            name = req.name or self.world.scenario
            if not name:
                return error_reply(
                    sim_pb2.ScenarioReply, E.ERROR_CODE_MALFORMED, "no scenario name and none loaded"
                )
            if name not in SCENARIOS:
                return error_reply(
                    sim_pb2.ScenarioReply,
                    E.ERROR_CODE_MALFORMED,
                    f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}",
                )
            try:
                info = self.world.load(name, req.seed)
            except ScenarioError as exc:
                return error_reply(sim_pb2.ScenarioReply, E.ERROR_CODE_INTERNAL, str(exc))
            self.health.reset()
            self.ctx.details["scenario"] = f"{info.name}/{info.seed}"
            self.clock_pub.put(self._clock())
            return sim_pb2.ScenarioReply(
                name=info.name, seed=info.seed, cable_count=len(info.knot_types), knot_types=info.knot_types
            )

    def on_capture(self, req: camera_pb2.CaptureRequest) -> camera_pb2.CaptureReply:
        if self.camera_error:
            return error_reply(camera_pb2.CaptureReply, E.ERROR_CODE_BAD_IMAGE, self.camera_error)
        with self.lock:
            r = self.world.capture()
            cam = self.world.camera
            header = self._header("camera")
        h, w = cam.height, cam.width
        frame = camera_pb2.Frame(header=header, camera=camera_to_proto(cam))
        frame.rgb.CopyFrom(
            camera_pb2.Image(
                header=header,
                width=w,
                height=h,
                format=camera_pb2.PIXEL_FORMAT_RGB8,
                step=3 * w,
                data=r.rgb.tobytes(),
            )
        )
        if req.with_depth:
            frame.depth.CopyFrom(
                camera_pb2.Image(
                    header=header, width=w, height=h, format=camera_pb2.PIXEL_FORMAT_DEPTH32F, step=4 * w,
                    data=r.depth.astype("<f4").tobytes(),
                )
            )  # fmt: skip
        if req.with_segmentation:
            frame.segmentation.CopyFrom(
                camera_pb2.Image(
                    header=header, width=w, height=h, format=camera_pb2.PIXEL_FORMAT_SEG32, step=4 * w,
                    data=r.segmentation.astype("<i4").tobytes(),
                )
            )  # fmt: skip
        return camera_pb2.CaptureReply(frame=frame)

    def on_ground_truth(self, _req: sim_pb2.GroundTruthRequest) -> sim_pb2.GroundTruthReply:
        if self.camera_error:
            return error_reply(sim_pb2.GroundTruthReply, E.ERROR_CODE_BAD_IMAGE, self.camera_error)
        with self.lock:
            truth = self.world.ground_truth()
            msg = truth_to_proto(truth, self._header())
            self.health.sample(self.world)
            off, on_robot = placement(self.world)
            msg.health.CopyFrom(health_to_proto(self.health.health, off, on_robot, self.world.slips))
            return sim_pb2.GroundTruthReply(truth=msg)

    def on_step(self, req: sim_pb2.StepRequest) -> sim_pb2.StepReply:
        if not self.cfg.lockstep:
            return error_reply(
                sim_pb2.StepReply, E.ERROR_CODE_UNSUPPORTED, "not in lockstep mode: physics runs freely"
            )
        if req.steps > MAX_STEPS_PER_REQUEST:
            return error_reply(
                sim_pb2.StepReply,
                E.ERROR_CODE_MALFORMED,
                f"at most {MAX_STEPS_PER_REQUEST} steps per request, got {req.steps}",
            )
        wait = req.wait_timeout or DEFAULT_WAIT
        if not math.isfinite(wait):
            return error_reply(sim_pb2.StepReply, E.ERROR_CODE_NOT_FINITE, f"wait_timeout is {wait}")
        if not 0 < wait <= MAX_WAIT:
            msg = f"wait_timeout must be in (0, {MAX_WAIT}] s, got {wait}"
            return error_reply(sim_pb2.StepReply, E.ERROR_CODE_MALFORMED, msg)
        with self.lock:
            if req.after_command_id:
                ready = self._setpoint_taken.wait_for(
                    lambda: self._taken.get(req.after_command_id, 0) >= req.after_setpoints, timeout=wait
                )
                if not ready:
                    return error_reply(
                        sim_pb2.StepReply,
                        E.ERROR_CODE_TIMEOUT,
                        f"took {self._taken.get(req.after_command_id, 0)} of {req.after_setpoints} setpoints "
                        f"of command {req.after_command_id} in {wait} s",
                    )
            if req.steps:
                self._asked_steps = req.steps
                try:
                    self._advance(req.steps)
                finally:
                    self._asked_steps = 0
            return sim_pb2.StepReply(clock=self._clock())

    def on_setpoint(self, msg: motion_pb2.JointSetpoint, _key: str) -> None:
        """Carry out the setpoint's gripper commands, then move (and, in lockstep, step) once.

        Gripper commands ride on the setpoints (not on their own key) because Zenoh does not keep
        order across keys: a pinch must happen before the pull that follows it."""
        left = list(msg.left_position.values) or None
        right = list(msg.right_position.values) or None
        with self.lock:
            if self.world is None:  # stopped
                return
            for command in msg.grippers:
                self.on_gripper(command, _key)
            try:
                self.world.set_joint_targets(left, right)
            except ValueError as exc:
                log.warning("setpoint %d of command %d ignored: %s", msg.index, msg.command_id, exc)
                self._count_taken(msg.command_id, msg.index)
                self.clock_pub.put(self._clock())  # the executor's flow control counts it too
            else:
                # Counted before the step, so the clock published after it includes this setpoint.
                self._count_taken(msg.command_id, msg.index)
                if self.cfg.lockstep:
                    self._advance(self.substeps)
                else:
                    self.clock_pub.put(self._clock())

    def _count_taken(self, command_id: int, index: int) -> None:
        """One more setpoint of ``command_id`` taken (lock held); wakes step requests waiting on it.

        Setpoint 0 starts the count afresh: a command id used again is a new stream."""
        before = 0 if index == 0 else self._taken.pop(command_id, 0)
        self._taken.pop(command_id, None)
        self._taken[command_id] = before + 1
        while len(self._taken) > KEPT_COMMANDS:
            self._taken.popitem(last=False)
        self._last_command = command_id
        self._setpoint_taken.notify_all()

    def on_gripper(self, msg: motion_pb2.GripperCommand, _key: str) -> None:
        arms = {
            motion_pb2.ARM_LEFT: ["left"],
            motion_pb2.ARM_RIGHT: ["right"],
            motion_pb2.ARM_BOTH: ["left", "right"],
        }
        if msg.arm not in arms:
            log.warning("gripper command %d ignored: arm unspecified", msg.command_id)
            return
        with self.lock:
            for arm in arms[msg.arm]:
                self._gripper(arm, msg.action)

    def _gripper(self, arm: str, action: int) -> None:
        w = self.world
        if action == motion_pb2.GRIPPER_ACTION_OPEN:
            w.release(arm)
            w.robot.set_fingers(arm, 0.025)
            return
        kind = {motion_pb2.GRIPPER_ACTION_PINCH: "pinch", motion_pb2.GRIPPER_ACTION_CAGE: "cage"}.get(action)
        if kind is None:
            log.warning("gripper action %d ignored", action)
            return
        w.release(arm)
        radius = 0.005
        try:
            g = w.grasp(arm, kind)
            radius = w.cables[g.cable].params.radius
            self.health.health.grasps_made += 1
        except GraspError as exc:
            lag = float(np.abs(w.robot.state(arm).position - w.robot.targets[arm]).max())
            log.info("%s gripper closed on nothing: %s (arm %.3f rad from its setpoint)", arm, exc, lag)
            self.health.health.grasps_missed += 1
            radius = 0.0
        w.robot.set_fingers(arm, radius if kind == "pinch" else radius + 0.003)


def main() -> int:
    """Entry point of ``python -m services.simulator``."""
    return run_main(Simulator)
