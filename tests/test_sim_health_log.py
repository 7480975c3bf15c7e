"""The simulator's health monitor says once per episode which motion first broke a physics check."""

from __future__ import annotations

import logging
from types import SimpleNamespace

from services.simulator.world.health import HealthMonitor


class _World:
    """A world whose strands overlap by ``overlap`` metres."""

    def __init__(self) -> None:
        self.steps = 0
        self.grasps: dict = {}  # nothing held: no cage to measure, no grasp force
        self.cables: list = []
        self.robot = None
        self._pc: dict = {}
        self.p = SimpleNamespace(getContactPoints=lambda **_: [])
        self.overlap = 0.0

    def checks(self):
        return SimpleNamespace(max_speed=0.0, max_joint_gap=0.001, max_penetration=self.overlap)


def test_the_first_overlap_is_logged_with_the_motion_that_made_it(caplog):
    moving = {"setpoint": 0}
    world = _World()
    monitor = HealthMonitor(every=10, during=lambda: f"setpoint {moving['setpoint']} of command 7")
    caplog.set_level(logging.WARNING, logger="services.simulator.world.health")
    for k in range(5):
        world.steps, moving["setpoint"] = world.steps + 10, k
        monitor.stepped(world, 10)
    assert not caplog.records
    world.overlap = 0.006
    for k in range(5, 8):
        world.steps, moving["setpoint"] = world.steps + 10, k
        monitor.stepped(world, 10)
    (record, deepest) = caplog.records  # once, not on every later sample
    assert deepest.getMessage() == "deepest strand overlap: none"  # this fake has no contacts
    assert "at step 60 (setpoint 5 of command 7)" in record.getMessage()
    assert "strand overlap 6.0 mm" in record.getMessage()
    assert monitor.health.max_penetration == 0.006 and monitor.health.samples == 8
