"""3-D test curves of known knot type: parametric knots, and messy but type-preserving deformations.

These exist so that the topology code can be checked against ground truth the tests know by
construction (and so the simulator can lay out cables of a chosen knot type). Every generator returns
an ``(N, 3)`` float array, ``z`` up. Closed curves do not repeat their first point.

Type-preserving deformations (each is an ambient isotopy, so the knot type is unchanged):

* :func:`add_kinks` - small curls (a Reidemeister I loop in plan) inside a ball that no other strand
  enters.
* :func:`add_fingers` - a piece of cable lifted straight up above everything (or down below
  everything) inside a vertical cylinder no other strand enters, then dragged sideways across other
  strands (Reidemeister II overlaps in plan); while it is dragged it is higher (lower) than all the
  rest, so it cannot pass through anything.
* :func:`rotate` - any rigid rotation; a new view direction gives a completely different diagram.

Unknots by construction: :func:`bridge_unknot` (a closed curve with one maximum and one minimum of
height, which is always unknotted) and :func:`coil` (a helix with straight tails, unknotted when
closed above).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _params(n: int) -> np.ndarray:
    if n < 8:
        raise ValueError(f"need at least 8 points, got {n}")
    return np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)


def torus_knot(p: int, q: int, n: int = 600, major: float = 2.0, minor: float = 1.0) -> np.ndarray:
    """Torus knot ``T(p, q)``: ``p`` turns about the vertical axis, ``q`` turns about the tube.

    ``T(2, 3)``, ``T(2, 5)``, ``T(2, 7)`` are 3_1, 5_1, 7_1. The plan view has ``q (p - 1)`` crossings.
    """
    if np.gcd(p, q) != 1:
        raise ValueError(f"T({p}, {q}) is a link, not a knot: gcd must be 1")
    t = _params(n)
    r = major + minor * np.cos(q * t)
    return np.stack([r * np.cos(p * t), r * np.sin(p * t), minor * np.sin(q * t)], axis=1)


def figure_eight(n: int = 600) -> np.ndarray:
    """The figure-eight knot 4_1: ``((2 + cos 2t) cos 3t, (2 + cos 2t) sin 3t, sin 4t)``."""
    t = _params(n)
    r = 2.0 + np.cos(2 * t)
    return np.stack([r * np.cos(3 * t), r * np.sin(3 * t), np.sin(4 * t)], axis=1)


def lissajous(nx: int, ny: int, nz: int, phase_x: float, phase_y: float, n: int = 1200) -> np.ndarray:
    """Lissajous knot ``(cos(nx t + phase_x), cos(ny t + phase_y), cos(nz t))``; the frequencies must
    be pairwise coprime and the phases generic for the curve to be embedded."""
    t = _params(n)
    return np.stack([np.cos(nx * t + phase_x), np.cos(ny * t + phase_y), np.cos(nz * t)], axis=1)


def plat_knot(conway: tuple[int, ...], samples: int = 24, lift: float = 0.3) -> np.ndarray:
    """The rational (2-bridge) knot of Conway notation ``conway`` as a closed 4-plat in 3-D.

    Four strands run down the y axis at x = 0, 1, 2, 3; term ``k`` of the notation is ``a_k`` twists
    of the middle pair (k even) or of the left pair (k odd) with opposite handedness, and caps join
    the strands in pairs at the top and at the bottom (the plat closure), which for an odd number of
    terms is a knot. A twist is a half turn: the two strands swap places, one passing ``lift``
    above the other. Every prime knot of up to 7 crossings is a 2-bridge knot, so this gives each
    of them from a curve. An even number of terms is first rewritten with the continued-fraction
    identity ``[..., a] = [..., a - 1, 1]`` (one more crossing: a diagram that is not minimal).
    """
    conway = tuple(int(a) for a in conway)
    if not conway or any(a < 1 for a in conway):
        raise ValueError(f"Conway notation must be positive integers, got {conway}")
    if len(conway) % 2 == 0:
        conway = (*conway[:-1], conway[-1] - 1, 1) if conway[-1] > 1 else (*conway[:-2], conway[-2] + 1)
    pos = [0.0, 1.0, 2.0, 3.0]  # x of the strand at each place
    slots = [0, 1, 2, 3]  # strand at place i
    tracks: list[list[tuple[float, float, float]]] = [[(x, 0.0, 0.0)] for x in pos]
    y = 0.0
    u = np.linspace(0.0, 1.0, samples + 1)[1:]
    for k, a in enumerate(conway):
        left = k % 2 == 1
        i = 0 if left else 1
        sign = 1.0 if k % 2 == 0 else -1.0
        for _ in range(abs(int(a))):
            s_a, s_b = slots[i], slots[i + 1]
            xa, xb = pos[i], pos[i + 1]
            for t in u:
                w = 0.5 - 0.5 * np.cos(np.pi * t)
                h = lift * np.sin(np.pi * t) * sign * np.sign(a)
                for strand in range(4):
                    if strand == s_a:
                        tracks[strand].append((xa + (xb - xa) * w, y + t, h))
                    elif strand == s_b:
                        tracks[strand].append((xb + (xa - xb) * w, y + t, -h))
                    else:
                        tracks[strand].append((pos[slots.index(strand)], y + t, 0.0))
            slots[i], slots[i + 1] = s_b, s_a
            y += 1.0
    bottom = {slots[i]: i for i in range(4)}  # strand -> place at the bottom
    top_of = {i: i for i in range(4)}  # strand i starts at place i

    def cap(a: float, b: float, at: float, down: bool) -> list[tuple[float, float, float]]:
        t = np.linspace(0.0, np.pi, samples)[1:-1]
        c, r = 0.5 * (a + b), 0.5 * (b - a)
        return [(c - r * np.cos(v), at + (0.6 * np.sin(v) if down else -0.6 * np.sin(v)), 0.0) for v in t]

    out: list[tuple[float, float, float]] = []
    strand, going_down = 0, True
    for _ in range(4):
        pts = tracks[strand] if going_down else tracks[strand][::-1]
        out.extend(pts)
        end = bottom[strand] if going_down else top_of[strand]
        mate = end ^ 1
        out.extend(cap(float(end), float(mate), y if going_down else 0.0, going_down))
        strand = slots[mate] if going_down else mate
        going_down = not going_down
        if strand == 0 and going_down:
            break
    else:
        raise ValueError(f"the plat closure of {conway} is a link, not a knot")
    return np.asarray(out, dtype=float)


def rotate(points: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``points @ rotation.T`` for a 3x3 rotation matrix."""
    return np.asarray(points, dtype=float) @ np.asarray(rotation, dtype=float).T


