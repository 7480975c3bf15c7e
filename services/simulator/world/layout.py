"""Planar cable layouts and their lift into 3D: how scenarios make knots whose type is known.

A layout is a set of planar paths (one per cable) sampled every few millimetres, each point tagged
with a *role*: part of a knot core (with the height order of the parametric knot it was cut from),
a tail, a connector between knots, a trivial loop (curl), or a free cable. At every crossing of the
layout a rule picks the over-strand from the roles (knot cores keep the order of their parametric
knot; tails pass over their own cable, which cannot change its knot type; other cables are random),
then :func:`lift` gives each path a height profile: resting on the table, raised in smooth flat-topped
bumps where it passes over another strand. The result starts almost at rest, so scenes settle
quickly and strands never start inside each other (the world rejects layouts that would).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DS = 0.004  # sampling step of layout paths, m
SPARE = 0.1  # m of path beyond the cable's end: the 3D lift makes paths a little longer
MIN_CROSSING_SIN = 0.3  # shallower crossings (under about 17 degrees) cannot be bridged cleanly

# Roles of layout points. Higher "lift priority" passes over lower at same-cable crossings.
CORE, TAIL_START, TAIL_END, CONNECTOR, FREE = 0, 1, 2, 3, 4
_PRIORITY = {TAIL_START: 3, TAIL_END: 2, CONNECTOR: 1, CORE: 0, FREE: 0}


@dataclass(frozen=True)
class Workspace:
    """Rectangle of the table, world frame, where cables must lie (visible to the camera)."""

    x_min: float = 0.15
    x_max: float = 0.75
    y_min: float = -0.41
    y_max: float = 0.41

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2])

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> bool:
        xy = np.asarray(xy)
        return bool(
            np.all(xy[:, 0] >= self.x_min + margin)
            and np.all(xy[:, 0] <= self.x_max - margin)
            and np.all(xy[:, 1] >= self.y_min + margin)
            and np.all(xy[:, 1] <= self.y_max - margin)
        )


@dataclass
class Path2D:
    """One cable's planar path: points (M, 2), and per point a role, core key/id and curl id."""

    xy: np.ndarray
    role: np.ndarray
    key: np.ndarray
    core: np.ndarray
    curl: np.ndarray

    @classmethod
    def empty(cls) -> Path2D:
        return cls(np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), np.zeros(0, int), np.zeros(0, int))

    def extend(self, xy: np.ndarray, role: int, key=None, core: int = -1, curl=None) -> None:
        m = len(xy)
        self.xy = np.vstack([self.xy, xy])
        self.role = np.concatenate([self.role, np.full(m, role)])
        self.key = np.concatenate([self.key, np.full(m, np.nan) if key is None else key])
        self.core = np.concatenate([self.core, np.full(m, core)])
        self.curl = np.concatenate([self.curl, np.full(m, -1) if curl is None else curl])

    def reversed(self) -> Path2D:
        return Path2D(self.xy[::-1], self.role[::-1], self.key[::-1], self.core[::-1], self.curl[::-1])

    @property
    def heading_end(self) -> float:
        d = self.xy[-1] - self.xy[-2]
        return math.atan2(d[1], d[0])

    def arclength(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.xy, axis=0), axis=1))])


# --- knot cores -------------------------------------------------------------------------------
@dataclass(frozen=True)
class KnotCurve:
    """A closed parametric knot: planar curve, the height order (key) and where to cut it open."""

    name: str
    knot_type: str
    t_cut: float  # parameter of an outer lobe tip
    gap: float  # parameter half-width of the cut (about 5 cm of curve on each side of the tip)
    scale: tuple[float, float]  # metres per curve unit: loose but in the workspace, loops >= 2 cm

    def xy(self, t: np.ndarray) -> np.ndarray:
        if self.name == "trefoil":
            return np.column_stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t)])
        if self.name == "figure8":
            r = 2 + np.cos(2 * t)
            return np.column_stack([r * np.cos(3 * t), r * np.sin(3 * t)])
        raise ValueError(self.name)

    def key(self, t: np.ndarray) -> np.ndarray:
        if self.name == "trefoil":
            return -np.sin(3 * t)
        return np.sin(4 * t)


