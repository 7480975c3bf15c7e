"""Scenario generators: seeded, reproducible scenes that mirror the paper's tiers.

A generator takes a ``numpy.random.Generator`` and returns a :class:`SceneDesign` (cable parameters,
planar layouts and the knot type each cable is meant to have); :meth:`World.load` lifts, spawns,
settles and *verifies* it (the knot type of every settled cable, closed above, must be the intended
one), regenerating with the next attempt of the same seed otherwise. Same seed, same scene.

- ``loops``: one cable with 1-3 trivial loops (curls); some seeds add a "fake knot", a
  trefoil-shaped tangle with one crossing flipped: an unknot that looks like a knot.
- ``overhand``: one cable with an overhand knot (an open trefoil, 3_1).
- ``figure8``: one cable with a figure-eight knot (4_1).
- ``two_knots``: one long cable with two knots in series (3_1#3_1 or 3_1#4_1).
- ``knot_distractors``: a knotted cable with trivial loops on its tails, plus 1-2 unknotted
  distractor cables crossing it.
- ``multi2`` / ``multi3`` / ``multi4``: 2-4 unknotted cables, each with an adapter (plug) on its
  first end, starting from different edges and crossing each other; more cables, more loops.
- ``tie_b1`` / ``tie_b2`` / ``tie_b3``: the knot-tying tiers (issue 12, Table 8): one loose,
  gently curved, unknotted cable of interest (always cable 0) with 0, 1 or 2 distractor cables.
- ``unseen``: one of the single-cable or distractor tiers with colours, thickness, texture
  (bands, speckle) and stiffness outside the training palette.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from services.simulator.world.cable import AdapterParams, CableParams
from services.simulator.world.layout import (
    CORE,
    FREE,
    KNOTS,
    SPARE,
    Path2D,
    Turtle,
    Workspace,
    cable_length,
    knotted_cable,
    layout_crossings,
    wandering_cable,
)

# Colours seen in training data (dataset tiers other than ``unseen``) and kept out of it.
TRAIN_COLOURS = [
    (0.93, 0.93, 0.9, 1.0),  # white
    (0.85, 0.82, 0.7, 1.0),  # beige
    (0.95, 0.85, 0.25, 1.0),  # yellow
    (0.45, 0.7, 0.95, 1.0),  # light blue
    (0.9, 0.3, 0.25, 1.0),  # red
]
UNSEEN_COLOURS = [
    (0.95, 0.55, 0.1, 1.0),  # orange
    (0.3, 0.8, 0.35, 1.0),  # green
    (0.65, 0.4, 0.85, 1.0),  # purple
    (0.98, 0.6, 0.75, 1.0),  # pink
]
ADAPTER_COLOURS = [(0.1, 0.1, 0.1, 1.0), (0.15, 0.3, 0.7, 1.0), (0.6, 0.1, 0.1, 1.0), (0.1, 0.45, 0.2, 1.0)]

WORKSPACE = Workspace()


@dataclass
class CableDesign:
    """One cable of a scene before spawning: parameters, planar layout, intended knot type."""

    params: CableParams
    path: Path2D
    knot_type: str


@dataclass
class SceneDesign:
    cables: list[CableDesign]


Generator = Callable[[np.random.Generator], SceneDesign]
SCENARIOS: dict[str, Generator] = {}


def scenario(name: str) -> Callable[[Generator], Generator]:
    """Register a generator under ``name``."""

    def deco(fn: Generator) -> Generator:
        SCENARIOS[name] = fn
        return fn

    return deco


def _colour(rng: np.random.Generator, palette=TRAIN_COLOURS, exclude=()) -> tuple:
    options = [c for c in palette if c not in exclude] or palette
    return options[int(rng.integers(len(options)))]


def _flip_one_core_crossing(path: Path2D, rng: np.random.Generator) -> None:
    """Make one core crossing go the other way (turns an alternating trefoil into an unknot)."""
    crossings = [c for c in layout_crossings([path]) if path.role[c[1]] == CORE and path.role[c[3]] == CORE]
    if not crossings:
        return
    _a, i, _b, j, *_ = crossings[int(rng.integers(len(crossings)))]
    lower = i if path.key[i] < path.key[j] else j
    width = 4
    lo, hi = max(lower - width, 0), min(lower + width + 2, len(path.key))
    path.key[lo:hi] = np.nanmax(path.key) + 1.0


def _single_knot(rng: np.random.Generator, curve: str, colour_palette=TRAIN_COLOURS) -> CableDesign:
    path = knotted_cable(rng, WORKSPACE, [curve])
    params = CableParams(length=cable_length(path), colour=_colour(rng, colour_palette))
    return CableDesign(params, path, KNOTS[curve].knot_type)


@scenario("loops")
def loops(rng: np.random.Generator, palette=TRAIN_COLOURS) -> SceneDesign:
    colour = _colour(rng, palette)
    if rng.uniform() < 0.35:
        path = knotted_cable(rng, WORKSPACE, ["trefoil"], curls=int(rng.integers(0, 2)))
        _flip_one_core_crossing(path, rng)
    else:
        path = wandering_cable(
            rng, WORKSPACE, float(rng.uniform(1.0, 1.3)) + SPARE, curls=int(rng.integers(1, 4))
        )
    params = CableParams(length=cable_length(path), colour=colour)
    return SceneDesign([CableDesign(params, path, "0_1")])


@scenario("overhand")
def overhand(rng: np.random.Generator) -> SceneDesign:
    return SceneDesign([_single_knot(rng, "trefoil")])


@scenario("figure8")
def figure8(rng: np.random.Generator) -> SceneDesign:
    return SceneDesign([_single_knot(rng, "figure8")])


@scenario("two_knots")
def two_knots(rng: np.random.Generator) -> SceneDesign:
    second = "trefoil" if rng.uniform() < 0.6 else "figure8"
    path = knotted_cable(rng, WORKSPACE, ["trefoil", second], tails=(0.15, 0.25), scale=0.8)
    params = CableParams(length=cable_length(path), colour=_colour(rng))
    kind = "3_1#3_1" if second == "trefoil" else "3_1#4_1"
    return SceneDesign([CableDesign(params, path, kind)])


def _distractors(rng: np.random.Generator, count: int, exclude, palette=TRAIN_COLOURS) -> list[CableDesign]:
    out = []
    for _ in range(count):
        colour = _colour(rng, palette, exclude)
        exclude = (*exclude, colour)
        path = wandering_cable(
            rng, WORKSPACE, float(rng.uniform(0.6, 0.9)) + SPARE, curls=int(rng.integers(0, 2))
        )
        params = CableParams(length=cable_length(path), colour=colour)
        out.append(CableDesign(params, path, "0_1"))
    return out


@scenario("knot_distractors")
def knot_distractors(rng: np.random.Generator, palette=TRAIN_COLOURS) -> SceneDesign:
    curve = "trefoil" if rng.uniform() < 0.7 else "figure8"
    colour = _colour(rng, palette)
    path = knotted_cable(rng, WORKSPACE, [curve], curls=int(rng.integers(1, 3)))
    params = CableParams(length=cable_length(path), colour=colour)
    main = CableDesign(params, path, KNOTS[curve].knot_type)
    return SceneDesign([main, *_distractors(rng, int(rng.integers(1, 3)), (colour,), palette)])


def _multi(rng: np.random.Generator, count: int, max_curls: int) -> SceneDesign:
    cables = []
    used: tuple = ()
    sides = rng.permutation(4)  # adapters start on different edges
    for k in range(count):
        colour = _colour(rng, TRAIN_COLOURS, used)
        used = (*used, colour)
        adapter = AdapterParams(colour=ADAPTER_COLOURS[k % len(ADAPTER_COLOURS)])
        curls = int(rng.integers(0, max_curls + 1))
        path = wandering_cable(
            rng, WORKSPACE, float(rng.uniform(0.8, 1.05)) + SPARE, curls, side=int(sides[k])
        )
        params = CableParams(length=cable_length(path), colour=colour, adapter=adapter)
        cables.append(CableDesign(params, path, "0_1"))
    return SceneDesign(cables)


@scenario("multi2")
def multi2(rng: np.random.Generator) -> SceneDesign:
    return _multi(rng, 2, 0)


@scenario("multi3")
def multi3(rng: np.random.Generator) -> SceneDesign:
    return _multi(rng, 3, 1)


@scenario("multi4")
def multi4(rng: np.random.Generator) -> SceneDesign:
    return _multi(rng, 4, 1)


TIE_LENGTH = (0.7, 0.8)  # m: a loop (~0.3 m) and a tuck (~0.2 m) from one end, and a standing part


def loose_cable(rng: np.random.Generator, length: float) -> Path2D:
    """A gently curved cable without loops for the knot-tying tiers: it starts 3-8 cm from one
    short (y) edge, heads along the workspace's long axis (within 15 degrees) and bends little
    (curvature up to about 1 /m), so a demonstration's loop and tuck have room beside it and the
    turtle's steering away from the far edge does not hook its end."""
    ws = WORKSPACE
    side = float(rng.choice([-1.0, 1.0]))
    p0 = np.array(
        [
            rng.uniform(ws.x_min + 0.15, ws.x_max - 0.15),
            (ws.y_max if side < 0 else ws.y_min) + side * rng.uniform(0.03, 0.08),
        ]
    )
    heading = math.atan2(side, 0.0) + float(rng.uniform(-0.25, 0.25))
    turtle = Turtle(p0, heading, ws, rng, wiggle=float(rng.uniform(0.3, 1.0)))
    path = Path2D.empty()
    path.extend(p0[None], FREE)
    path.extend(turtle.run(length), FREE)
    return path


