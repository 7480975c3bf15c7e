"""The simulated world as a plain Python library: table, YuMi, cables, grasps, camera, ground truth.

Typical use::

    world = World()                      # own pybullet client (DIRECT, no display)
    info = world.load("overhand", seed=3)
    world.step(250)                      # one simulated second at 250 Hz
    frame = world.capture()              # RGB, depth (m), segmentation
    truth = world.ground_truth(frame)
    world.grasp("v", "pinch", point)     # a virtual gripper; "left"/"right" grasp at an arm's TCP
    world.move_grasp("v", point + [0, 0.1, 0]); world.step(300); world.release("v")
    world.close()

Everything is deterministic: the same calls from a fresh :meth:`load` give bit-identical states.
pybullet is not thread-safe; callers that share a world between threads must hold one lock.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from services.simulator.world import grasp as grasps
from services.simulator.world import invariant
from services.simulator.world.cable import Cable, resample_chain
from services.simulator.world.camera import CameraModel, Render, render
from services.simulator.world.health import cage_offset
from services.simulator.world.layout import lift
from services.simulator.world.robot import ARMS, TABLE_URDF, Robot
from services.simulator.world.scenarios import SCENARIOS, WORKSPACE, SceneDesign
from services.simulator.world.truth import CableTruth, GroundTruth, image_crossings, knot_type, visibility

SETTLE_DRIFT = 0.02  # m a settled cable may lie outside the spawn workspace (still in view)


class ScenarioError(ValueError):
    """Unknown scenario, or no valid scene could be generated for a seed."""


class GraspError(ValueError):
    """A grasp request that cannot be served (nothing near the point, gripper busy, ...)."""


@dataclass(frozen=True)
class PhysicsParams:
    """Solver settings. 250 Hz matches the executor's 4 ms control period (one step per setpoint)."""

    rate: float = 250.0  # steps per simulated second
    solver_iterations: int = 50
    gravity: float = 9.81
    table_friction: float = 1.0
    settle_max: float = 4.0  # s of settling at most
    settle_min: float = 0.8  # s of settling at least
    settle_speed: float = 0.01  # m/s: settled when every capsule is slower
    max_attempts: int = 100
    # Tension limit of every grasp. The capsule chain shows tension as stretch (about 0.3 N/mm;
    # measured here: a pull on a tightening overhand knot opened a joint 5 mm at 4 N at the pinch,
    # 9 mm at 6 N, and tore it, 90+ mm, below 10 N), so stretch is the simulator's tension gauge: once
    # a joint of a held cable opens past ``stretch_limit`` m, every grasp on that cable lets go, as a
    # real robot stops a pull on rising force. Checked every ``stretch_check_every`` steps; 0 or
    # less turns the limit off.
    stretch_limit: float = 0.008
    stretch_check_every: int = 5
    # The same for the force that presses strands together: contacts are soft (penetration grows
    # with contact force), so a held cable whose strands overlap by more than ``press_limit`` m is
    # being pulled hard through itself; the grasps let go. 0 or less turns it off.
    press_limit: float = 0.004
    # And for a cable forced against a cage's bars: the cable touches a bar at 3 mm from the cage's
    # centre (bar axes at radius + 6 mm, bars 3 mm); past ``cage_press_limit`` m it is being pushed
    # into them (clean pulls stay within 4.3 mm), and a harder pull pushes it through: let go.
    cage_press_limit: float = 0.007


@dataclass
class SceneInfo:
    """What :meth:`World.load` made."""

    name: str
    seed: int
    attempt: int
    knot_types: list[str]
    settle_steps: int
    rejected: dict[str, int]


@dataclass
class SceneChecks:
    """Health of the current scene: fastest capsule (m/s), most stretched joint (m), deepest
    penetration between two bodies (m, positive = overlap)."""

    max_speed: float
    max_joint_gap: float
    max_penetration: float