KNOTS = {
    "trefoil": KnotCurve("trefoil", "3_1", math.pi, 0.45, (0.03, 0.042)),
    "figure8": KnotCurve("figure8", "4_1", 0.0, 0.17, (0.021, 0.026)),
}


def knot_core(curve: KnotCurve, scale: float, gap_rad: float, core_id: int, mirror: bool) -> Path2D:
    """The knot curve cut open at its outer lobe, scaled to metres, centred at the origin."""
    t = np.linspace(curve.t_cut + gap_rad, curve.t_cut + 2 * math.pi - gap_rad, 1200)
    xy = curve.xy(t) * scale
    key = curve.key(t)
    # resample at DS
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    ss = np.arange(0, s[-1], DS)
    xy = np.column_stack([np.interp(ss, s, xy[:, 0]), np.interp(ss, s, xy[:, 1])])
    key = np.interp(ss, s, key)
    if mirror:  # mirror image: flip the height order (3_1 and its mirror share the name)
        key = -key
    path = Path2D.empty()
    path.extend(xy, CORE, key=key, core=core_id)
    return path


# --- turtle paths -----------------------------------------------------------------------------
@dataclass
class Turtle:
    """Integrates a heading along arclength in world coordinates, steering away from the edges."""

    position: np.ndarray
    heading: float
    workspace: Workspace
    rng: np.random.Generator
    wiggle: float = 3.0  # amplitude of random curvature, 1/m
    steer_margin: float = 0.12  # start turning inward this far from an edge, m
    steer_gain: float = 60.0  # 1/m at the edge
    _phase: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _freq: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self._phase = self.rng.uniform(0, 2 * math.pi, 3)
        self._freq = self.rng.uniform(2.0, 9.0, 3)  # rad per metre
        self._amp = self.rng.uniform(0.3, 1.0, 3) * self.wiggle
        self._s = 0.0

    def _steer(self, p: np.ndarray) -> float:
        ws = self.workspace
        d = min(p[0] - ws.x_min, ws.x_max - p[0], p[1] - ws.y_min, ws.y_max - p[1])
        if d > self.steer_margin:
            return 0.0
        to_c = ws.centre - p
        want = math.atan2(to_c[1], to_c[0])
        err = (want - self.heading + math.pi) % (2 * math.pi) - math.pi
        w = (self.steer_margin - d) / self.steer_margin
        return self.steer_gain * w * w * math.copysign(1.0, err) * min(1.0, abs(err) * 2)

    def run(self, length: float, curvature=None, steer: bool = True) -> np.ndarray:
        """Advance ``length`` m; ``curvature(s)`` (1/m) replaces the random wiggle if given."""
        n = max(1, int(round(length / DS)))
        out = np.zeros((n, 2))
        for i in range(n):
            s_local = i * DS
            if curvature is not None:
                k = curvature(s_local)
            else:
                k = float(np.sum(self._amp * np.sin(self._freq * self._s + self._phase)))
                if steer:
                    k += self._steer(self.position)
            self.heading += k * DS
            self.position = self.position + DS * np.array([math.cos(self.heading), math.sin(self.heading)])
            self._s += DS
            out[i] = self.position
        return out

    def turn_to(self, heading: float, radius: float) -> np.ndarray:
        """Arc of ``radius`` turning the heading to ``heading`` the short way."""
        err = (heading - self.heading + math.pi) % (2 * math.pi) - math.pi
        if abs(err) < 1e-6:
            return np.zeros((0, 2))
        k = math.copysign(1 / radius, err)
        return self.run(abs(err) * radius, curvature=lambda _s: k)

    def curl(self, radius: float, sign: int) -> np.ndarray:
        """A trivial loop (one self-crossing): the heading turns by a full turn, tightest mid-way."""
        length = 2 * math.pi * radius * 1.35
        return self.run(
            length,
            curvature=lambda s: sign * (2 * math.pi / length) * (1 - math.cos(2 * math.pi * s / length)),
        )