def rotation_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the vertical axis: the same diagram, turned in plan."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3-D rotation (a random view direction): a normalised Gaussian quaternion
    ``(w, x, y, z)`` drawn from ``rng`` (four normals, so seeded views stay what they were)."""
    w, x, y, z = rng.standard_normal(4)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def resample(points: np.ndarray, n: int, closed: bool) -> np.ndarray:
    """``n`` points equally spaced by arc length along the polyline (linear interpolation)."""
    pts = np.asarray(points, dtype=float)
    ring = np.vstack([pts, pts[:1]]) if closed else pts
    seg = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    targets = np.linspace(0.0, s[-1], n, endpoint=not closed)
    return np.stack([np.interp(targets, s, ring[:, k]) for k in range(3)], axis=1)


def open_at_outermost(points: np.ndarray, tail: float = 1.0, gap: int = 2) -> np.ndarray:
    """Cut a closed curve at its point farthest from the vertical axis through its centroid and run
    both ends straight outward (horizontally) by ``tail`` times the curve's radius: an open cable
    whose closure above is the same knot (a long knot)."""
    pts = np.asarray(points, dtype=float)
    centre = pts[:, :2].mean(axis=0)
    radial = np.linalg.norm(pts[:, :2] - centre, axis=1)
    k = int(np.argmax(radial))
    ring = np.roll(pts, -(k + gap + 1), axis=0)[: len(pts) - 2 * gap - 1]
    out_dir = (pts[k, :2] - centre) / radial[k]
    length = tail * radial[k]
    head = ring[0].copy()
    head[:2] += out_dir * length
    end = ring[-1].copy()
    end[:2] += out_dir * length
    lead = np.linspace(head, ring[0], 12, endpoint=False)
    trail = np.linspace(ring[-1], end, 12)[1:]
    return np.vstack([lead, ring, trail])


def connected_sum(a: np.ndarray, b: np.ndarray, gap: float = 0.5) -> np.ndarray:
    """The closed curve ``a # b``: ``b`` is placed to the right of ``a``; each is cut at its extreme
    point facing the other and the cuts are joined by two straight bridges across the gap."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).copy()
    b[:, 0] += a[:, 0].max() - b[:, 0].min() + gap
    ka = int(np.argmax(a[:, 0]))
    kb = int(np.argmin(b[:, 0]))
    ra = np.roll(a, -(ka + 2), axis=0)[:-3]  # starts just after the cut, ends just before it
    rb = np.roll(b, -(kb + 2), axis=0)[:-3]
    bridge1 = np.linspace(ra[-1], rb[0], 10)[1:-1]
    bridge2 = np.linspace(rb[-1], ra[0], 10)[1:-1]
    return np.vstack([ra, bridge1, rb, bridge2])