class World:
    """One pybullet world (its own DIRECT client)."""

    def __init__(
        self, camera: CameraModel | None = None, physics: PhysicsParams | None = None, robot: bool = True
    ):
        import pybullet as p

        self.p = p
        self.camera = camera or CameraModel()
        self.physics = physics or PhysicsParams()
        if not self.physics.rate > 0:
            raise ValueError(f"physics rate must be positive, got {self.physics.rate}")
        self.with_robot = robot
        self.client = p.connect(p.DIRECT)
        self.dt = 1.0 / self.physics.rate
        self.steps = 0
        self.scenario = ""
        self.seed = 0
        self.cables: list[Cable] = []
        self.robot: Robot | None = None
        self.table = -1
        self.grasps: dict[str, grasps.Grasp] = {}
        self.virtual: dict[str, grasps.VirtualGripper] = {}
        self._tcp_prev: dict[str, np.ndarray] = {}
        self._last_render: Render | None = None
        self.slips = 0  # grasps let go at the tension (stretch) limit since the scenario was loaded
        self._reset_world()

    # --- lifecycle ------------------------------------------------------------------------------
    def close(self) -> None:
        if self.client >= 0:
            self.p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    @property
    def sim_time(self) -> float:
        return self.steps * self.dt

    @property
    def _pc(self) -> dict:
        return {"physicsClientId": self.client}

    def _reset_world(self) -> None:
        p = self.p
        p.resetSimulation(**self._pc)
        p.setGravity(0, 0, -self.physics.gravity, **self._pc)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=self.physics.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            **self._pc,
        )
        self.table = p.loadURDF(str(TABLE_URDF), useFixedBase=True, **self._pc)
        p.changeDynamics(
            self.table, -1, lateralFriction=self.physics.table_friction, restitution=0.0, **self._pc
        )
        self.robot = Robot(self.client) if self.with_robot else None
        self.cables = []
        self.grasps = {}
        self.virtual = {}
        self._tcp_prev = {}
        self._last_render = None
        self.steps = 0
        self.slips = 0

    # --- scenarios ------------------------------------------------------------------------------
    def load(self, name: str, seed: int) -> SceneInfo:
        """Reset the world and build scenario ``name`` for ``seed`` (settled and verified)."""
        if name not in SCENARIOS:
            raise ScenarioError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}")
        if not 0 <= int(seed) < 2**64:
            raise ScenarioError(f"seed must be in [0, 2**64), got {seed}")
        return self.build(name, int(seed), SCENARIOS[name])

    def build(self, name: str, seed: int, generator) -> SceneInfo:
        """Build a scene from ``generator(rng) -> SceneDesign`` (what :meth:`load` does with a
        registered scenario): attempt ``k`` draws from ``SeedSequence([seed, k, crc32(name)])`` until a design
        lifts, fits, settles and keeps its intended knot types (``k`` and a checksum of ``name`` join
        the seed, so scenarios with the same seed are independent)."""
        rejected: dict[str, int] = {}
        for attempt in range(self.physics.max_attempts):
            rng = np.random.default_rng(
                np.random.SeedSequence([int(seed), attempt, zlib.crc32(name.encode())])
            )
            design = generator(rng)
            reason = self._try_build(design, rng)
            if reason is None:
                self.scenario, self.seed = name, int(seed)
                settle = self._settle()
                types = [knot_type(c.axis_points(self.client)) for c in self.cables]
                inside = all(WORKSPACE.contains(c[:, :2], margin=-SETTLE_DRIFT) for c in self.centrelines())
                if not inside:
                    reason = "drifted out of the workspace while settling"
                elif types != [c.knot_type for c in design.cables]:
                    reason = "knot type changed while settling"
                elif self.checks().max_penetration >= 0.001:
                    reason = "strands interpenetrate after settling"
                else:
                    self.steps = 0
                    return SceneInfo(name, int(seed), attempt, types, settle, rejected)
            rejected[reason] = rejected.get(reason, 0) + 1
        raise ScenarioError(
            f"no valid {name!r} scene for seed {seed} in {self.physics.max_attempts} attempts: {rejected}"
        )

    def _try_build(self, design: SceneDesign, rng: np.random.Generator) -> str | None:
        """Prepare and spawn a design; the reason it was rejected, or None."""
        joints = prepare(design, rng)
        if isinstance(joints, str):
            return joints
        self._reset_world()
        for j, c in zip(joints, design.cables, strict=True):
            self.cables.append(Cable.spawn(self.client, j, c.params, rng))
        return None

    def _settle(self) -> int:
        ph = self.physics
        n_min = int(ph.settle_min * ph.rate)
        n_max = int(ph.settle_max * ph.rate)
        done = 0
        while done < n_max:
            self.step(25)
            done += 25
            if done >= n_min and self.max_speed() < ph.settle_speed:
                break
        return done

    # --- stepping -------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance physics by ``n`` fixed steps of ``1 / physics.rate`` s."""
        if n < 0:
            raise ValueError(f"cannot step backwards ({n})")
        p = self.p
        for _ in range(int(n)):
            for vg in self.virtual.values():
                vg.advance(self.dt)
            for name, g in self.grasps.items():
                pos, orn, prev = self._gripper_pose(name)
                grasps.drive(self.client, g, pos, orn, prev)
            for cable in self.cables:
                cable.apply_bending(self.client)
            p.stepSimulation(**self._pc)
            self.steps += 1
            every = self.physics.stretch_check_every
            if self.grasps and self.physics.stretch_limit > 0 and every > 0 and self.steps % every == 0:
                self._limit_tension()
            if self.robot is not None:
                for arm in ARMS:
                    if arm in self.grasps:
                        self._tcp_prev[arm] = self.robot.tcp_pose(arm)[0]

    def _limit_tension(self) -> None:
        """Let go of every grasp on a held cable stretched or pressed past the limits (see
        PhysicsParams)."""
        pressed: set[int] = set()
        if self.physics.press_limit > 0:
            owner = {b: ci for ci, c in enumerate(self.cables) for b in c.bodies}
            for cp in self.p.getContactPoints(**self._pc):
                if cp[1] in owner and cp[2] in owner and -float(cp[8]) > self.physics.press_limit:
                    pressed.update((owner[cp[1]], owner[cp[2]]))
        if self.physics.cage_press_limit > 0:
            for g in self.grasps.values():
                if g.kind == grasps.CAGE and cage_offset(self, [g]) > self.physics.cage_press_limit:
                    pressed.add(g.cable)
        for ci in sorted({g.cable for g in self.grasps.values()}):
            a, b = self.cables[ci].joint_points(self.client)
            stretched = len(a) and float(np.linalg.norm(a - b, axis=1).max()) > self.physics.stretch_limit
            if stretched or ci in pressed:
                holders = [name for name, g in self.grasps.items() if g.cable == ci]
                for name in holders:
                    self.release(name)
                self.slips += 1

    # --- robot ----------------------------------------------------------------------------------
    def _need_robot(self) -> Robot:
        if self.robot is None:
            raise ValueError("this world has no robot")
        return self.robot

    def set_joint_targets(self, left=None, right=None) -> None:
        """Position setpoints (7 joints per arm, chain order, radians); ``None`` keeps the last."""
        self._need_robot().set_targets(left, right)

    def reset_joints(self, left, right) -> None:
        """Teleport both arms (tests, scenario start)."""
        self._need_robot().reset(left, right)

    def robot_state(self) -> dict[str, dict]:
        """Per arm: joint positions and velocities, finger opening, grasp kind, TCP pose."""
        robot = self._need_robot()
        out = {}
        for arm in ARMS:
            s = robot.state(arm)
            g = self.grasps.get(arm)
            out[arm] = {
                "position": s.position,
                "velocity": s.velocity,
                "opening": s.opening,
                "grasp": g.kind if g else "open",
                "tcp_position": s.tcp_position,
                "tcp_orientation": s.tcp_orientation,
            }
        return out

    # --- grasps ---------------------------------------------------------------------------------
    def _gripper_pose(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if name in ARMS:
            pos, orn = self._need_robot().tcp_pose(name)
            return pos, orn, self._tcp_prev.get(name, pos)
        vg = self.virtual[name]
        return vg.position, vg.orientation, vg.previous

    def nearest_capsule(self, point: np.ndarray) -> tuple[int, int, float]:
        """(cable, capsule, distance from the capsule axis) nearest to ``point``."""
        best = (-1, -1, math.inf)
        for ci, cable in enumerate(self.cables):
            pos, quat = cable.poses(self.client)
            ax = cable.axes(quat)
            half = cable.params.segment_length / 2
            d = point - pos
            t = np.clip(np.einsum("ij,ij->i", d, ax), -half, half)
            dist = np.linalg.norm(d - t[:, None] * ax, axis=1)
            k = int(np.argmin(dist))
            if dist[k] < best[2]:
                best = (ci, k, float(dist[k]))
        return best

    def grasp(
        self, gripper: str, kind: str, point=None, reach: float = 0.02, speed: float = 0.1
    ) -> grasps.Grasp:
        """Grasp the cable nearest to a gripper point.

        ``gripper`` "left"/"right" grasps at that arm's tool-centre point (``point`` must be None);
        any other name makes a virtual gripper at ``point`` (world, m) that :meth:`move_grasp`
        moves at ``speed`` m/s. ``kind`` is "pinch" or "cage". Raises :class:`GraspError` when no
        capsule axis is within ``reach`` m of the point or the gripper already holds something."""
        if kind not in (grasps.PINCH, grasps.CAGE):
            raise GraspError(f"grasp kind must be 'pinch' or 'cage', got {kind!r}")
        if gripper in self.grasps:
            raise GraspError(f"gripper {gripper!r} already holds a cable; release it first")
        if gripper in ARMS:
            if point is not None:
                raise GraspError("an arm grasps at its tool-centre point; do not pass a point")
            pos, orn = self._need_robot().tcp_pose(gripper)
        else:
            if point is None:
                raise GraspError("a virtual gripper needs a point")
            pos = np.asarray(point, dtype=float).reshape(3)
            orn = None
        ci, k, dist = self.nearest_capsule(pos)
        if ci < 0 or dist > reach:
            raise GraspError(f"no cable within {reach * 1000:.0f} mm of {np.round(pos, 4).tolist()}")
        cable = self.cables[ci]
        body = cable.bodies[k]
        cpos, cquat = self.p.getBasePositionAndOrientation(body, **self._pc)
        axis = cable.axes(np.array([cquat]))[0]
        if orn is None:
            orn = grasps.grasp_orientation(axis)
            if kind == grasps.CAGE:  # centre the cage on the cable axis
                d = pos - np.array(cpos)
                pos = np.array(cpos) + axis * float(np.clip(d @ axis, -0.01, 0.01))
            self.virtual[gripper] = grasps.VirtualGripper(pos.copy(), orn, pos.copy(), speed, pos.copy())
        if kind == grasps.PINCH:
            cid = grasps.create_pinch(self.client, body, pos, np.asarray(orn))
            g = grasps.Grasp(kind, ci, k, cid)
        else:
            ignore = [(self.table, -1)]
            if self.robot is not None:
                ignore += [(self.robot.body, j) for j in range(-1, len(self.robot.link_names) - 1)]
            cage, cid = grasps.create_cage(self.client, cable.params.radius, pos, np.asarray(orn), ignore)
            self.p.changeVisualShape(cage, -1, rgbaColor=[0.9, 0.6, 0.1, 1.0], **self._pc)
            g = grasps.Grasp(kind, ci, k, cid, cage_body=cage)
        if gripper in ARMS:
            self._tcp_prev[gripper] = pos
            self._fingers_vs_cable(gripper, ci, enable=False)
        self.grasps[gripper] = g
        return g

    def _fingers_vs_cable(self, arm: str, cable: int, enable: bool) -> None:
        robot = self._need_robot()
        for link in robot.finger_links[arm]:
            for body in self.cables[cable].bodies:
                self.p.setCollisionFilterPair(robot.body, body, link, -1, int(enable), **self._pc)

    def move_grasp(self, gripper: str, target, speed: float | None = None) -> None:
        """Send a virtual gripper towards ``target`` (world, m) at its speed (m/s)."""
        if gripper in ARMS:
            raise GraspError("arm grippers follow the arm: send joint setpoints instead")
        if gripper not in self.virtual:
            raise GraspError(f"no virtual gripper {gripper!r}")
        t = np.asarray(target, dtype=float).reshape(3)
        if not np.all(np.isfinite(t)):
            raise GraspError("target must be finite")
        self.virtual[gripper].target = t
        if speed is not None:
            self.virtual[gripper].speed = float(speed)

    def gripper_position(self, gripper: str) -> np.ndarray:
        return self._gripper_pose(gripper)[0]

    def release(self, gripper: str) -> None:
        """Open: remove the grasp (and the cage body). Releasing an open gripper does nothing."""
        g = self.grasps.pop(gripper, None)
        if g is not None:
            self.p.removeConstraint(g.constraint, **self._pc)
            if g.cage_body is not None:
                self.p.removeBody(g.cage_body, **self._pc)
            if gripper in ARMS:
                self._fingers_vs_cable(gripper, g.cable, enable=True)
        self.virtual.pop(gripper, None)

    # --- state and checks -----------------------------------------------------------------------
    def centrelines(self) -> list[np.ndarray]:
        return [c.centres(self.client) for c in self.cables]

    def max_speed(self) -> float:
        speeds = [np.linalg.norm(c.velocities(self.client)[0], axis=1).max() for c in self.cables]
        return float(max(speeds, default=0.0))

    def checks(self) -> SceneChecks:
        gap = 0.0
        for c in self.cables:
            a, b = c.joint_points(self.client)
            if len(a):
                gap = max(gap, float(np.linalg.norm(a - b, axis=1).max()))
        pen = 0.0
        cable_bodies = {b for c in self.cables for b in c.bodies}
        for cp in self.p.getContactPoints(**self._pc):
            if cp[1] in cable_bodies and cp[2] in cable_bodies:
                pen = max(pen, -float(cp[8]))
        return SceneChecks(self.max_speed(), gap, pen)

    # --- camera and truth -----------------------------------------------------------------------
    def capture(self, camera: CameraModel | None = None) -> Render:
        """Render the overhead camera (or ``camera``)."""
        r = render(self.client, camera or self.camera, self.steps)
        if camera is None:
            self._last_render = r
        return r

    def ground_truth(self, frame: Render | None = None) -> GroundTruth:
        """Ground truth of the current state; visibility uses ``frame``'s depth, rendering one if the
        last capture is older than the current step."""
        if frame is None:
            frame = (
                self._last_render
                if self._last_render and self._last_render.step == self.steps
                else self.capture()
            )
        cam = self.camera
        cables = []
        for ci, cable in enumerate(self.cables):
            centres = cable.centres(self.client)
            uv, _z = cam.project(centres)
            vis = visibility(cam, centres, cable.params.radius, frame.depth)
            adapter_px = None
            if cable.adapter is not None:
                apos, _ = self.p.getBasePositionAndOrientation(cable.adapter, **self._pc)
                adapter_px = cam.project(np.array([apos]))[0][0]
            cables.append(
                CableTruth(
                    ci,
                    centres,
                    uv,
                    vis,
                    knot_type(cable.axis_points(self.client)),
                    cable.bodies[0],
                    list(cable.bodies),
                    cable.params.radius,
                    cable.adapter,
                    adapter_px,
                )
            )
        return GroundTruth(
            self.scenario, self.seed, self.steps, self.sim_time, cam, cables, image_crossings(cables)
        )


def prepare(design: SceneDesign, rng: np.random.Generator) -> list[np.ndarray] | str:
    """Joint points of every cable of a design (lifted, resampled, checked), or why it was rejected:
    a crossing too shallow to bridge, a cable outside the workspace, strands that would start
    inside each other, or a layout whose knot type is not the intended one."""
    radii = [c.params.radius for c in design.cables]
    try:
        paths3d, _ = lift([c.path for c in design.cables], radii, rng)
        joints = [
            resample_chain(path + [0.0, 0.0, 0.0005], c.params.segment_length, c.params.segments)
            for path, c in zip(paths3d, design.cables, strict=True)
        ]
    except ValueError as exc:
        return "layout: " + str(exc).split(":")[0]
    for j in joints:
        if not WORKSPACE.contains(j[:, :2], margin=0.0):
            return "outside the workspace"
    if min_clearance(joints, radii) < -0.0003:
        return "strands overlap at spawn"
    for j, c in zip(joints, design.cables, strict=True):
        centres = (j[:-1] + j[1:]) / 2
        if invariant.knot_type(centres) != c.knot_type:
            return "layout has the wrong knot type"
    return joints


def _segment_distances(p0, p1, q0, q1) -> np.ndarray:
    """Minimum distances between segments p0p1[i] and q0q1[j], all pairs (approximate by sampling)."""
    ts = np.linspace(0, 1, 5)
    ps = p0[:, None, :] + ts[None, :, None] * (p1 - p0)[:, None, :]  # (n, 5, 3)
    qs = q0[:, None, :] + ts[None, :, None] * (q1 - q0)[:, None, :]
    d = np.linalg.norm(ps[:, None, :, None, :] - qs[None, :, None, :, :], axis=-1)
    return d.min(axis=(2, 3))


def min_clearance(joints: list[np.ndarray], radii: list[float]) -> float:
    """Smallest surface gap (m) between non-neighbouring capsules of chains on ``joints``."""
    best = math.inf
    for a in range(len(joints)):
        for b in range(a, len(joints)):
            d = _segment_distances(joints[a][:-1], joints[a][1:], joints[b][:-1], joints[b][1:])
            if a == b:
                n = len(d)
                mask = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :]) <= 1
                d = np.where(mask, np.inf, d)
            best = min(best, float(d.min()) - radii[a] - radii[b])
    return best