def free_path(
    turtle: Turtle, length: float, role: int, rng: np.random.Generator, curls: int = 0, curl_id0: int = 0
) -> Path2D:
    """A wandering path of ``length`` m with ``curls`` trivial loops at random places along it."""
    path = Path2D.empty()
    at = np.sort(rng.uniform(0.15, 0.85, curls)) * length if curls else np.zeros(0)
    done = 0.0
    for k, s in enumerate(at):
        if s > done:
            path.extend(turtle.run(s - done), role)
        radius = float(rng.uniform(0.03, 0.05))
        pts = turtle.curl(radius, int(rng.choice([-1, 1])))
        path.extend(pts, role, curl=np.full(len(pts), curl_id0 + k))
        done = s + len(pts) * DS
    if length > done:
        path.extend(turtle.run(length - done), role)
    return path


def place(path: Path2D, angle: float, offset: np.ndarray) -> Path2D:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return Path2D(path.xy @ rot.T + offset, path.role, path.key, path.core, path.curl)


def knotted_cable(
    rng: np.random.Generator,
    workspace: Workspace,
    cores: list[str],
    tails: tuple[float, float] = (0.25, 0.4),
    curls: int = 0,
    scale: float = 1.0,
    spare: float = SPARE,
) -> Path2D:
    """A cable with knot cores in series (e.g. ["trefoil"], ["trefoil", "figure8"]), tails of random
    length in ``tails`` (m) running out of each core's outer lobe, connectors between cores, and
    ``curls`` trivial loops on the tails. ``scale`` multiplies the curves' size ranges. The end tail
    runs ``spare`` m further than the cable should (see :func:`cable_length`)."""
    curl_next = 0
    path = Path2D.empty()
    turtle: Turtle | None = None
    for ci, name in enumerate(cores):
        curve = KNOTS[name]
        size = float(rng.uniform(*curve.scale)) * scale
        core = knot_core(curve, size, curve.gap, ci, bool(rng.integers(2)))
        tip = curve.xy(np.array([curve.t_cut]))[0]
        outward = math.atan2(tip[1], tip[0])  # the tangent at the tip is outward + 90 degrees
        spread = float(rng.uniform(0.45, 0.75))
        if turtle is None:
            if len(cores) == 1:
                angle = float(rng.uniform(0, 2 * math.pi))
                centre = workspace.centre + rng.uniform(-1, 1, 2) * np.array([0.12, 0.2])
            else:  # knots in series: start near one side, leave the first core towards the other
                side = float(rng.choice([-1.0, 1.0]))
                centre = workspace.centre + np.array([rng.uniform(-0.08, 0.08), side * 0.19])
                exit_heading = math.atan2(-side, 0.0) + float(rng.uniform(-0.35, 0.35))
                angle = exit_heading - (outward - spread)
            core = place(core, angle, centre)
            # start tail: built backwards from the core start, leaving along the outward direction
            d0 = core.xy[1] - core.xy[0]
            back = Turtle(core.xy[0].copy(), math.atan2(-d0[1], -d0[0]), workspace, rng)
            start_out = outward + angle + spread
            arc = back.turn_to(start_out, 0.02)
            lead = back.run(0.03, curvature=lambda _s: 0.0)
            tail_len = float(rng.uniform(*tails))
            n_curls = curls // 2 if curls else 0
            rest = free_path(back, tail_len, TAIL_START, rng, n_curls, curl_next)
            curl_next += n_curls
            start = Path2D.empty()
            start.extend(np.vstack([arc, lead]), TAIL_START)
            start.extend(rest.xy, TAIL_START, curl=rest.curl)
            path = start.reversed()
            path.extend(core.xy, CORE, key=core.key, core=ci)
        else:
            # the next core continues from the connector's end pose
            d0 = core.xy[1] - core.xy[0]
            # entry of this core comes from outward - spread, i.e. along that heading reversed
            entry_heading = math.atan2(d0[1], d0[0])
            pre = Turtle(core.xy[0].copy(), entry_heading + math.pi, workspace, rng)
            arc = pre.turn_to(outward + spread, 0.02)
            entry = Path2D.empty()
            entry.extend(np.vstack([core.xy[0][None], arc]), CONNECTOR)
            entry = entry.reversed()  # from outside into the core start
            local = Path2D.empty()
            local.extend(entry.xy, CONNECTOR)
            local.extend(core.xy, CORE, key=core.key, core=ci)
            d_in = local.xy[1] - local.xy[0]
            rot = turtle.heading - math.atan2(d_in[1], d_in[0])
            c, s = math.cos(rot), math.sin(rot)
            xy = (local.xy - local.xy[0]) @ np.array([[c, -s], [s, c]]).T + turtle.position
            path.extend(xy[: len(entry.xy)], CONNECTOR)
            path.extend(xy[len(entry.xy) :], CORE, key=local.key[len(entry.xy) :], core=ci)
            angle = rot
        # exit of this core: turn outward and run (a connector to the next core, or the end tail)
        d1 = path.xy[-1] - path.xy[-2]
        turtle = Turtle(path.xy[-1].copy(), math.atan2(d1[1], d1[0]), workspace, rng)
        last = ci == len(cores) - 1
        role = TAIL_END if last else CONNECTOR
        arc = turtle.turn_to(outward + angle - spread, 0.02)
        path.extend(np.vstack([arc, turtle.run(0.03, curvature=lambda _s: 0.0)]), role)
        if last:
            n_curls = curls - curls // 2 if curls else 0
            rest = free_path(turtle, float(rng.uniform(*tails)) + spare, TAIL_END, rng, n_curls, curl_next)
            path.extend(rest.xy, TAIL_END, curl=rest.curl)
        else:
            path.extend(turtle.run(float(rng.uniform(0.12, 0.2)), curvature=lambda _s: 0.0), CONNECTOR)
    return path