def _segment_distance_ok(
    points: np.ndarray, centre: int, window: int, radius: float, planar: bool, closed: bool
) -> bool:
    """No point farther than ``window`` indices from ``centre`` lies within ``radius`` of it."""
    n = len(points)
    idx = np.arange(n)
    sep = np.abs(idx - centre)
    if closed:
        sep = np.minimum(sep, n - sep)
    far = sep > window
    d = points[far, :2] - points[centre, :2] if planar else points[far] - points[centre]
    return bool(np.all(np.linalg.norm(d, axis=1) > radius))


def _spacing(points: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def add_kinks(
    points: np.ndarray,
    count: int,
    rng: np.random.Generator,
    size: float,
    closed: bool = True,
    tries: int = 200,
) -> np.ndarray:
    """Insert ``count`` small curls (one extra crossing each in plan), each inside a ball of radius
    ``3 * size`` that no other strand enters; curls where that fails are skipped."""
    pts = np.asarray(points, dtype=float)
    done = 0
    for _ in range(tries):
        if done == count:
            break
        step = _spacing(pts)
        half = max(2, int(np.ceil(0.5 * size / step)))
        n = len(pts)
        lo = half if not closed else 0
        hi = n - half - 1 if not closed else n
        if hi <= lo:
            break
        c = int(rng.integers(lo, hi))
        window = int(np.ceil(4 * size / step)) + half
        if not _segment_distance_ok(pts, c, window, 4 * size, planar=False, closed=closed):
            continue
        ring = np.roll(pts, -(c - half), axis=0) if closed else pts
        start = 0 if closed else c - half
        p0, p1 = ring[start], ring[start + 2 * half]
        tangent = p1[:2] - p0[:2]
        chord = float(np.linalg.norm(tangent))
        if chord == 0:
            continue
        tangent /= chord
        normal = np.array([-tangent[1], tangent[0]]) * rng.choice([-1.0, 1.0])
        u = np.linspace(0.0, 1.0, 40)
        b = max(size, 0.3 * chord)  # > chord / (2 pi): the path loops round and crosses itself
        along = chord * u + b * np.sin(2 * np.pi * u)
        across = b * (1 - np.cos(2 * np.pi * u))
        curl = np.empty((len(u), 3))
        curl[:, :2] = p0[:2] + along[:, None] * tangent + across[:, None] * normal
        lift = rng.choice([-1.0, 1.0]) * 0.5 * size * np.sin(np.pi * u) ** 2 * (2 * u - 1)
        curl[:, 2] = p0[2] + u * (p1[2] - p0[2]) + lift
        ring = np.vstack([ring[:start], curl, ring[start + 2 * half + 1 :]])
        pts = np.roll(ring, c - half, axis=0) if closed else ring
        done += 1
    return pts


def add_fingers(
    points: np.ndarray,
    count: int,
    rng: np.random.Generator,
    reach: float,
    closed: bool = True,
    tries: int = 400,
) -> np.ndarray:
    """Push ``count`` fingers of cable over (or under) a strand within ``reach`` in plan, and past it.

    Each finger is a short piece of cable whose plan neighbourhood (a disc of radius ``r``) holds no
    other strand: it is lifted straight up above the highest point of the curve (or down below the
    lowest), dragged sideways by ``reach`` towards and across other strands, and the ends stay put.
    """
    pts = np.asarray(points, dtype=float)
    done = 0
    for _ in range(tries):
        if done == count:
            break
        n = len(pts)
        step = _spacing(pts)
        r = 0.15 * reach
        half = max(3, int(np.ceil(0.5 * r / step)))
        c = int(rng.integers(half, n - half - 1))
        if not _segment_distance_ok(pts, c, 3 * half, r, planar=True, closed=closed):
            continue
        lo, hi = c - half, c + half + 1
        # The ends of the piece rise in place: no other strand may pass over or under any point of
        # it in plan (the disc round its middle alone left the ends unchecked, and a ramp lifted
        # through a strand crossing it changed the knot type).
        rest = np.ones(n, dtype=bool)
        rest[max(0, lo - 2) : hi + 2] = False
        gap = np.sqrt(((pts[lo:hi, None, :2] - pts[None, rest, :2]) ** 2).sum(-1)).min()
        if gap < r:
            continue
        u = np.linspace(0.0, 1.0, hi - lo)
        lift_profile = np.clip(np.sin(np.pi * u) * 2.0, 0.0, 1.0)  # reaches 1 on the middle part
        plateau = lift_profile >= 1.0
        if plateau.sum() < 3:
            continue
        up = rng.random() < 0.5
        zmax, zmin = pts[:, 2].max(), pts[:, 2].min()
        zspan = max(zmax - zmin, reach)
        target = (zmax + 0.2 * zspan) if up else (zmin - 0.2 * zspan)
        ramp = 0.01 * zspan * u  # strictly monotone height along the finger: it cannot touch itself
        piece = pts[lo:hi].copy()
        piece[:, 2] += lift_profile * (target - piece[:, 2]) + np.where(plateau, ramp if up else -ramp, 0.0)
        # drag towards a strand that is near in plan (but outside the clear disc), and beyond it
        sep = np.abs(np.arange(n) - c)
        if closed:
            sep = np.minimum(sep, n - sep)
        rel = pts[:, :2] - pts[c, :2]
        dist = np.linalg.norm(rel, axis=1)
        near = np.flatnonzero((sep > 3 * half) & (dist < reach))
        if near.size == 0:
            continue
        q = int(rng.choice(near))
        direction = rel[q] / dist[q]
        length = dist[q] + 0.25 * reach
        pu = u[plateau]
        bump = np.sin(np.pi * (pu - pu[0]) / (pu[-1] - pu[0])) ** 2
        piece[plateau, :2] += bump[:, None] * direction * length
        pts = np.vstack([pts[:lo], piece, pts[hi:]])
        done += 1
    return pts


def random_closed_curve(
    rng: np.random.Generator, modes: int = 4, n: int = 800, flatness: float = 0.5
) -> np.ndarray:
    """A random smooth closed curve (random Fourier series, amplitude ``~1/k``); ``flatness`` scales z."""
    t = _params(n)
    out = np.zeros((n, 3))
    for k in range(1, modes + 1):
        amp = rng.standard_normal((3, 2)) / k
        out += amp[:, 0] * np.cos(k * t)[:, None] + amp[:, 1] * np.sin(k * t)[:, None]
    out[:, 2] *= flatness
    return out


def random_walk(rng: np.random.Generator, steps: int, n: int = 800, smooth: int = 6) -> np.ndarray:
    """An open random walk in 3-D, smoothed, ``n`` points (a loosely dropped cable)."""
    raw = np.cumsum(rng.standard_normal((steps, 3)), axis=0)
    raw[:, 2] *= 0.3
    kernel = np.ones(smooth) / smooth
    sm = np.stack([np.convolve(raw[:, k], kernel, mode="valid") for k in range(3)], axis=1)
    return resample(sm, n, closed=False)


def bridge_unknot(
    rng: np.random.Generator, wiggles: int = 6, n: int = 800, amplitude: float = 1.0
) -> np.ndarray:
    """A closed curve with one maximum and one minimum of height ``h``, seen from the side.

    Two strands rise and fall between the same bottom and top points, each a graph over ``h`` (so
    it never meets itself and the two never meet), wiggling randomly. A curve with a single maximum
    is always an unknot, but after a random tilt its plan view is a tangle that Reidemeister I/II
    often cannot undo (an R3 or a bigger move is needed).
    """
    h = np.linspace(0.0, 1.0, n // 2)
    strands = []
    for _ in range(2):
        xy = np.zeros((len(h), 2))
        for k in range(1, wiggles + 1):
            xy += (rng.standard_normal(2) * amplitude / np.sqrt(k)) * np.sin(k * np.pi * h)[:, None]
        strands.append(np.column_stack([xy, h * 2.0 * amplitude]))
    up, down = strands
    down = down[::-1][1:-1]
    curve = np.vstack([up, down])
    # heights (the third column) become horizontal after a tilt close to 90 degrees
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    spin = rotation_z(rng.uniform(0, 2 * np.pi))
    return rotate(rotate(curve, tilt), spin)


def coil(
    turns: float = 6.0, radius: float = 1.0, pitch: float = 0.5, tilt: float = 0.6, n: int = 1200
) -> np.ndarray:
    """A helix (``turns`` turns) with straight tails leaving along its axis, axis tilted by ``tilt``
    rad from vertical: many crossings in plan, but an unknot when closed above."""
    t = np.linspace(0.0, 2 * np.pi * turns, n)
    helix = np.stack([radius * np.cos(t), radius * np.sin(t), pitch * t / (2 * np.pi)], axis=1)
    axis_len = helix[-1, 2]
    tail = np.linspace(0.0, 2.0 * radius + axis_len, 20)[1:]
    lead = np.stack([np.full_like(tail, radius), np.zeros_like(tail), -tail[::-1]], axis=1)
    end = np.stack(
        [np.full_like(tail, helix[-1, 0]), np.full_like(tail, helix[-1, 1]), axis_len + tail], axis=1
    )
    curve = np.vstack([lead, helix, end])
    c, s = np.cos(tilt), np.sin(tilt)
    tilt_m = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return rotate(curve, tilt_m)
