"""Cables that hold real knots: rigid capsules joined by point-to-point constraints.

Each segment is its own pybullet body (a capsule whose cylinder is one segment long, so the end
spheres of neighbours coincide at the joint and a bent cable stays a continuous tube). Neighbours do
not collide; every other pair does, so strands rest on each other and cannot pass through. Bending
stiffness is an angular spring between neighbours, applied as equal and opposite torques every step
(``k * a_i x a_{i+1}``, plus a damper on their relative angular velocity). A single multibody chain
would be simpler but breaks beyond about 41 links (see stack-notes.md, "Simulation").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class AdapterParams:
    """A plug (box) fixed to the first end of a cable, for multi-cable inspection tiers."""

    size: tuple[float, float, float] = (0.036, 0.022, 0.014)  # along the cable, across, height (m)
    mass: float = 0.02  # kg
    colour: RGBA = (0.15, 0.15, 0.15, 1.0)


@dataclass(frozen=True)
class CableParams:
    """Physical and visual parameters of one cable. Units: metres, kilograms, newton-metres.

    Defaults are the measured combination of stack-notes.md: 2 cm segments of radius 5 mm, 5 g each,
    friction 0.8. ``bending_stiffness`` is per joint (N m/rad, about EI / segment_length); the
    default makes a 1 cm cable bend in smooth arcs of a few centimetres under its own weight without
    the explicit spring becoming unstable at 250 Hz."""

    length: float = 1.2
    radius: float = 0.005
    segment_length: float = 0.02
    mass_per_metre: float = 0.25
    friction: float = 0.8
    bending_stiffness: float = 0.002
    bending_damping: float = 0.0  # N m s/rad on neighbours' relative spin; explicit: unstable above ~1e-6
    linear_damping: float = 0.4
    angular_damping: float = 0.4
    colour: RGBA = (0.92, 0.92, 0.9, 1.0)
    pattern: str = "plain"  # plain, bands (alternating colour every few segments) or speckle
    pattern_colour: RGBA = (0.2, 0.2, 0.2, 1.0)
    adapter: AdapterParams | None = None

    def __post_init__(self) -> None:
        if not self.radius > 0 or not self.segment_length > 2 * self.radius * 0.99:
            raise ValueError(f"need radius > 0 and segment_length >= 2 radius, got {self}")
        if self.segments < 3:
            raise ValueError(f"a cable needs at least 3 segments, got length {self.length}")
        if self.pattern not in ("plain", "bands", "speckle"):
            raise ValueError(f"unknown pattern {self.pattern!r}")

    @property
    def segments(self) -> int:
        """Number of capsules."""
        return int(round(self.length / self.segment_length))

    @property
    def segment_mass(self) -> float:
        return self.mass_per_metre * self.segment_length


def resample_chain(path: np.ndarray, step: float, count: int) -> np.ndarray:
    """``count + 1`` points along ``path`` (M, 3) whose consecutive distances are exactly ``step``.

    Walks the polyline and intersects a sphere of radius ``step`` with it, so a chain built on these
    joint points starts with every constraint satisfied. Raises ``ValueError`` if the path is short."""
    path = np.asarray(path, dtype=float)
    out = [path[0]]
    seg = 0
    current = path[0]
    while len(out) <= count:
        found = False
        while seg < len(path) - 1:
            a, b = path[seg], path[seg + 1]
            d = b - a
            f = a - current
            aa = d @ d
            if aa < 1e-18:
                seg += 1
                continue
            bb = 2 * f @ d
            cc = f @ f - step * step
            disc = bb * bb - 4 * aa * cc
            if disc >= 0:
                t = (-bb + np.sqrt(disc)) / (2 * aa)
                if 0 <= t <= 1 and np.linalg.norm(b - current) >= step - 1e-12:
                    current = a + t * d
                    out.append(current)
                    found = True
                    break
            seg += 1
        if not found:
            raise ValueError(f"path too short for {count} segments of {step} m")
    return np.array(out)


def _quat_z_to(axes: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) rotating +z onto each unit vector in ``axes`` (N, 3)."""
    z = np.array([0.0, 0.0, 1.0])
    out = np.zeros((len(axes), 4))
    for i, a in enumerate(axes):
        c = float(np.clip(a @ z, -1, 1))
        if c < -0.999999:
            out[i] = (1.0, 0.0, 0.0, 0.0)
            continue
        v = np.cross(z, a)
        w = 1.0 + c
        q = np.array([v[0], v[1], v[2], w])
        out[i] = q / np.linalg.norm(q)
    return out