def cable_length(path: Path2D, segment_length: float = 0.02, spare: float = SPARE) -> float:
    """The cable length a path was built for: its length less the spare, whole segments."""
    return math.floor((path.arclength()[-1] - spare) / segment_length) * segment_length


def wandering_cable(
    rng: np.random.Generator,
    workspace: Workspace,
    length: float,
    curls: int,
    start_on_edge: bool = True,
    side: int | None = None,
) -> Path2D:
    """A cable without knots: starts near an edge (``side`` 0-3, random if None) heading roughly
    through the middle."""
    side = int(rng.integers(4)) if side is None else side % 4
    ws = workspace
    m = 0.04
    if side == 0:
        p0 = np.array([ws.x_min + m, rng.uniform(ws.y_min + 0.1, ws.y_max - 0.1)])
    elif side == 1:
        p0 = np.array([ws.x_max - m, rng.uniform(ws.y_min + 0.1, ws.y_max - 0.1)])
    elif side == 2:
        p0 = np.array([rng.uniform(ws.x_min + 0.1, ws.x_max - 0.1), ws.y_min + m])
    else:
        p0 = np.array([rng.uniform(ws.x_min + 0.1, ws.x_max - 0.1), ws.y_max - m])
    if not start_on_edge:
        p0 = ws.centre + rng.uniform(-1, 1, 2) * np.array([0.2, 0.3])
    target = ws.centre + rng.uniform(-1, 1, 2) * np.array([0.1, 0.15])
    heading = math.atan2(target[1] - p0[1], target[0] - p0[0]) + float(rng.uniform(-0.4, 0.4))
    turtle = Turtle(p0, heading, ws, rng, wiggle=float(rng.uniform(2.0, 5.0)))
    path = Path2D.empty()
    path.extend(p0[None], FREE)
    rest = free_path(turtle, length, FREE, rng, curls)
    path.extend(rest.xy, FREE, curl=rest.curl)
    return path


# --- crossings and heights --------------------------------------------------------------------
@dataclass(frozen=True)
class LayoutCrossing:
    """A crossing of two layout paths: (cable, point index) of the over and under strands."""

    over: tuple[int, int]
    under: tuple[int, int]
    over_s: float
    under_s: float
    sin_angle: float