def _tie(rng: np.random.Generator, distractors: int) -> SceneDesign:
    colour = _colour(rng)
    path = loose_cable(rng, float(rng.uniform(*TIE_LENGTH)) + SPARE)
    main = CableDesign(CableParams(length=cable_length(path), colour=colour), path, "0_1")
    return SceneDesign([main, *_distractors(rng, distractors, (colour,))])


@scenario("tie_b1")
def tie_b1(rng: np.random.Generator) -> SceneDesign:
    return _tie(rng, 0)


@scenario("tie_b2")
def tie_b2(rng: np.random.Generator) -> SceneDesign:
    return _tie(rng, 1)


@scenario("tie_b3")
def tie_b3(rng: np.random.Generator) -> SceneDesign:
    return _tie(rng, 2)


@scenario("unseen")
def unseen(rng: np.random.Generator) -> SceneDesign:
    base = ["overhand", "figure8", "loops", "knot_distractors"][int(rng.integers(4))]
    if base == "loops":
        design = loops(rng, UNSEEN_COLOURS)
    elif base == "knot_distractors":
        design = knot_distractors(rng, UNSEEN_COLOURS)
    else:
        design = SceneDesign(
            [_single_knot(rng, "trefoil" if base == "overhand" else "figure8", UNSEEN_COLOURS)]
        )
    radius = float(rng.choice([0.0035, 0.0065]))
    stiffness = float(rng.choice([0.4, 2.0]))
    for cable in design.cables:
        pattern = str(rng.choice(["plain", "bands", "speckle"]))
        p = cable.params
        cable.params = replace(
            p,
            radius=radius,
            segment_length=max(p.segment_length, 2 * radius + 0.006),
            bending_stiffness=p.bending_stiffness * stiffness * (radius / 0.005) ** 2,
            mass_per_metre=p.mass_per_metre * (radius / 0.005) ** 2,
            pattern=pattern,
            pattern_colour=_colour(rng, UNSEEN_COLOURS, (p.colour,)),
        )
    return design