@dataclass
class Cable:
    """One spawned cable: its bodies (capsule ``i`` joins joint points ``i`` and ``i + 1``)."""

    params: CableParams
    bodies: list[int]
    constraints: list[int]
    adapter: int | None = None
    adapter_constraint: int | None = None
    colours: list[RGBA] = field(default_factory=list)

    @classmethod
    def spawn(cls, client: int, joints: np.ndarray, params: CableParams, rng: np.random.Generator) -> Cable:
        """Create the capsules on the joint points ``joints`` (n + 1, 3)."""
        import pybullet as p

        pc = {"physicsClientId": client}
        n = len(joints) - 1
        if n != params.segments:
            raise ValueError(f"{len(joints)} joint points for {params.segments} segments")
        half = params.segment_length / 2
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=params.radius, height=params.segment_length, **pc)
        colours = _segment_colours(params, n, rng)
        visuals: dict[RGBA, int] = {}
        centres = (joints[:-1] + joints[1:]) / 2
        axes = joints[1:] - joints[:-1]
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        quats = _quat_z_to(axes)
        bodies = []
        for i in range(n):
            colour = colours[i]
            if colour not in visuals:
                visuals[colour] = p.createVisualShape(
                    p.GEOM_CAPSULE,
                    radius=params.radius,
                    length=params.segment_length,
                    rgbaColor=list(colour),
                    specularColor=[0.05, 0.05, 0.05],
                    **pc,
                )
            body = p.createMultiBody(
                params.segment_mass,
                col,
                visuals[colour],
                basePosition=centres[i].tolist(),
                baseOrientation=quats[i].tolist(),
                **pc,
            )
            p.changeDynamics(
                body,
                -1,
                lateralFriction=params.friction,
                rollingFriction=0.0,
                spinningFriction=0.0,
                linearDamping=params.linear_damping,
                angularDamping=params.angular_damping,
                restitution=0.0,
                **pc,
            )
            bodies.append(body)
        constraints = []
        for i in range(n - 1):
            cid = p.createConstraint(
                bodies[i],
                -1,
                bodies[i + 1],
                -1,
                p.JOINT_POINT2POINT,
                [0, 0, 0],
                [0, 0, half],
                [0, 0, -half],
                **pc,
            )
            p.changeConstraint(cid, maxForce=200, **pc)
            p.setCollisionFilterPair(bodies[i], bodies[i + 1], -1, -1, 0, **pc)
            constraints.append(cid)
        cable = cls(params, bodies, constraints, colours=colours)
        if params.adapter is not None:
            cable._spawn_adapter(client, joints, axes, quats)
        return cable

    def _spawn_adapter(self, client: int, joints: np.ndarray, axes: np.ndarray, quats: np.ndarray) -> None:
        import pybullet as p

        pc = {"physicsClientId": client}
        ad = self.params.adapter
        assert ad is not None
        length, width, height = ad.size
        # The adapter's long axis is its local z (like the capsules), so it shares capsule 0's frame.
        half = [width / 2, height / 2, length / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **pc)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(ad.colour), **pc)
        # Lie on the table: the box is taller than the cable is thick by (height/2 - radius).
        centre = joints[0] - axes[0] * (length / 2) + np.array([0, 0, height / 2 - self.params.radius])
        body = p.createMultiBody(
            ad.mass, col, vis, basePosition=centre.tolist(), baseOrientation=quats[0].tolist(), **pc
        )
        p.changeDynamics(
            body, -1, lateralFriction=self.params.friction, linearDamping=0.4, angularDamping=0.4, **pc
        )
        offset = (joints[0] - centre) @ _rotation(quats[0])  # joint point 0 in the adapter frame
        cid = p.createConstraint(
            body,
            -1,
            self.bodies[0],
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            offset.tolist(),
            [0, 0, -self.params.segment_length / 2],
            **pc,
        )
        p.changeConstraint(cid, maxForce=200, **pc)
        for b in self.bodies[:3]:
            p.setCollisionFilterPair(body, b, -1, -1, 0, **pc)
        self.adapter = body
        self.adapter_constraint = cid

    # --- state ----------------------------------------------------------------------------------
    def poses(self, client: int) -> tuple[np.ndarray, np.ndarray]:
        """Capsule centres (n, 3) and quaternions (n, 4)."""
        import pybullet as p

        states = [p.getBasePositionAndOrientation(b, physicsClientId=client) for b in self.bodies]
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def centres(self, client: int) -> np.ndarray:
        """The ordered centreline: capsule centres (n, 3), world frame, metres."""
        return self.poses(client)[0]

    def axis_points(self, client: int) -> np.ndarray:
        """The whole cable axis (n + 2, 3): its first end, the capsule centres, its last end.

        The ends are half a segment beyond the end capsules' centres along their axes, where the
        chain's axis ends (each capsule's cap reaches one radius farther). The capsule centres alone
        leave out half a segment (10 mm) at each end: an end whose last capsule runs under a strand
        is then read as stopping short of it, and the knot type closed above can be wrong."""
        pos, quat = self.poses(client)
        half = _z_axes(quat[[0, -1]]) * (self.params.segment_length / 2)
        return np.vstack([pos[:1] - half[:1], pos, pos[-1:] + half[1:]])

    def axes(self, quats: np.ndarray) -> np.ndarray:
        """Unit capsule axes (n, 3) from quaternions (n, 4)."""
        return _z_axes(quats)

    def joint_points(self, client: int) -> tuple[np.ndarray, np.ndarray]:
        """Both estimates of every inner joint point (n - 1, 3): from capsule i's end and i+1's start."""
        pos, quat = self.poses(client)
        ax = _z_axes(quat) * (self.params.segment_length / 2)
        return pos[:-1] + ax[:-1], pos[1:] - ax[1:]

    def velocities(self, client: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear (n, 3) and angular (n, 3) velocities of the capsules."""
        import pybullet as p

        vel = [p.getBaseVelocity(b, physicsClientId=client) for b in self.bodies]
        return np.array([v[0] for v in vel]), np.array([v[1] for v in vel])

    def apply_bending(self, client: int) -> None:
        """Apply this step's bending-spring and damper torques (pybullet clears them every step)."""
        import pybullet as p

        k = self.params.bending_stiffness
        c = self.params.bending_damping
        if k <= 0 and c <= 0:
            return
        _pos, quat = self.poses(client)
        ax = _z_axes(quat)
        torque = k * np.cross(ax[:-1], ax[1:])
        if c > 0:
            _lin, ang = self.velocities(client)
            torque += c * (ang[1:] - ang[:-1])
        flags = p.WORLD_FRAME
        net = np.zeros((len(self.bodies), 3))
        net[:-1] += torque
        net[1:] -= torque
        for body, t in zip(self.bodies, net.tolist(), strict=True):
            p.applyExternalTorque(body, -1, t, flags, physicsClientId=client)


def _rotation(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _z_axes(q: np.ndarray) -> np.ndarray:
    """Third columns of the rotation matrices of quaternions (N, 4) (x, y, z, w)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])


def _segment_colours(params: CableParams, n: int, rng: np.random.Generator) -> list[RGBA]:
    base = tuple(float(c) for c in params.colour)
    if params.pattern == "plain":
        return [base] * n  # type: ignore[list-item]
    if params.pattern == "bands":
        other = tuple(float(c) for c in params.pattern_colour)
        return [other if (i // 3) % 2 else base for i in range(n)]  # type: ignore[misc]
    out = []
    for _ in range(n):  # speckle: per-segment lightness jitter
        j = float(rng.uniform(-0.12, 0.12))
        out.append((*(float(np.clip(c + j, 0, 1)) for c in base[:3]), 1.0))
    return out  # type: ignore[return-value]
