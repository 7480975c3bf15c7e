"""The episode's physics checks, tracked while physics runs: what makes an episode invalid.

A knot "undone" by tearing the capsule chain (a joint gap over about 10 mm), by a cage that lost
its cable, or by strands pushed through each other is not undone. :class:`HealthMonitor` samples
:meth:`World.checks` and the cages every ``every`` physics steps and keeps the worst values since the
scenario was loaded; :func:`placement` says where the cables are now (off the table, on the robot).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.simulator.world import grasp as grasps

log = logging.getLogger(__name__)

# The camera's workspace on the table (assets/table.urdf: x 0.14..0.76 m, y -0.42..0.42 m), with
# 2 cm of slack: a capsule centre beyond it, or more than 1 cm below the table top, has left the
# workspace (failure mode 3 of appendix 7.1.5).
TABLE_X = (0.12, 0.78)
TABLE_Y = (-0.44, 0.44)


@dataclass
class Health:
    """Worst values seen (m, N) and how many physics states were checked."""

    max_joint_gap: float = 0.0
    max_penetration: float = 0.0
    max_cage_offset: float = 0.0
    max_grasp_force: float = 0.0
    samples: int = 0
    grasps_missed: int = 0
    grasps_made: int = 0


class HealthMonitor:
    """Samples a world's checks; reset on every scenario load."""

    def __init__(self, every: int = 10, during: Callable[[], str] | None = None) -> None:
        """``during`` says what moves the world (a command and its setpoint), for the log of a
        failed check; asked only then."""
        if every < 1:
            raise ValueError(f"sample every >= 1 step, got {every}")
        self.every = every
        self.during = during
        self.health = Health()
        self._since = 0

    def reset(self) -> None:
        self.health = Health()
        self._since = 0

    def stepped(self, world, steps: int) -> None:
        """Call after ``steps`` physics steps; samples once ``every`` steps have gone by."""
        self._since += steps
        if self._since >= self.every:
            self._since = 0
            self.sample(world)

    def sample(self, world) -> None:
        h = self.health
        c = world.checks()
        if c.max_penetration > 0.005 >= h.max_penetration or c.max_joint_gap > 0.010 >= h.max_joint_gap:
            # Said once per episode and check, with what was moving: the first failure is what
            # a diagnosis needs (the worst value is in the episode's health).
            during = self.during() if self.during is not None else ""
            log.warning(
                "physics check failed at step %d%s: joint gap %.1f mm, strand overlap %.1f mm; grasps %s",
                world.steps, f" ({during})" if during else "", c.max_joint_gap * 1000,
                c.max_penetration * 1000,
                {name: (g.kind, g.cable, g.capsule) for name, g in world.grasps.items()},
            )  # fmt: skip
            if c.max_penetration > 0.005:
                log.warning("deepest strand overlap: %s", deepest_overlap(world))
        h.max_joint_gap = max(h.max_joint_gap, c.max_joint_gap)
        h.max_penetration = max(h.max_penetration, c.max_penetration)
        h.max_cage_offset = max(h.max_cage_offset, cage_offset(world))
        h.max_grasp_force = max(h.max_grasp_force, grasp_force(world))
        h.samples += 1


def deepest_overlap(world) -> str:
    """The deepest contact between two cable capsules now, and what of the robot or the table
    touches either of them: whether a finger pressed the strands together or they met alone."""
    p = world.p
    where = {b: (ci, k) for ci, cable in enumerate(world.cables) for k, b in enumerate(cable.bodies)}
    worst = None
    for cp in p.getContactPoints(**world._pc):
        if cp[1] in where and cp[2] in where and (worst is None or cp[8] < worst[8]):
            worst = cp
    if worst is None:
        return "none"
    a, b = worst[1], worst[2]
    touching = set()
    for body in (a, b):
        for cp in p.getContactPoints(bodyA=body, **world._pc):
            other = cp[2]
            if world.robot is not None and other == world.robot.body:
                touching.add(world.robot.link_names.get(cp[4], str(cp[4])))
            elif other == getattr(world, "table", None):
                touching.add("table")
            elif other not in where:
                touching.add(f"body {other}")
    (ca, ka), (cb, kb) = where[a], where[b]
    return (
        f"cable {ca} capsule {ka} / cable {cb} capsule {kb}, {-worst[8] * 1000:.1f} mm at "
        f"z {worst[5][2] * 1000:.1f} mm; touching them: {', '.join(sorted(touching)) or 'nothing else'}"
    )


def cage_offset(world, held=None) -> float:
    """Largest distance (m) from a cage's centre to the nearest capsule axis of its cable (of the
    grasps ``held``, default every grasp of ``world``)."""
    p = world.p
    worst = 0.0
    for g in world.grasps.values() if held is None else held:
        if g.kind != grasps.CAGE or g.cage_body is None:
            continue
        centre = np.array(p.getBasePositionAndOrientation(g.cage_body, **world._pc)[0])
        cable = world.cables[g.cable]
        pos, quat = cable.poses(world.client)
        axes = cable.axes(quat)
        half = cable.params.segment_length / 2
        d = centre - pos
        t = np.clip(np.einsum("ij,ij->i", d, axes), -half, half)
        worst = max(worst, float(np.linalg.norm(d - t[:, None] * axes, axis=1).min()))
    return worst


def grasp_force(world) -> float:
    """Largest force (N) a grasp constraint applied in the last step."""
    p = world.p
    worst = 0.0
    for g in world.grasps.values():
        forces = p.getConstraintState(g.constraint, **world._pc)
        worst = max(worst, float(np.linalg.norm(np.asarray(forces[:3]))))
    return worst


def placement(world) -> tuple[bool, bool]:
    """(some cable has left the workspace or the table, some cable touches the robot) now."""
    p = world.p
    off = False
    for cable in world.cables:
        c = cable.centres(world.client)
        if (
            np.any(c[:, 2] < -0.01)
            or np.any((c[:, 0] < TABLE_X[0]) | (c[:, 0] > TABLE_X[1]))
            or np.any((c[:, 1] < TABLE_Y[0]) | (c[:, 1] > TABLE_Y[1]))
        ):
            off = True
    on_robot = False
    if world.robot is not None:
        bodies = {b for cable in world.cables for b in cable.bodies}
        for cp in p.getContactPoints(bodyA=world.robot.body, **world._pc):
            if cp[2] in bodies:
                on_robot = True
                break
    return off, on_robot