def layout_crossings(paths: list[Path2D]) -> list[tuple[int, int, int, int, float, float, float]]:
    """All crossings: (cable a, index a, cable b, index b, fraction a, fraction b, |sin angle|)."""
    out = []
    for a in range(len(paths)):
        for b in range(a, len(paths)):
            pa, pb = paths[a].xy, paths[b].xy
            a0, a1 = pa[:-1], pa[1:]
            b0, b1 = pb[:-1], pb[1:]
            da, db = a1 - a0, b1 - b0
            # bounding-box prefilter keeps this fast for long paths
            denom = da[:, None, 0] * db[None, :, 1] - da[:, None, 1] * db[None, :, 0]
            diff = b0[None, :, :] - a0[:, None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (diff[..., 0] * db[None, :, 1] - diff[..., 1] * db[None, :, 0]) / denom
                t = (diff[..., 0] * da[:, None, 1] - diff[..., 1] * da[:, None, 0]) / denom
            ok = (np.abs(denom) > 1e-14) & (s >= 0) & (s < 1) & (t >= 0) & (t < 1)
            i, j = np.nonzero(ok)
            for ii, jj in zip(i, j, strict=True):
                if a == b and jj <= ii + 1:
                    continue
                sin = abs(denom[ii, jj]) / (np.linalg.norm(da[ii]) * np.linalg.norm(db[jj]))
                out.append((a, int(ii), b, int(jj), float(s[ii, jj]), float(t[ii, jj]), float(sin)))
    return out


def decide_over(paths: list[Path2D], c: tuple, rng: np.random.Generator) -> bool:
    """True when strand a of crossing ``c`` passes over strand b (see the module docstring)."""
    a, i, b, j = c[:4]
    if a != b:
        return bool(rng.integers(2))
    p = paths[a]
    ra, rb = int(p.role[i]), int(p.role[j])
    if p.curl[i] >= 0 and p.curl[i] == p.curl[j]:
        return bool(rng.integers(2))
    if ra == CORE and rb == CORE:
        if p.core[i] == p.core[j]:
            return bool(p.key[i] > p.key[j])
        return i > j  # two different cores crossing: rejected later if it changes the type
    pa, pb = _PRIORITY[ra], _PRIORITY[rb]
    if pa != pb:
        return pa > pb
    if ra == TAIL_START:
        return i < j  # nearer the free start end lies higher
    return i > j  # nearer the free end end lies higher ("later over"): never knots a free cable


def lift(
    paths: list[Path2D], radius: float | list[float], rng: np.random.Generator, clearance: float = 0.0015
) -> tuple[list[np.ndarray], list[LayoutCrossing]]:
    """3D paths (M, 3) for the layout: on the table, with bumps over the strands they cross.

    Raises ``ValueError`` for crossings too shallow to bridge (under about 17 degrees)."""
    radii = [radius] * len(paths) if isinstance(radius, int | float) else list(radius)
    crossings = []
    for c in layout_crossings(paths):
        if c[6] < MIN_CROSSING_SIN:
            raise ValueError("layout has a crossing shallower than 17 degrees")
        a, i, b, j, fa, fb, sin = c
        over_a = decide_over(paths, c, rng)
        s_a = paths[a].arclength()
        s_b = paths[b].arclength()
        pos_a = s_a[i] + fa * (s_a[i + 1] - s_a[i])
        pos_b = s_b[j] + fb * (s_b[j + 1] - s_b[j])
        if over_a:
            crossings.append(LayoutCrossing((a, i), (b, j), pos_a, pos_b, sin))
        else:
            crossings.append(LayoutCrossing((b, j), (a, i), pos_b, pos_a, sin))
    arcs = [p.arclength() for p in paths]
    z = [np.full(len(p.xy), radii[k]) for k, p in enumerate(paths)]
    for _ in range(6):
        new = [np.full(len(p.xy), radii[k]) for k, p in enumerate(paths)]
        for c in crossings:
            oc, uc = c.over[0], c.under[0]
            z_under = float(np.interp(c.under_s, arcs[uc], z[uc]))
            top = z_under + radii[uc] + radii[oc] + clearance
            flat = (radii[uc] + radii[oc]) / c.sin_angle + radii[oc]
            ramp = 0.03 + 2.5 * (top - radii[oc])
            d = np.abs(arcs[oc] - c.over_s)
            bump = np.where(
                d <= flat,
                top,
                np.where(
                    d < flat + ramp,
                    radii[oc] + (top - radii[oc]) * 0.5 * (1 + np.cos(np.pi * (d - flat) / ramp)),
                    radii[oc],
                ),
            )
            new[oc] = np.maximum(new[oc], bump)
        if all(np.allclose(x, y) for x, y in zip(new, z, strict=True)):
            break
        z = new
    return [np.column_stack([p.xy, z[k]]) for k, p in enumerate(paths)], crossings
