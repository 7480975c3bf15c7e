"""The simulated world (pybullet), usable as a plain Python library: no bus, no protobuf.

Modules: :mod:`.world` (the :class:`World` class), :mod:`.cable` (capsule-chain cables),
:mod:`.robot` (the YuMi from ``assets/yumi/yumi.urdf``), :mod:`.grasp` (pinch and cage),
:mod:`.camera` (pinhole model, rendering), :mod:`.layout` and :mod:`.scenarios` (seeded scene
generators), :mod:`.truth` (ground truth) and :mod:`.invariant` (an independent knot invariant).
"""

from services.simulator.world.cable import AdapterParams, CableParams
from services.simulator.world.camera import CameraModel, Render
from services.simulator.world.scenarios import SCENARIOS
from services.simulator.world.truth import GroundTruth, knot_type
from services.simulator.world.world import (
    GraspError,
    PhysicsParams,
    ScenarioError,
    SceneChecks,
    SceneInfo,
    World,
)

__all__ = [
    "SCENARIOS",
    "AdapterParams",
    "CableParams",
    "CameraModel",
    "GraspError",
    "GroundTruth",
    "PhysicsParams",
    "Render",
    "SceneChecks",
    "SceneInfo",
    "ScenarioError",
    "World",
    "knot_type",
]
